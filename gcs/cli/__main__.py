"""`python -m gcs.cli ...`: the same as the `swarmcap` command."""

import sys

from gcs.cli import main

sys.exit(main())
