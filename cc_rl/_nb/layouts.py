"""The packed layouts of the compiled code: ONE list of ``(name, width)`` fields per buffer, from which
the index constants are generated (module constants are compile-time constants in numba).

Each layout ``X`` with prefix ``p`` defines ``p + name`` = the field's first index and its ``total``
= the sum of the widths. A field of width 0 marks where per-obstacle-slot entries start (their count
depends on K). A layout packed from configuration (:data:`PARAMS`, :data:`SCENARIO`) gives each field
its source as a third entry, so that the packing is declared here once (:func:`pack_into`).
"""

from __future__ import annotations

import functools
import math
import operator
from typing import TYPE_CHECKING, Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

#: The objects a packed layout's values come from, by name (``{"arm": ArmConfig(...), ...}``).
Sources = Mapping[str, Any]
#: Where a field's value comes from: a dotted path into the sources (``"arm.dt_s"``; ``[k]`` takes
#: item k of a sequence: ``"scenario.obstacles.count[0]"``) or a function of them.
Source = Union[str, Callable[[Sources], Any]]
Fields = Sequence[Tuple[Any, ...]]  # (name, width) or (name, width, source)


def offsets(prefix: str, fields: Fields, total: str) -> Dict[str, int]:
    """``{prefix + name: first index}`` of ``fields`` laid out in order, and ``{total: sum of widths}``."""
    out, i = {}, 0
    for name, width, *_ in fields:
        out[prefix + name] = i
        i += width
    out[total] = i
    return out


@functools.lru_cache(maxsize=None)
def _path_getter(path: str) -> Callable[[Sources], Any]:
    """The function reading a dotted path (parsed once per path: packing runs per sampler and sim)."""
    root, *steps = path.split(".")
    getters: List[Callable[[Any], Any]] = []
    for step in steps:
        name, _, index = step.partition("[")
        getters.append(operator.attrgetter(name))
        if index:
            getters.append(operator.itemgetter(int(index.rstrip("]"))))

    def get(sources: Sources) -> Any:
        value = sources[root]
        for g in getters:
            value = g(value)
        return value

    return get


def source_value(source: Source, sources: Sources) -> Any:
    """The value ``source`` names in ``sources`` (KeyError or AttributeError naming what is missing)."""
    return source(sources) if callable(source) else _path_getter(source)(sources)


def pack_into(out: np.ndarray, fields: Fields, sources: Sources, names: Optional[Sequence[str]] = None) -> np.ndarray:
    """Write each field of ``fields`` (or only those in ``names``) into ``out`` (of the layout's total
    width) from its source in ``sources``, at its offset; returns ``out``."""
    total = sum(width for _, width, _ in fields)
    if out.shape != (total,):
        raise ValueError(f"packing into an array of shape {out.shape}; the layout is ({total},)")
    if names is not None and not set(names) <= {name for name, _, _ in fields}:
        raise ValueError(f"no such fields to pack: {sorted(set(names) - {name for name, _, _ in fields})}")
    i = 0
    for name, width, source in fields:
        if names is None or name in names:
            try:
                value = source_value(source, sources)
                if width == 1:
                    out[i] = value  # (a scalar item write: a fifth of a slice write's time)
                else:
                    out[i : i + width] = value
            except (KeyError, AttributeError, IndexError, TypeError, ValueError) as e:
                raise ValueError(f"packing field {name!r} from {source!r}: {type(e).__name__}: {e}") from e
        i += width
    return out


