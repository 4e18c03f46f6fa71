"""`python -m meps_dist`: the command line, as `meps-dist` (the library itself never imports it)."""

import sys

from meps_dist_cli.cli import main

sys.exit(main())
