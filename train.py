#!/usr/bin/env python
"""Train SB3 agents on cc_rl, rl-baselines3-zoo style: a thin entry point over :mod:`cc_rl.experiments.train`
(also installed as the ``cc-rl-train`` command; see there for the flags and the run folder)."""

import sys

from cc_rl.experiments.train import *  # noqa: F401,F403  (tests and scripts use the module's names through here)
from cc_rl.experiments.train import main

if __name__ == "__main__":
    sys.exit(main())
