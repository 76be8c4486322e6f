"""``python -m cc_rl.policies tune ...``: :func:`cc_rl.policies.tuner.main`."""

import sys

from cc_rl.policies.tuner import main

sys.exit(main())
