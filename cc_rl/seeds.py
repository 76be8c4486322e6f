"""The reset-seed ranges of the cc_rl benchmark: training, validation and test episodes never share a seed.

==========  ==========================================  =========================================
episodes    reset seeds                                 used by
==========  ==========================================  =========================================
training    ``[0, TRAIN_SEED_LIMIT)`` = [0, 1_000_000)  ``train.py --seed k`` (env i: k + i), the
                                                        planner tuning (:func:`tuning_seeds`)
validation  ``5_000_000 + 10_000 (k % 500) + i``        periodic evaluation during training
test        ``10_000_000 + 100_000 s + i``              ``evaluate.py --seed s``, learnability
==========  ==========================================  =========================================

The ranges are asserted below at import, and each function checks the seeds it returns.
"""

from __future__ import annotations

from typing import List

import numpy as np

#: Training / tuning seeds lie in [0, TRAIN_SEED_LIMIT); validation seeds in [VALID_SEED_BASE,
#: EVAL_SEED_BASE); evaluation (test) seeds are >= EVAL_SEED_BASE.
TRAIN_SEED_LIMIT = 1_000_000
VALID_SEED_BASE = 5_000_000
EVAL_SEED_BASE = 10_000_000

# The three ranges never meet: the largest validation seed (k % 500 = 499, i = 9_999) stays below the
# first test seed, and the training range ends before the first validation seed.
assert TRAIN_SEED_LIMIT <= VALID_SEED_BASE and VALID_SEED_BASE + 10_000 * 500 <= EVAL_SEED_BASE


def eval_seeds(seed: int, n: int) -> List[int]:
    """Reset seeds of the ``n`` test episodes of evaluation seed ``seed``: 10_000_000 + 100_000 seed + i."""
    if not (0 <= seed and 0 <= n <= 100_000):
        raise ValueError(f"evaluation needs seed >= 0 and 0 <= episodes <= 100000, got {seed}, {n}")
    s = [EVAL_SEED_BASE + 100_000 * seed + i for i in range(n)]
    assert all(x >= EVAL_SEED_BASE for x in s)
    return s


def validation_seeds(seed: int, n: int) -> List[int]:
    """Reset seeds of periodic evaluation during training: 5_000_000 + 10_000 (seed % 500) + i."""
    if not 0 <= n <= 10_000:
        raise ValueError(f"validation episodes must be in [0, 10000], got {n}")
    s = [VALID_SEED_BASE + 10_000 * (seed % 500) + i for i in range(n)]
    assert all(VALID_SEED_BASE <= x < EVAL_SEED_BASE for x in s)
    return s


def check_train_seed(seed: int) -> int:
    """Training / tuning seeds must lie in [0, TRAIN_SEED_LIMIT) so they never meet eval seeds."""
    if not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < TRAIN_SEED_LIMIT:
        raise ValueError(f"training seed must be an int in [0, {TRAIN_SEED_LIMIT}), got {seed!r}")
    return int(seed)


def tuning_seeds(seed: int, n: int) -> List[int]:
    """Reset seeds of the ``n`` training episodes the planner tuning of ``seed`` scores a candidate on:
    100_000 (seed % 10) + i, each checked by :func:`check_train_seed`."""
    check_train_seed(seed)
    s = [100_000 * (seed % 10) + i for i in range(n)]
    for x in s:
        check_train_seed(x)
    return s
