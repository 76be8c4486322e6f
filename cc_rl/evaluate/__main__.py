"""``python -m cc_rl.evaluate``: :func:`cc_rl.evaluate.main`."""

import sys

from cc_rl.evaluate import main

sys.exit(main())
