"""The planner with a horizon on an arm of S segments: :mod:`cc_rl.policies.mpc`'s cross-entropy search over
the ``3 S`` tendon speeds. A numpy reference (as :mod:`cc_rl.multi_segment.planner` is for the field):
every candidate of an iteration is rolled out in one vectorised pass.

The cost of a sequence is :mod:`cc_rl.policies.mpc`'s, term for term (goal distance of the tip, near and
collision terms of the clearance, effort, terminal goal distance), on the nominal model
``q_{h+1} = clip(q_h + v_max dt a_h, q_min, q_max)`` of every tendon, with

* the body a polyline through ``n_body`` backbone points of every segment (``xi = i / (n_body - 1)``;
  the joint between two segments is one point), ``S (n_body - 1) + 1`` points in all;
* the clearance the distance of each predicted sphere centre to that polyline, less the sphere's
  radius, the body radius and the margin (:data:`cc_rl._nb.geometry.CLEARANCE_NO_OBSTACLE` with no
  sphere present, as on one segment);
* the effort the mean of ``a^2`` over all ``3 S`` speeds.

The fixed candidates of the first iteration: the field's action held (:mod:`cc_rl.multi_segment.planner`),
standing still, the last plan, and the full-speed directions: ``{-1, 0, 1}^3 \\ 0`` for one segment with
the others still (``26 S``) and for all segments together (26). For ``S = 1`` those are the 26 of
:mod:`cc_rl.policies.mpc`, and the costs are its compiled rollouts' to rounding (tested): the one-segment MPC is
this search with the same draws.

:func:`compiled_rollout_costs` is the same cost in one numba kernel (the body chained segment by
segment from each one's end pose, ``cc_rl._nb.kinematics.segment_end``): equal to the numpy costs to
~1e-15 relative (tested), about 30x faster (two segments: 12 ms of CPU for the first iteration's 177
rollouts of 2 s, against 340 ms); :func:`plan` searches with it, asking for the elites' costs only
(``keep``: a rollout stops once it costs more than the elites so far) and skipping spheres too far
from the body to cost anything, with the same plans (tested).
"""

from __future__ import annotations

import math
from typing import Optional, Union

import numpy as np

from cc_rl._nb.alloc import empty
from cc_rl._nb.chain import chain_points_into, polyline_reach
from cc_rl._nb.geometry import CLEARANCE_NO_OBSTACLE
from cc_rl._nb.jit import jit_kernel
from cc_rl.config import ArmConfig
from cc_rl.multi_segment import kinematics as ms
from cc_rl.policies.mpc import MPCConfig, cross_entropy, full_speed_directions, keep_cheapest
from cc_rl.reference.obstacles import polyline_dist2_point, polyline_distance

#: Segments the reference supports (the paper's future work: two or three sections).
MAX_SEGMENTS = 3
_DEFAULT_MPC = MPCConfig()
#: An arm of S segments: one ArmConfig for all, or a SegmentedArm (:mod:`cc_rl.multi_segment.kinematics`).
Arm = Union[ArmConfig, ms.SegmentedArm]


def body_points(q: np.ndarray, n_body: int, d: ms.Distances) -> np.ndarray:
    """The body polyline of arms ``q`` (..., S, 3): ``(..., S (n_body - 1) + 1, 3)`` backbone points (m),
    base first."""
    S = q.shape[-2]
    xi = np.linspace(0.0, 1.0, n_body)
    pts = [ms.position(q[..., None, :, :], j, xi if j == 0 else xi[1:], d) for j in range(S)]
    return np.concatenate(pts, axis=-2)


def polyline_clearance(
    points: np.ndarray, centres: np.ndarray, radius: np.ndarray, present: np.ndarray, body_radius_m: float
) -> np.ndarray:
    """Min over present spheres of the distance from its centre to the polyline ``points`` (..., P, 3)
    (:func:`cc_rl.reference.obstacles.polyline_distance`), less its radius and ``body_radius_m`` (m); ``centres``
    (K, 3), ``radius``/``present`` (K,). :data:`CLEARANCE_NO_OBSTACLE` where no sphere is present."""
    lead = points.shape[:-2]
    if not np.any(present):
        return np.full(lead, CLEARANCE_NO_OBSTACLE)
    dist = polyline_distance(points.reshape((-1,) + points.shape[-2:]), centres).reshape(lead + (len(radius),))
    return np.where(present, dist - radius - body_radius_m, np.inf).min(axis=-1)


