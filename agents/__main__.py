import sys

from minifab.agents.cli import main

sys.exit(main())