#: BatchSim params (1-D float64): arm, EKF, planner, task, variant and sizes. Each slot with its source
#: (:func:`pack_into`): a dotted path into the sources ``arm``, ``ekf``, ``planner``, ``task`` and ``sim``
#: (a :class:`cc_rl.envs.batch_sim.BatchSim`), or a function of them.
PARAMS: Fields = (
    ("D", 1, "arm.tendon_distance_m"),
    ("DT", 1, "arm.dt_s"),
    ("QMIN", 1, "arm.tendon_min_m"),
    ("QMAX", 1, "arm.tendon_max_m"),
    ("VMAX", 1, "arm.max_tendon_speed_m_s"),
    ("BODY_R", 1, "arm.body_radius_m"),
    ("Q", 1, "ekf.q_m2"),  # EKF noise
    ("R", 1, "ekf.r_m2"),
    ("C", 1, "planner.attraction_gain_1_s"),
    ("ETA", 1, "planner.repulsion_gain"),
    ("RHO0", 1, "planner.influence_distance_m"),
    ("DAMP", 1, "planner.damping"),
    ("WHOLE", 1, "planner.whole_body"),
    ("NPSP", 1, "planner.n_psp"),
    ("TOL", 1, "task.goal_tolerance_m"),
    ("TERM", 1, "task.terminate_on_collision"),
    ("DSCALE", 1, "task.distance_scale_m"),
    ("PEN", 1, "task.collision_penalty"),
    ("WE", 1, "task.effort_weight"),
    ("RES", 1, "sim.residual"),
    ("RESSCALE", 1, lambda s: 0.0 if s["sim"].residual_scale is None else s["sim"].residual_scale),
    ("T", 1, "task.max_episode_steps"),
    ("K", 1, "sim.max_obstacles"),
    ("NBODY", 1, "sim.n_body_points"),
    ("P0", 1, "ekf.p0_m2"),
    # centre and half-width of the tendon range (the q_hat scale)
    ("QC", 1, lambda s: 0.5 * (s["arm"].tendon_min_m + s["arm"].tendon_max_m)),
    ("QH", 1, lambda s: 0.5 * (s["arm"].tendon_max_m - s["arm"].tendon_min_m)),
    ("WD", 1, "task.distance_weight"),  # distance and goal weights of the step cost
    ("WG", 1, "task.goal_weight"),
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
#: and present (K, 0/1) from E_RAD.
EPISODE: Fields = (("GOAL", 3), ("TRUED", 1), ("TRUES", 1), ("RAD", 0))
#: One episode row ``ep[i, step]`` (the episode rows (N, T+1, R_TAIL K + N_ROW_TAIL) float64), first
#: in blocks of K obstacle slots: the true centres, the tracked (noisy) centres and the tracked
#: velocities, 3 per slot (slot j of block ``R_b`` at ``R_b * K + 3 j``)...
EPISODE_ROW: Fields = (("CENTRE", 3), ("TRACKED", 3), ("TRACKED_VEL", 3))
#: ... then, from ``R_TAIL * K``, the tip sensor's noise at that step and whether its reading is missing (0/1).
EPISODE_ROW_TAIL: Fields = (("TIP_NOISE", 3), ("MISSING", 1))
#: The step kernel's per-thread float64 scratch: in blocks of K slots the tracked centres (3 per
#: slot) and present flags (1 per slot, from ``WS_PRESENT * K``) decoded from the observation for the
#: planner (the polylines' scratch is one (4, points) array per call of the step, ``core._arms``).
SCRATCH_SLOT: Fields = (("CENTRES", 3), ("PRESENT", 1))
#: The compiled sampler's float output: q_true0, q_hat0, q_goal, goal, d_true, scale, then radius (K),
#: present (K, 0/1) and the certificate (3) from F_RAD.
SAMPLED: Fields = (("Q0", 3), ("QHAT0", 3), ("QGOAL", 3), ("GOAL", 3), ("D", 1), ("S", 1), ("RAD", 0))
#: The estimate modes of a scenario, in the order of the ``ES_MODE`` slot's codes.
ESTIMATE_MODES: Tuple[str, ...] = ("random", "true", "offset")


def _inf_if_none(x: Optional[float]) -> float:
    return math.inf if x is None else x


def _fixed_q(part: str) -> Callable[[Sources], Any]:
    def q(s: Sources) -> Any:
        p = getattr(s["scenario"], part)
        return p.q_m if p.mode == "fixed" else 0.0

    return q


#: The scenario parameter vector of the compiled sampler (:class:`cc_rl.scenarios.EpisodeSampler`'s
#: params), each slot with its source in ``scenario`` (a :class:`cc_rl.scenarios.Scenario`), ``arm``
#: and ``sensor``, as :data:`PARAMS`; ``[k]`` takes item k of a pair.
SCENARIO: Fields = (
    ("QLO", 1, "arm.tendon_min_m"),
    ("QHI", 1, "arm.tendon_max_m"),
    ("D", 1, "arm.tendon_distance_m"),
    ("DS0", 1, "scenario.mismatch.tendon_distance_scale[0]"),
    ("DS1", 1, "scenario.mismatch.tendon_distance_scale[1]"),
    ("LS0", 1, "scenario.mismatch.length_scale[0]"),
    ("LS1", 1, "scenario.mismatch.length_scale[1]"),
    ("ST_FIXED", 1, lambda s: s["scenario"].start.mode == "fixed"),
    ("ST_Q", 3, _fixed_q("start")),
    ("ST_JIT", 1, "scenario.start.jitter_m"),
    ("ST_MARGIN", 1, "scenario.start.limit_margin_m"),
    ("GO_FIXED", 1, lambda s: s["scenario"].goal.mode == "fixed"),
    ("GO_Q", 3, _fixed_q("goal")),
    ("GO_JIT", 1, "scenario.goal.jitter_m"),
    ("GO_MIN", 1, "scenario.goal.min_distance_m"),
    ("ES_MODE", 1, lambda s: ESTIMATE_MODES.index(s["scenario"].estimate.mode)),
    ("ES_OFF0", 1, "scenario.estimate.offset_m[0]"),
    ("ES_OFF1", 1, "scenario.estimate.offset_m[1]"),
    ("N0", 1, "scenario.obstacles.count[0]"),
    ("N1", 1, "scenario.obstacles.count[1]"),
    ("LAM0", 1, "scenario.obstacles.ref_lambda[0]"),
    ("LAM1", 1, "scenario.obstacles.ref_lambda[1]"),
    ("XI0", 1, "scenario.obstacles.ref_xi[0]"),
    ("XI1", 1, "scenario.obstacles.ref_xi[1]"),
    ("EL0", 1, "scenario.obstacles.elevation_rad[0]"),
    ("EL1", 1, "scenario.obstacles.elevation_rad[1]"),
    ("OFF0", 1, "scenario.obstacles.offset_m[0]"),
    ("OFF1", 1, "scenario.obstacles.offset_m[1]"),
    ("SPD0", 1, "scenario.obstacles.speed_m_s[0]"),
    ("SPD1", 1, "scenario.obstacles.speed_m_s[1]"),
    ("TC0", 1, "scenario.obstacles.crossing_time_s[0]"),
    ("TC1", 1, "scenario.obstacles.crossing_time_s[1]"),
    ("R0", 1, "scenario.obstacles.radius_m[0]"),
    ("R1", 1, "scenario.obstacles.radius_m[1]"),
    ("BOUNCE", 1, "scenario.obstacles.bounce_prob"),
    ("BOX_LO", 3, "scenario.obstacles.box_min_m"),
    ("BOX_HI", 3, "scenario.obstacles.box_max_m"),
    ("TIP_STD", 1, "sensor.tip_noise_std_m"),
    ("MISS_P", 1, "sensor.missing_reading_prob"),
    ("OPOS_STD", 1, "sensor.obstacle_position_noise_std_m"),
    ("OVEL_STD", 1, "sensor.obstacle_velocity_noise_std_m_s"),
    ("IC_LO", 1, "scenario.obstacles.initial_clearance_m[0]"),
    ("IC_HI", 1, lambda s: _inf_if_none(s["scenario"].obstacles.initial_clearance_m[1])),
    ("KEEPOUT_TOP", 1, lambda s: s["scenario"].base_keepout_m + 1e-12),  # as reject_reason's column
    ("BODY_R", 1, "arm.body_radius_m"),
    ("MARGIN", 1, "scenario.avoid_margin_m"),
    ("RETRIES", 1, "scenario.max_retries"),
    ("GRID_D", 1, "arm.tendon_distance_m"),
    ("GRID_S", 1, lambda s: 1.0),
    ("SPACING", 1, lambda s: 0.002),  # certificate_reference's spacing_m
    ("TWO", 1, lambda s: 2.0),
    ("THREE", 1, lambda s: 3.0),
    ("VSTEP", 1, lambda s: s["arm"].max_tendon_speed_m_s * s["arm"].dt_s),  # as certificate_reference's
)

_CONSTANTS: Dict[str, int] = {
    **offsets("P_", PARAMS, "N_PARAMS"),
    **offsets("S_", STATE, "N_STATE"),
    **offsets("I_", INFO, "N_INFO"),
    **offsets("E_", EPISODE, "N_EPISODE_FIXED"),
    **offsets("R_", EPISODE_ROW, "R_TAIL"),
    **offsets("RT_", EPISODE_ROW_TAIL, "N_ROW_TAIL"),
    **offsets("WS_", SCRATCH_SLOT, "N_SCRATCH_SLOT"),
    **offsets("F_", SAMPLED, "N_SAMPLED_FIXED"),
    **offsets("SP_", SCENARIO, "N_SP"),
}
globals().update(_CONSTANTS)
if TYPE_CHECKING:  # the generated constants, for type checkers (mypy cannot see globals().update)

    def __getattr__(name: str) -> int: ...


__all__ = ["offsets", "pack_into", "source_value", "ESTIMATE_MODES"]
__all__ += ["PARAMS", "STATE", "INFO", "EPISODE", "EPISODE_ROW", "EPISODE_ROW_TAIL", "SCRATCH_SLOT", "SAMPLED", "SCENARIO"]
__all__ += list(_CONSTANTS)
