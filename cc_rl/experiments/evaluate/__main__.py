"""``python -m cc_rl.experiments.evaluate``: :func:`cc_rl.experiments.evaluate.main`."""

import sys

from cc_rl.experiments.evaluate import main

sys.exit(main())
