"""`python -m minifab`: the `minifab` command line."""

import sys

from minifab.agents.cli import main

sys.exit(main())
