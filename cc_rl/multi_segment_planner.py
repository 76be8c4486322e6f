"""The whole-body potential field (docs/model.md §5, eqs. 14-18) on an arm of S segments: PSPs along
every segment, each mapped to all ``3 S`` tendon speeds through the Jacobian of the whole chain
(:func:`cc_rl.multi_segment.jacobian`). A numpy reference, as :mod:`cc_rl.planner` is for one segment.

* PSPs at ``planner.psp_xi`` of every segment, from the tip down: ``(S-1, 1), (S-1, 2/3), ...,
  (0, 1/3)`` for ``n_psp = 3`` (the first wins a tie of distances), or the tip alone when
  ``planner.whole_body`` is False.
* The DLS inverse of a ``3 x 3 S`` Jacobian is the damped minimum-norm solution
  (:func:`cc_rl.planner.dls_solve`): of all tendon speeds that give a point the field's velocity,
  the smallest.
* Saturation scales the whole ``3 S`` vector so that no tendon exceeds the motor limit.

With ``S = 1`` this is :func:`cc_rl.planner.planner_action` bit for bit.
"""

from __future__ import annotations

import numpy as np

from cc_rl import multi_segment as ms
from cc_rl.config import ArmConfig, PlannerConfig
from cc_rl.planner import dls_solve, repulsive_velocity


def _psp_layout(n_segments: int, planner: PlannerConfig) -> tuple[list[int], np.ndarray]:
    """The segments that carry PSPs (tip first) and the PSPs' ``xi`` on each."""
    if not planner.whole_body:
        return [n_segments - 1], np.array([1.0])
    return list(range(n_segments - 1, -1, -1)), np.asarray(planner.psp_xi, dtype=np.float64)


def psp_points(n_segments: int, planner: PlannerConfig = PlannerConfig()) -> list[tuple[int, float]]:
    """The PSPs ``(segment, xi)`` of an arm of ``n_segments``, in the field's order (tip first)."""
    segs, xis = _psp_layout(n_segments, planner)
    return [(j, float(xi)) for j in segs for xi in xis]


def planner_action(
    q_hat: np.ndarray,
    goal: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_present: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
    arm: ArmConfig = ArmConfig(),
) -> np.ndarray:
    """Tendon speeds ``u`` (m/s), shape (..., S, 3), from the field on the estimate ``q_hat``
    (..., S, 3) m; goal (..., 3) m; obstacle_pos (..., K, 3) m; obstacle_present (..., K) bool."""
    if not isinstance(planner, PlannerConfig):
        raise ValueError(f"planner must be a PlannerConfig, got {type(planner).__name__}")
    if not isinstance(arm, ArmConfig):
        raise ValueError(f"arm must be an ArmConfig, got {type(arm).__name__}")
    q_hat = np.asarray(q_hat, dtype=np.float64)
    ms.position(q_hat, 0, 0.0)  # a ValueError naming a bad shape or value of q_hat
    S = q_hat.shape[-2]
    goal = np.asarray(goal, dtype=np.float64)
    obstacle_pos = np.asarray(obstacle_pos, dtype=np.float64)
    present = np.asarray(obstacle_present)
    if goal.ndim < 1 or goal.shape[-1] != 3 or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be finite, of shape (..., 3), got shape {goal.shape}")
    if obstacle_pos.ndim < 2 or obstacle_pos.shape[-1] != 3 or not np.all(np.isfinite(obstacle_pos)):
        raise ValueError(f"obstacle_pos must be finite, of shape (..., K, 3), got shape {obstacle_pos.shape}")
    if present.dtype != np.bool_ or present.ndim < 1 or present.shape[-1] != obstacle_pos.shape[-2]:
        raise ValueError(f"obstacle_present must be a bool array of shape (..., K) with K = {obstacle_pos.shape[-2]}")
    d = arm.tendon_distance_m
    batch = np.broadcast_shapes(q_hat.shape[:-2], goal.shape[:-1], obstacle_pos.shape[:-2], present.shape[:-1])
    q_hat = np.broadcast_to(q_hat, batch + (S, 3))
    goal = np.broadcast_to(goal, batch + (3,))
    obstacle_pos = np.broadcast_to(obstacle_pos, batch + obstacle_pos.shape[-2:])
    present = np.broadcast_to(present, batch + present.shape[-1:])

    # Attraction at the tip (eq. 15), by the DLS inverse of the tip's Jacobian against all tendons.
    p_tip = ms.position(q_hat, S - 1, 1.0, d)
    u = dls_solve(ms.jacobian(q_hat, S - 1, 1.0, d), -planner.attraction_gain_1_s * (p_tip - goal), planner.damping)

    # The PSPs of each segment, in the field's order: (..., M, 3) and (..., M, 3, 3 S).
    segs, xis = _psp_layout(S, planner)
    psp = np.concatenate([ms.position(q_hat[..., None, :, :], j, xis, d) for j in segs], axis=-2)
    J_psp = np.concatenate([ms.jacobian(q_hat[..., None, :, :], j, xis, d) for j in segs], axis=-3)
    # Each obstacle repels its nearest PSP (eq. 16-18); argmin returns the first minimum on ties.
    diff = psp[..., None, :, :] - obstacle_pos[..., :, None, :]
    rho_all = np.linalg.norm(diff, axis=-1)
    k_star = np.argmin(rho_all, axis=-1)  # (..., K)
    p_near = np.take_along_axis(psp[..., None, :, :], k_star[..., None, None], axis=-2)[..., 0, :]
    J_near = np.take_along_axis(J_psp[..., None, :, :, :], k_star[..., None, None, None], axis=-3)[..., 0, :, :]
    rho = np.linalg.norm(p_near - obstacle_pos, axis=-1)
    active = present & (rho < planner.influence_distance_m)
    p_near = np.where(active[..., None], p_near, obstacle_pos + planner.influence_distance_m)  # finite where inactive
    v_rep = repulsive_velocity(p_near, obstacle_pos, planner.repulsion_gain, planner.influence_distance_m)
    v_rep = np.where(active[..., None], v_rep, 0.0)
    u = u + dls_solve(J_near, v_rep, planner.damping).sum(axis=-2)

    m = np.max(np.abs(u), axis=-1, keepdims=True)
    vmax = arm.max_tendon_speed_m_s
    u = np.where(m > vmax, u * (vmax / np.where(m > 0, m, 1.0)), u)
    return u.reshape(batch + (S, 3))


__all__ = ["psp_points", "planner_action"]
