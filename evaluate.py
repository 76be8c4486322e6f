#!/usr/bin/env python
"""Evaluate baselines and trained SB3 models on the cc_rl scenarios: a thin entry point over
:mod:`cc_rl.experiments.evaluate` (also installed as the ``cc-rl-evaluate`` command; see there for the flags,
the seeds and the output files)."""

import sys

from cc_rl.experiments.evaluate import *  # noqa: F401,F403  (scripts use the module's names through here)
from cc_rl.experiments.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
