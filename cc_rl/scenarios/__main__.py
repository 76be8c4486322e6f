"""``python -m cc_rl.scenarios``: how many statically avoidable episodes the motor limit makes unavoidable."""

import sys

from cc_rl.scenarios.sampler import main

sys.exit(main())