def _check(q: np.ndarray, arm: Arm) -> tuple[np.ndarray, ms.SegmentedArm]:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or not 1 <= q.shape[0] <= MAX_SEGMENTS:
        raise ValueError(f"q must be one arm of 1 to {MAX_SEGMENTS} segments, shape (S, 3), got shape {q.shape}")
    arm = ms.segmented(arm, q.shape[0])
    q, _ = ms.check_arm(q, arm.tendon_distance_m)
    return q, arm


def _checked(
    q0: np.ndarray, blocks: np.ndarray, opath: np.ndarray, config: MPCConfig, arm: Arm
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ms.SegmentedArm]:
    """The rollouts' arm, sequences and sphere paths as float64 arrays and the arm per segment, or
    ValueError naming the bad one."""
    q0, arm = _check(q0, arm)
    S, H, B = q0.shape[0], config.horizon_steps, config.blocks
    blocks = np.ascontiguousarray(blocks, dtype=np.float64)
    if blocks.ndim != 4 or blocks.shape[1:] != (B, S, 3):
        raise ValueError(f"blocks must have shape (N, {B}, {S}, 3) (N sequences of {B} blocks of 3S speeds), got {blocks.shape}")
    opath = np.ascontiguousarray(opath, dtype=np.float64)
    if opath.ndim != 3 or opath.shape[0] != H or opath.shape[2] != 3:
        raise ValueError(f"opath must have shape ({H}, K, 3), got {opath.shape}")
    return q0, blocks, opath, arm


