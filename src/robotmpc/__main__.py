"""``python -m robotmpc``: the command line."""

import sys

from robotmpc.cli import main

sys.exit(main())
