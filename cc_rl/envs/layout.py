"""The observation and info layouts of cc_rl's envs: one table each, read by the step kernel
(:mod:`cc_rl.envs.core`), :class:`~cc_rl.envs.batch_sim.BatchSim`, the VectorEnv
(:mod:`cc_rl.envs.vector`), the SB3 adapter (:mod:`cc_rl.experiments.sb3_vec_env`), the policies and the docs.

Observation (v1): every entry of order 1 through a FIXED scale (a registered env must be stationary:
no running statistics).
"""

from __future__ import annotations

from typing import Any, Dict, Tuple

import numpy as np

from cc_rl._nb.layouts import I_ACT, I_BASE, I_CLEAR, I_COLL, I_COST, I_ESTQ, I_ESTTIP, I_EVER, I_RESID, I_SUCC, I_TIPERR, offsets
from cc_rl.config import ArmConfig

__all__ = ["obs_layout", "obs_bounds", "decode_observation", "INFO_KEYS", "INFO_COLUMNS", "info_columns", "info_dict"]

# --------------------------------------------------------------------------------------------------
# Observation
# --------------------------------------------------------------------------------------------------
#: Backbone coordinates of the PSPs in the observation (the paper's three, tip first), whatever the
#: base planner uses.
OBS_PSP_XI = (1.0, 2.0 / 3.0, 1.0 / 3.0)
#: Points of the ESTIMATED body polyline behind the per-obstacle clearance features (10 mm chords).
N_EST_BODY_POINTS = 11
POS_SCALE_M = 0.1  # positions (tip reading, PSPs, goal, obstacle centres) / 0.1 m (~ the arm's length)
GOAL_ERROR_SCALE_M = 0.05  # goal - estimated tip
VEL_SCALE_M_S = 0.05  # tracked obstacle velocities
RADIUS_SCALE_M = 0.01  # obstacle radii
CLEARANCE_SCALE_M = 0.05  # estimated body-to-sphere clearance
STD_REF_M = 1e-3  # q_std_log = log10(std / 1 mm)
CLEARANCE_OBS_MAX = 4.0  # clearance feature's upper bound (0.2 m), also its value for an empty slot
#: (name, width, low, high) of the observation blocks in order; ``per_slot`` blocks repeat per obstacle
#: slot inside ``obstacles``. See the env docstring for meaning and scale of each entry.
_OBS_BLOCKS = (
    ("q_hat", 3, -2.0, 2.0),
    ("q_std_log", 3, -3.0, 3.0),
    ("tip_reading", 3, -5.0, 5.0),
    ("tip_reading_valid", 1, 0.0, 1.0),
    ("psp_hat", 3 * len(OBS_PSP_XI), -5.0, 5.0),
    ("goal", 3, -5.0, 5.0),
    ("goal_error_hat", 3, -5.0, 5.0),
    ("obstacles", None, None, None),
    ("prev_action", 3, -1.0, 1.0),
    ("base_action", 3, -1.0, 1.0),  # residual variant only
)
#: (name, width, low, high) of the entries of one obstacle slot, in order: tracked centre, tracked
#: velocity, radius, present, estimated clearance, unit vector from the closest estimated body point
#: to the centre.
_SLOT_BLOCKS = (
    ("centre", 3, -5.0, 5.0),  # / POS_SCALE_M
    ("velocity", 3, -20.0, 20.0),  # / VEL_SCALE_M_S (1 m/s)
    ("radius", 1, 0.0, 50.0),  # / RADIUS_SCALE_M (0.5 m)
    ("present", 1, 0.0, 1.0),
    ("clearance", 1, -1.0, CLEARANCE_OBS_MAX),  # / CLEARANCE_SCALE_M
    ("direction", 3, -1.0, 1.0),
)
_SLOT = offsets("", [(name, n) for name, n, _, _ in _SLOT_BLOCKS], "width")
#: Entries per obstacle slot, and each entry's offset inside a slot.
OBSTACLE_SLOT = _SLOT["width"]
SLOT_CENTRE, SLOT_VELOCITY, SLOT_RADIUS, SLOT_PRESENT, SLOT_CLEARANCE, SLOT_DIRECTION = (_SLOT[name] for name, _, _, _ in _SLOT_BLOCKS)