def rollout_costs(
    q0: np.ndarray,
    blocks: np.ndarray,
    goal: np.ndarray,
    opath: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    margin_m: float,
    config: MPCConfig = _DEFAULT_MPC,
    arm: Arm = ArmConfig(),
) -> np.ndarray:
    """Cost (module docstring) of each of the N sequences ``blocks`` (N, B, S, 3) in [-1, 1] from the
    tendon lengths ``q0`` (S, 3) m, each block held for H / B steps; ``goal`` (3,) m, ``opath`` (H, K, 3)
    the predicted sphere centres after each step, ``radius``/``present`` (K,); ``arm`` one ArmConfig
    for every segment or a SegmentedArm. Returns (N,)."""
    q0, blocks, opath, arm = _checked(q0, blocks, opath, config, arm)
    S, H, B = q0.shape[0], config.horizon_steps, config.blocks
    c, d, step = config, arm.tendon_distance_m, arm.max_tendon_speed_m_s * arm.dt_s
    q = np.broadcast_to(q0, (len(blocks), S, 3)).copy()
    cost = np.zeros(len(blocks))
    e = np.zeros(len(blocks))
    for h in range(H):
        a = blocks[:, h // (H // B)]
        q = np.clip(q + step * a, arm.tendon_min_m, arm.tendon_max_m)
        clr = polyline_clearance(body_points(q, c.n_body, d), opath[h], radius, present, arm.body_radius_m) - margin_m
        e = np.linalg.norm(ms.tip_position(q, d) - goal, axis=-1)
        cost += c.goal_weight * e / 0.1 + c.effort_weight * np.mean(a * a, axis=(-2, -1))
        near = np.clip(1.0 - clr / c.near_distance_m, 0.0, None) ** 2 if c.near_distance_m > 0 else np.zeros_like(clr)
        cost += np.where(clr < 0.0, c.collision_weight * (1.0 + -clr / 0.01), np.where(clr < c.near_distance_m, c.near_weight * near, 0.0))
    return cost + c.terminal_weight * e / 0.1


# The compiled rollouts: rollout_costs's operations per sequence and step, one arm of S segments at a time.
# Parameters packed for the kernel (the per-tendon step and limits are arrays of their own):
_P_BODY, _P_MARGIN, _P_WG, _P_WN, _P_NEAR, _P_WC, _P_WE, _P_WT = range(8)


def chain_points(q: np.ndarray, n_body: int, d: ms.Distances) -> np.ndarray:
    """Backbone points ``(S (n_body - 1) + 1, 3)`` (m) of the arm ``q`` (S, 3) with tendon distance
    ``d`` (m; one, or one per segment), ``n_body`` per segment at ``xi = i / (n_body - 1)``, base
    first, the joints once: :func:`body_points` for one arm in one compiled call (equal to it to
    rounding, tested); what the multi-segment env computes its bodies with."""
    if isinstance(n_body, bool) or not isinstance(n_body, (int, np.integer)) or n_body < 2:
        raise ValueError(f"n_body must be an int >= 2 (points per segment, both ends included), got {n_body!r}")
    q = np.ascontiguousarray(q, dtype=np.float64)
    pts = np.empty((q.shape[0] * (int(n_body) - 1) + 1, 3))  # every row is written by the chain
    chain_points_into(q, int(n_body), ms.tendon_distances(d, q.shape[0]), pts)
    return pts


@jit_kernel
def _rollout_costs_nb(q0, blocks, goal, opath, radius, present, n_body, d, step, qmin, qmax, prm, out, keep):
    """:func:`rollout_costs` compiled: ``out`` (N,) the costs of ``blocks`` (N, B, S, 3) from ``q0``
    (S, 3); ``n_body`` the backbone points of every segment, ``d`` (S,) the tendon
    distances, ``step``, ``qmin``, ``qmax`` (S, 3) each tendon's full-speed step and end stops, ``prm``
    the packed parameters (``_P_*``); ``keep`` as :func:`compiled_rollout_costs`'s.

    A sphere whose centre lies beyond the body's reach from its centroid plus the distance at which it
    would cost anything (:func:`cc_rl._nb.chain.polyline_reach`) is not measured: it costs nothing
    either way (the same costs)."""
    N, B, S = blocks.shape[0], blocks.shape[1], blocks.shape[2]
    H, K = opath.shape[0], opath.shape[1]
    per = H // B
    body_r, margin, near = prm[_P_BODY], prm[_P_MARGIN], prm[_P_NEAR]
    wg, wn, wc, we, wt = prm[_P_WG], prm[_P_WN], prm[_P_WC], prm[_P_WE], prm[_P_WT]
    any_present = False
    for k in range(K):
        any_present = any_present or present[k]
    q = empty((S, 3))  # (set from q0 for every sequence)
    pts = empty((1, S * (n_body - 1) + 1, 3))  # (the whole body written at every step before it is read)
    P = pts.shape[1]
    costly = margin + max(near, 0.0)  # a sphere farther than this from the body (plus its radii) costs nothing
    # the keep smallest complete costs so far, ascending; bound = the largest of them once there are keep
    kept = empty(max(keep, 1))
    n_kept = 0
    bound = np.inf
    for n in range(N):
        for j in range(S):
            for t in range(3):
                q[j, t] = q0[j, t]
        c, e = 0.0, 0.0
        pruned = False
        for h in range(H):
            if c > bound:
                pruned = True
                break
            blk = h // per
            effort = 0.0
            for j in range(S):
                for t in range(3):
                    a = blocks[n, blk, j, t]
                    q[j, t] = min(max(q[j, t] + step[j, t] * a, qmin[j, t]), qmax[j, t])
                    effort += a * a
            chain_points_into(q, n_body, d, pts[0])
            clr = CLEARANCE_NO_OBSTACLE
            if any_present:
                clr = np.inf
                mx, my, mz, reach = polyline_reach(pts, 0)
                for k in range(K):
                    if present[k]:
                        ox, oy, oz = opath[h, k, 0], opath[h, k, 1], opath[h, k, 2]
                        far = reach + radius[k] + body_r + costly
                        if (ox - mx) ** 2 + (oy - my) ** 2 + (oz - mz) ** 2 > far * far:
                            continue
                        dist = math.sqrt(polyline_dist2_point(pts, 0, ox, oy, oz))
                        clr = min(clr, dist - radius[k] - body_r)
            clr -= margin
            dx, dy, dz = pts[0, P - 1, 0] - goal[0], pts[0, P - 1, 1] - goal[1], pts[0, P - 1, 2] - goal[2]
            e = math.sqrt(dx * dx + dy * dy + dz * dz)
            c += wg * e / 0.1 + we * effort / (3 * S)
            if clr < 0.0:
                c += wc * (1.0 + -clr / 0.01)
            elif clr < near:
                r = 1.0 - clr / near
                c += wn * r * r
        if pruned:
            out[n] = c
            continue
        c = c + wt * e / 0.1
        out[n] = c
        n_kept, bound = keep_cheapest(kept, n_kept, keep, bound, c)


def compiled_rollout_costs(
    q0: np.ndarray,
    blocks: np.ndarray,
    goal: np.ndarray,
    opath: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    margin_m: float,
    config: MPCConfig = _DEFAULT_MPC,
    arm: Arm = ArmConfig(),
    keep: int = 0,
) -> np.ndarray:
    """:func:`rollout_costs` in one compiled call (the same arguments and checks; the same costs to
    ~1e-12 relative, tested): what :func:`plan` searches with.

    ``keep > 0`` asks only for the ``keep`` cheapest sequences' costs (the CEM's elites), as the
    one-segment :func:`cc_rl.policies.mpc.rollout_costs`: every term of the cost is >= 0, so a rollout whose
    running sum already exceeds the ``keep``-th smallest complete cost so far stops there, with that
    running sum (a lower bound, above every one of the ``keep`` cheapest) as its cost. The ``keep``
    cheapest, their costs and their stable order are those of the full computation."""
    q0, blocks, opath, arm = _checked(q0, blocks, opath, config, arm)
    if isinstance(keep, bool) or not isinstance(keep, (int, np.integer)) or keep < 0:
        raise ValueError(f"keep must be an int >= 0 (0: every sequence's full cost), got {keep!r}")
    c = config
    prm = np.zeros(8)
    prm[_P_BODY], prm[_P_MARGIN] = arm.body_radius_m, margin_m
    prm[_P_WG], prm[_P_WN], prm[_P_NEAR], prm[_P_WC] = c.goal_weight, c.near_weight, c.near_distance_m, c.collision_weight
    prm[_P_WE], prm[_P_WT] = c.effort_weight, c.terminal_weight
    out = np.empty(len(blocks))
    _rollout_costs_nb(
        q0,
        blocks,
        np.ascontiguousarray(goal, dtype=np.float64),
        opath,
        np.ascontiguousarray(radius, dtype=np.float64),
        np.ascontiguousarray(present, dtype=np.bool_),
        int(c.n_body),
        arm.tendon_distance_m,
        arm.max_tendon_speed_m_s * arm.dt_s,
        arm.tendon_min_m,
        arm.tendon_max_m,
        prm,
        out,
        int(keep),
    )
    return out


def directions(n_segments: int, blocks: int) -> np.ndarray:
    """The full-speed candidates (module docstring), each held for the whole horizon: (D, blocks, S, 3)."""
    g = full_speed_directions()  # (26, 3)
    out = []
    for j in range(n_segments):
        one = np.zeros((len(g), n_segments, 3))
        one[:, j] = g
        out.append(one)
    if n_segments > 1:
        out.append(np.repeat(g[:, None, :], n_segments, axis=1))
    return np.repeat(np.concatenate(out)[:, None], blocks, axis=1)


def plan(
    q: np.ndarray,
    goal: np.ndarray,
    opath: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    margin_m: float,
    field_action: np.ndarray,
    warm: Optional[np.ndarray],
    rng: np.random.Generator,
    config: MPCConfig = _DEFAULT_MPC,
    arm: Arm = ArmConfig(),
    reference: bool = False,
) -> np.ndarray:
    """The best block sequence (B, S, 3) in [-1, 1] for one arm: the cross-entropy search of
    :func:`cc_rl.policies.mpc.reference_plan` over ``3 S`` speeds. ``q`` (S, 3) tendon lengths (m), ``field_action``
    (S, 3) the field's normalised action, ``warm`` the last plan or None, ``rng`` the arm's sampler
    (``iterations`` draws of ``(samples, B, S, 3)`` normals); the rest as :func:`rollout_costs`.
    Candidates are costed by :func:`compiled_rollout_costs` (``reference=True``: by the numpy
    :func:`rollout_costs`, about 30x slower)."""
    q, arm = _check(q, arm)
    S, c = q.shape[0], config
    B = c.blocks
    field_action = np.asarray(field_action, dtype=np.float64)
    if field_action.shape != (S, 3) or (warm is not None and np.shape(warm) != (B, S, 3)):
        raise ValueError(f"field_action must have shape ({S}, 3) and warm ({B}, {S}, 3) or None")
    fixed = [np.broadcast_to(field_action, (B, S, 3)), np.zeros((B, S, 3))] + (
        [np.asarray(warm, dtype=np.float64)] if warm is not None else []
    )
    fixed_all = np.concatenate([np.stack(fixed), directions(S, B)])
    mean = np.array(warm, dtype=np.float64) if warm is not None else np.broadcast_to(field_action, (B, S, 3)).copy()
    if reference:
        return cross_entropy(lambda cand: rollout_costs(q, cand, goal, opath, radius, present, margin_m, c, arm), fixed_all, mean, c, rng)
    # only the elites' costs steer the search (and the best of them is returned): the rest may stop early
    return cross_entropy(
        lambda cand: compiled_rollout_costs(q, cand, goal, opath, radius, present, margin_m, c, arm, keep=c.elites), fixed_all, mean, c, rng
    )


__all__ = [
    "MAX_SEGMENTS",
    "body_points",
    "chain_points",
    "polyline_clearance",
    "rollout_costs",
    "compiled_rollout_costs",
    "directions",
    "plan",
]
