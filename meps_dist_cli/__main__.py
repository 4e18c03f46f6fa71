import sys

from meps_dist_cli.cli import main

sys.exit(main())