def obs_layout(max_obstacles: int, residual: bool = False) -> Dict[str, slice]:
    """Slices of the observation vector, in order (``base_action`` only for the residual variant)."""
    out, i = {}, 0
    for name, n, _, _ in _OBS_BLOCKS:
        if name == "base_action" and not residual:
            continue
        n = OBSTACLE_SLOT * max_obstacles if n is None else n
        out[name] = slice(i, i + n)
        i += n
    return out


def obs_bounds(max_obstacles: int, residual: bool = False):
    """Finite ``(low, high)`` float32 bounds of the observation; values are clipped to them."""
    lay = obs_layout(max_obstacles, residual)
    n = max(s.stop for s in lay.values())
    lo, hi = np.zeros(n), np.zeros(n)
    for name, _, blo, bhi in _OBS_BLOCKS:
        if name in lay and blo is not None:
            lo[lay[name]], hi[lay[name]] = blo, bhi
    o = lay["obstacles"].start
    for _ in range(max_obstacles):
        for _, w, blo, bhi in _SLOT_BLOCKS:
            lo[o : o + w], hi[o : o + w] = blo, bhi
            o += w
    return lo.astype(np.float32), hi.astype(np.float32)


def decode_observation(obs: np.ndarray, arm: ArmConfig, max_obstacles: int, residual: bool = False) -> Dict[str, np.ndarray]:
    """The physical quantities (SI units, float64) a planner reads from observations ``obs`` (n, dim):
    ``q_hat`` (n, 3) m, ``goal`` (n, 3) m, ``obstacle_pos`` (n, K, 3) m, ``obstacle_present`` (n, K)
    bool, ``obstacle_vel`` (n, K, 3) m/s, ``obstacle_radius`` (n, K) m, ``q_std`` (n, 3) m. The same
    float operations as the step kernel's base planner, so a planner on them reproduces its base (to
    ~1e-9: the two planners' 3x3 solves differ in rounding).

    Example (one observation of the direct env; the residual env: ``residual=True``)::

        env = gymnasium.make("cc_rl/TendonArmAvoid-v1")
        obs, _ = env.reset(seed=0)
        d = decode_observation(obs[None], env.unwrapped.arm, env.unwrapped.sim.max_obstacles)
        d["q_hat"][0]            # the EKF's tendon lengths, m (3,)
        d["obstacle_pos"][0, 0]  # the first tracked sphere's centre, m (3,)
    """
    o = np.asarray(obs, dtype=np.float64)
    lay = obs_layout(max_obstacles, residual)
    centre, half = 0.5 * (arm.tendon_min_m + arm.tendon_max_m), 0.5 * (arm.tendon_max_m - arm.tendon_min_m)
    slots = o[:, lay["obstacles"]].reshape(len(o), max_obstacles, OBSTACLE_SLOT)
    return {
        "q_hat": o[:, lay["q_hat"]] * half + centre,
        "q_std": STD_REF_M * 10.0 ** o[:, lay["q_std_log"]],
        "goal": o[:, lay["goal"]] * POS_SCALE_M,
        "obstacle_pos": slots[..., SLOT_CENTRE : SLOT_CENTRE + 3] * POS_SCALE_M,
        "obstacle_vel": slots[..., SLOT_VELOCITY : SLOT_VELOCITY + 3] * VEL_SCALE_M_S,
        "obstacle_radius": slots[..., SLOT_RADIUS] * RADIUS_SCALE_M,
        "obstacle_present": slots[..., SLOT_PRESENT] > 0.5,
    }


def estimated_clearance_m(obs: np.ndarray, max_obstacles: int, residual: bool = False) -> np.ndarray:
    """The smallest estimated body-to-sphere clearance (m) over the tracked spheres of observations
    ``obs`` (n, dim), as the observation carries it (clipped to [-0.05, 0.2] m); 0.2 m where no sphere
    is tracked. It is the EKF estimate's, not the true body's (that is ``info["clearance_m"]``)."""
    o = np.asarray(obs, dtype=np.float64)
    slots = o[:, obs_layout(max_obstacles, residual)["obstacles"]].reshape(len(o), max_obstacles, OBSTACLE_SLOT)
    c = np.where(slots[..., SLOT_PRESENT] > 0.5, slots[..., SLOT_CLEARANCE], CLEARANCE_OBS_MAX)
    return (c.min(axis=1) if max_obstacles else np.full(len(o), CLEARANCE_OBS_MAX)) * CLEARANCE_SCALE_M


