"""``python -m cc_rl.sweep``."""

import sys

from cc_rl.sweep.command import main

sys.exit(main())
