"""`python -m minifab.agents`: the `minifab` command line (as `python -m minifab`)."""

import sys

from minifab.agents.cli import main

sys.exit(main())
