"""``python -m cc_rl.experiments.sweep``."""

import sys

from cc_rl.experiments.sweep.command import main

sys.exit(main())
