"""The planner with a horizon on an arm of S segments: :mod:`cc_rl.mpc`'s cross-entropy search over
the ``3 S`` tendon speeds. A numpy reference (as :mod:`cc_rl.multi_segment_planner` is for the field):
every candidate of an iteration is rolled out in one vectorised pass.

The cost of a sequence is :mod:`cc_rl.mpc`'s, term for term (goal distance of the tip, near and
collision terms of the clearance, effort, terminal goal distance), on the nominal model
``q_{h+1} = clip(q_h + v_max dt a_h, q_min, q_max)`` of every tendon, with

* the body a polyline through ``n_body`` backbone points of every segment (``xi = i / (n_body - 1)``;
  the joint between two segments is one point), ``S (n_body - 1) + 1`` points in all;
* the clearance the distance of each predicted sphere centre to that polyline, less the sphere's
  radius, the body radius and the margin (:data:`cc_rl._nb.geometry.CLEARANCE_NO_OBSTACLE` with no
  sphere present, as on one segment);
* the effort the mean of ``a^2`` over all ``3 S`` speeds.

The fixed candidates of the first iteration: the field's action held (:mod:`cc_rl.multi_segment_planner`),
standing still, the last plan, and the full-speed directions: ``{-1, 0, 1}^3 \\ 0`` for one segment with
the others still (``26 S``) and for all segments together (26). For ``S = 1`` those are the 26 of
:mod:`cc_rl.mpc`, and the costs are its compiled rollouts' to rounding (tested): the one-segment MPC is
this search with the same draws.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from cc_rl import multi_segment as ms
from cc_rl._nb.geometry import CLEARANCE_NO_OBSTACLE
from cc_rl.config import ArmConfig
from cc_rl.mpc import MPCConfig, cross_entropy, full_speed_directions
from cc_rl.obstacles import polyline_distance

#: Segments the reference supports (the paper's future work: two or three sections).
MAX_SEGMENTS = 3
_DEFAULT_MPC = MPCConfig()


def body_points(q: np.ndarray, n_body: int, d: float) -> np.ndarray:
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
    (:func:`cc_rl.obstacles.polyline_distance`), less its radius and ``body_radius_m`` (m); ``centres``
    (K, 3), ``radius``/``present`` (K,). :data:`CLEARANCE_NO_OBSTACLE` where no sphere is present."""
    lead = points.shape[:-2]
    if not np.any(present):
        return np.full(lead, CLEARANCE_NO_OBSTACLE)
    dist = polyline_distance(points.reshape((-1,) + points.shape[-2:]), centres).reshape(lead + (len(radius),))
    return np.where(present, dist - radius - body_radius_m, np.inf).min(axis=-1)


def _check(q: np.ndarray, arm: ArmConfig) -> np.ndarray:
    q, _ = ms.check_arm(q, arm.tendon_distance_m)
    if q.ndim != 2 or not 1 <= q.shape[0] <= MAX_SEGMENTS:
        raise ValueError(f"q must be one arm of 1 to {MAX_SEGMENTS} segments, shape (S, 3), got shape {q.shape}")
    return q


def rollout_costs(
    q0: np.ndarray,
    blocks: np.ndarray,
    goal: np.ndarray,
    opath: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    margin_m: float,
    config: MPCConfig = _DEFAULT_MPC,
    arm: ArmConfig = ArmConfig(),
) -> np.ndarray:
    """Cost (module docstring) of each of the N sequences ``blocks`` (N, B, S, 3) in [-1, 1] from the
    tendon lengths ``q0`` (S, 3) m, each block held for H / B steps; ``goal`` (3,) m, ``opath`` (H, K, 3)
    the predicted sphere centres after each step, ``radius``/``present`` (K,). Returns (N,)."""
    q0 = _check(q0, arm)
    S = q0.shape[0]
    blocks = np.asarray(blocks, dtype=np.float64)
    H, B = config.horizon_steps, config.blocks
    if blocks.ndim != 4 or blocks.shape[1:] != (B, S, 3):
        raise ValueError(f"blocks must have shape (N, {B}, {S}, 3) (N sequences of {B} blocks of 3S speeds), got {blocks.shape}")
    if np.asarray(opath).shape[:1] != (H,) or np.asarray(opath).shape[-1:] != (3,):
        raise ValueError(f"opath must have shape ({H}, K, 3), got {np.asarray(opath).shape}")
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
    arm: ArmConfig = ArmConfig(),
) -> np.ndarray:
    """The best block sequence (B, S, 3) in [-1, 1] for one arm: the cross-entropy search of
    :func:`cc_rl.mpc.reference_plan` over ``3 S`` speeds. ``q`` (S, 3) tendon lengths (m), ``field_action``
    (S, 3) the field's normalised action, ``warm`` the last plan or None, ``rng`` the arm's sampler
    (``iterations`` draws of ``(samples, B, S, 3)`` normals); the rest as :func:`rollout_costs`."""
    q = _check(q, arm)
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
    return cross_entropy(lambda cand: rollout_costs(q, cand, goal, opath, radius, present, margin_m, c, arm), fixed_all, mean, c, rng)


__all__ = ["MAX_SEGMENTS", "body_points", "polyline_clearance", "rollout_costs", "directions", "plan"]
