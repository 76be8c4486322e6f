"""The packed layouts of the compiled code: ONE list of ``(name, width)`` fields per buffer, from which
the index constants are generated (module constants are compile-time constants in numba).

Each layout ``X`` with prefix ``p`` defines ``p + name`` = the field's first index and its ``total``
= the sum of the widths. A field of width 0 marks where per-obstacle-slot entries start (their count
depends on K).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Dict, Sequence, Tuple

Fields = Sequence[Tuple[str, int]]


def offsets(prefix: str, fields: Fields, total: str) -> Dict[str, int]:
    """``{prefix + name: first index}`` of ``fields`` laid out in order, and ``{total: sum of widths}``."""
    out, i = {}, 0
    for name, width in fields:
        out[prefix + name] = i
        i += width
    out[total] = i
    return out


#: BatchSim params (1-D float64): arm, EKF, planner, task, variant and sizes.
PARAMS: Fields = (
    ("D", 1),
    ("DT", 1),
    ("QMIN", 1),
    ("QMAX", 1),
    ("VMAX", 1),
    ("BODY_R", 1),  # arm
    ("Q", 1),
    ("R", 1),  # EKF noise
    ("C", 1),
    ("ETA", 1),
    ("RHO0", 1),
    ("DAMP", 1),
    ("WHOLE", 1),
    ("NPSP", 1),  # planner
    ("TOL", 1),
    ("TERM", 1),
    ("DSCALE", 1),
    ("PEN", 1),
    ("WE", 1),  # task
    ("RES", 1),
    ("RESSCALE", 1),
    ("T", 1),
    ("K", 1),
    ("NBODY", 1),
    ("P0", 1),
    ("QC", 1),
    ("QH", 1),  # centre and half-width of the tendon range (the q_hat scale)
    ("WD", 1),
    ("WG", 1),  # distance and goal weights of the step cost
)
#: Per-arm state (N, S) float64: true q, EKF estimate x and P (3x3 row-major), previous action, next
#: base action, last tip reading and its validity.
STATE: Fields = (("Q", 3), ("X", 3), ("P", 9), ("PREV", 3), ("BASE", 3), ("Y", 3), ("YVALID", 1))
#: Per-arm info (N, M) float64, flags as 0.0/1.0 (the keys: :data:`cc_rl.envs.layout.INFO_COLUMNS`).
INFO: Fields = (
    ("CLEAR", 1),
    ("COLL", 1),
    ("EVER", 1),
    ("COST", 1),
    ("SUCC", 1),
    ("TIPERR", 1),
    ("ESTQ", 1),
    ("ESTTIP", 1),
    ("ACT", 3),
    ("BASE", 3),
    ("RESID", 3),
)
#: Episode statics (N, 5 + 2K) float64: goal, true tendon distance, true length scale, then radius (K)
#: and present (K, 0/1) from E_RAD. (The episode rows (N, T+1, 9K+4), row = step number: true centre
#: 3K, tracked centre 3K, tracked velocity 3K, tip noise 3, reading missing 1.)
EPISODE: Fields = (("GOAL", 3), ("TRUED", 1), ("TRUES", 1), ("RAD", 0))
#: The compiled sampler's float output: q_true0, q_hat0, q_goal, goal, d_true, scale, then radius (K),
#: present (K, 0/1) and the certificate (3) from F_RAD.
SAMPLED: Fields = (("Q0", 3), ("QHAT0", 3), ("QGOAL", 3), ("GOAL", 3), ("D", 1), ("S", 1), ("RAD", 0))
#: The scenario parameter vector of the compiled sampler (filled by EpisodeSampler's params).
SCENARIO: Fields = (
    ("QLO", 1),
    ("QHI", 1),
    ("D", 1),
    ("DS0", 1),
    ("DS1", 1),
    ("LS0", 1),
    ("LS1", 1),
    ("ST_FIXED", 1),
    ("ST_Q", 3),
    ("ST_JIT", 1),
    ("ST_MARGIN", 1),
    ("GO_FIXED", 1),
    ("GO_Q", 3),
    ("GO_JIT", 1),
    ("GO_MIN", 1),
    ("ES_MODE", 1),
    ("ES_OFF0", 1),
    ("ES_OFF1", 1),
    ("N0", 1),
    ("N1", 1),
    ("LAM0", 1),
    ("LAM1", 1),
    ("XI0", 1),
    ("XI1", 1),
    ("EL0", 1),
    ("EL1", 1),
    ("OFF0", 1),
    ("OFF1", 1),
    ("SPD0", 1),
    ("SPD1", 1),
    ("TC0", 1),
    ("TC1", 1),
    ("R0", 1),
    ("R1", 1),
    ("BOUNCE", 1),
    ("BOX_LO", 3),
    ("BOX_HI", 3),
    ("TIP_STD", 1),
    ("MISS_P", 1),
    ("OPOS_STD", 1),
    ("OVEL_STD", 1),
    ("IC_LO", 1),
    ("IC_HI", 1),
    ("KEEPOUT_TOP", 1),
    ("BODY_R", 1),
    ("MARGIN", 1),
    ("RETRIES", 1),
    ("GRID_D", 1),
    ("GRID_S", 1),
    ("SPACING", 1),
    ("TWO", 1),
    ("THREE", 1),
    ("VSTEP", 1),
)

_CONSTANTS: Dict[str, int] = {
    **offsets("P_", PARAMS, "N_PARAMS"),
    **offsets("S_", STATE, "N_STATE"),
    **offsets("I_", INFO, "N_INFO"),
    **offsets("E_", EPISODE, "N_EPISODE_FIXED"),
    **offsets("F_", SAMPLED, "N_SAMPLED_FIXED"),
    **offsets("SP_", SCENARIO, "N_SP"),
}
globals().update(_CONSTANTS)
if TYPE_CHECKING:  # the generated constants, for type checkers (mypy cannot see globals().update)

    def __getattr__(name: str) -> int: ...


__all__ = ["offsets", "PARAMS", "STATE", "INFO", "EPISODE", "SAMPLED", "SCENARIO", *_CONSTANTS]