# Offsets of the blocks before the obstacle slots (they do not depend on K or the variant), for the
# step kernel's writes; the blocks after the slots start at OBS_OBSTACLES + OBSTACLE_SLOT * K.
_AT = {name: s.start for name, s in obs_layout(0).items()}
OBS_Q_HAT, OBS_Q_STD_LOG, OBS_TIP_READING, OBS_TIP_VALID = _AT["q_hat"], _AT["q_std_log"], _AT["tip_reading"], _AT["tip_reading_valid"]
OBS_PSP_HAT, OBS_GOAL, OBS_GOAL_ERROR, OBS_OBSTACLES = _AT["psp_hat"], _AT["goal"], _AT["goal_error_hat"], _AT["obstacles"]


# --------------------------------------------------------------------------------------------------
# Info
# --------------------------------------------------------------------------------------------------
#: The per-step info: (key, first column in the packed info buffer (:data:`cc_rl._nb.layouts.INFO`),
#: width, as bool, residual variant only), in the order of the info dicts.
INFO_COLUMNS: Tuple[Tuple[str, int, int, bool, bool], ...] = (
    ("cost", I_COST, 1, False, False),
    ("is_success", I_SUCC, 1, True, False),
    ("clearance_m", I_CLEAR, 1, False, False),
    ("collided", I_COLL, 1, True, False),
    ("ever_collided", I_EVER, 1, True, False),
    ("tip_error_m", I_TIPERR, 1, False, False),
    ("est_tendon_error_m", I_ESTQ, 1, False, False),
    ("est_tip_error_m", I_ESTTIP, 1, False, False),
    ("applied_action", I_ACT, 3, False, False),  # (named so that no RL library's own "action" key meets it)
    ("base_action", I_BASE, 3, False, True),
    ("residual_action", I_RESID, 3, False, True),
)
#: info keys exposed per step by both variants (the residual one adds base_action, residual_action).
INFO_KEYS = tuple(key for key, _, _, _, residual_only in INFO_COLUMNS if not residual_only)


_VARIANT_COLUMNS = {
    residual: tuple((key, c, w, as_bool) for key, c, w, as_bool, residual_only in INFO_COLUMNS if residual or not residual_only)
    for residual in (False, True)
}


def info_columns(residual: bool) -> Tuple[Tuple[str, int, int, bool], ...]:
    """``(key, column, width, as bool)`` of the info keys of one variant, in order (built once: every
    single-env step reads them)."""
    return _VARIANT_COLUMNS[bool(residual)]


def info_dict(row: np.ndarray, residual: bool) -> Dict[str, Any]:
    """One arm's info from its packed info ``row`` (N_INFO,), every value of a fixed numpy dtype, so
    that readers which type info values by their dtype (TorchRL's) can: ``np.float64`` scalars (also
    Python floats), bools as 0-d ``bool`` arrays (Gymnasium's vector envs stack those into bool
    arrays; ``np.bool_`` scalars they would stack into object arrays), float64 arrays (3,) for actions."""
    vals = row.tolist()  # Python floats: one conversion, then scalars made directly
    return {
        key: ((np.array(vals[c] > 0.5) if as_bool else np.float64(vals[c])) if w == 1 else np.array(vals[c : c + w], dtype=np.float64))
        for key, c, w, as_bool in info_columns(residual)
    }


def as_real_array(x: Any, what: str = "action must be 3 real numbers") -> np.ndarray:
    """``x`` as a numpy array of real numbers (int, uint or float dtype), or ``ValueError(what, got
    x)``: a string, bool, complex, datetime or object array is not an action (numpy would turn
    ``"1"`` into 1.0, ``True`` into 1.0, a datetime into its integer, and drop an imaginary part)."""
    try:
        a = x if type(x) is np.ndarray else np.asarray(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what}, got {x!r:.200}") from None
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{what}, got {x!r:.200} (dtype {a.dtype})")
    return a
