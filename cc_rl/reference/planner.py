"""The paper's modified potential field (eqs. 14-18) as a batched numpy reference.

Spec (``envs/core.py`` re-implements it in numba and is tested equal to this to 1e-9)
--------------------------------------------------------------------------------------
Inputs carry arbitrary leading batch dims ``...``; ``K`` obstacle slots.

1. PSPs at ``xi = planner.psp_xi`` (1, 2/3, 1/3 for ``n_psp = 3``) if ``planner.whole_body`` else
   only ``xi = 1`` (repulsion at the tip only).
2. ``p_tip = position(q_hat, 1)``; ``v_att = -c (p_tip - goal)`` (eq. 15);
   ``u = DLS(J(q_hat, 1)) v_att`` with ``DLS(J) v = J^T (J J^T + damping² I)^-1 v`` in place of
   ``J^-1`` (regularised near singular J; equals ``J^-1`` as damping -> 0).
3. For every present obstacle ``j``: ``rho_k = |p_psp_k - p_Oj|`` for each PSP ``k``;
   ``k* = argmin_k rho_k`` (first on ties); if ``rho < rho0``:
   ``v_rep = eta (1/rho - 1/rho0) (1/rho²) (p_psp - p_O)/rho`` (eq. 16) and
   ``u += DLS(J(q_hat, xi_k*)) v_rep`` (eq. 18; one term per obstacle).
4. Saturate: ``m = max_i |u_i|``; if ``m > arm.max_tendon_speed_m_s``: ``u *= max / m``
   (direction preserved).

``rho`` is the distance to the obstacle CENTRE (paper eq. 16); the obstacle radius is not used.
All poses come from the estimate ``q_hat``.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from cc_rl.config import ArmConfig, PlannerConfig
from cc_rl.reference import kinematics


def _finite(a: object, name: str, last: int | None = 3) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if last is not None and (arr.ndim == 0 or arr.shape[-1] != last):
        raise ValueError(f"{name} must have shape (..., {last}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def check_estimate(q_hat: object) -> np.ndarray:
    """The estimate ``q_hat`` (..., 3) of a field's command as float64; ValueError naming a wrong last
    axis, a non-finite entry or a tendon length that is not positive (m)."""
    q = _finite(q_hat, "q_hat")
    if np.any(q <= 0.0):
        raise ValueError("q_hat must hold positive tendon lengths (m)")
    return q


def dls_solve(J: np.ndarray, v: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares ``J^T (J J^T + damping² I)^-1 v``; J (..., 3, n), v (..., 3) -> (..., n)
    (n = 3 for one segment, 3 S for an arm of S segments: the damped minimum-norm solution)."""
    J = _finite(J, "J", last=None)
    v = _finite(v, "v")
    if J.ndim < 2 or J.shape[-2] != 3 or J.shape[-1] < 1:
        raise ValueError(f"J must have shape (..., 3, n), got shape {J.shape}")
    damping = float(damping)
    if not np.isfinite(damping) or damping < 0.0:
        raise ValueError(f"damping must be finite and >= 0, got {damping}")
    A = J @ np.swapaxes(J, -1, -2) + damping**2 * np.eye(3)
    w = np.linalg.solve(A, v[..., None])
    return (np.swapaxes(J, -1, -2) @ w)[..., 0]


def repulsive_velocity(p: np.ndarray, p_obs: np.ndarray, eta: float, rho0: float) -> np.ndarray:
    """Eq. 16: ``eta (1/rho - 1/rho0) rho^-2 (p - p_obs)/rho`` if ``rho < rho0`` else 0 (m/s), (..., 3).

    ``p``, ``p_obs`` (m) broadcast against each other. ``rho = 0`` (coincident points) is an error.
    """
    p = _finite(p, "p")
    p_obs = _finite(p_obs, "p_obs")
    eta, rho0 = float(eta), float(rho0)
    if not np.isfinite(eta) or eta < 0.0:
        raise ValueError(f"eta must be finite and >= 0, got {eta}")
    if not np.isfinite(rho0) or rho0 <= 0.0:
        raise ValueError(f"rho0 must be finite and > 0, got {rho0}")
    diff = p - p_obs
    rho = np.linalg.norm(diff, axis=-1)
    if np.any(rho == 0.0):
        raise ValueError("p coincides with p_obs (rho = 0): repulsion undefined")
    rho_safe = np.where(rho < rho0, rho, rho0)  # avoid work outside the influence zone
    gain = np.where(rho < rho0, eta * (1.0 / rho_safe - 1.0 / rho0) / rho_safe**3, 0.0)
    return gain[..., None] * diff


def planner_action(
    q_hat: np.ndarray,
    goal: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_present: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
    arm: ArmConfig = ArmConfig(),
) -> np.ndarray:
    """Tendon speeds ``u`` (m/s), shape (..., 3), from the potential field on the estimate.

    q_hat (..., 3) m; goal (..., 3) m; obstacle_pos (..., K, 3) m; obstacle_present (..., K) bool.
    Leading dims broadcast. See the module docstring for the exact algorithm.
    """
    if not isinstance(planner, PlannerConfig):
        raise ValueError(f"planner must be a PlannerConfig, got {type(planner).__name__}")
    if not isinstance(arm, ArmConfig):
        raise ValueError(f"arm must be an ArmConfig, got {type(arm).__name__}")
    q_hat = check_estimate(q_hat)
    batch, goal, obstacle_pos, present = field_inputs(goal, obstacle_pos, obstacle_present, q_hat.shape[:-1])
    q_hat = np.broadcast_to(q_hat, batch + (3,))
    d = arm.tendon_distance_m

    xi = np.asarray(planner.psp_xi if planner.whole_body else (1.0,), dtype=np.float64)  # (M,)
    return field_action(
        kinematics.position(q_hat, 1.0, d),
        kinematics.jacobian(q_hat, 1.0, d),
        goal,
        kinematics.position(q_hat[..., None, :], xi, d),
        kinematics.jacobian(q_hat[..., None, :], xi, d),
        obstacle_pos,
        present,
        planner,
        arm,
    )


def field_inputs(
    goal: np.ndarray, obstacle_pos: np.ndarray, obstacle_present: np.ndarray, q_batch: Tuple[int, ...]
) -> Tuple[Tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
    """The goal (..., 3) m, the tracked obstacles (..., K, 3) m and their flags (..., K) bool of a
    field's command, checked (ValueError naming the input) and broadcast against each other and the
    estimate's batch shape ``q_batch``; returns ``(batch, goal, obstacle_pos, present)``."""
    goal = _finite(goal, "goal")
    obstacle_pos = _finite(obstacle_pos, "obstacle_pos")
    if obstacle_pos.ndim < 2:
        raise ValueError(f"obstacle_pos must have shape (..., K, 3), got shape {obstacle_pos.shape}")
    present = np.asarray(obstacle_present)
    if present.dtype != np.bool_:
        raise ValueError(f"obstacle_present must be a bool array, got dtype {present.dtype}")
    if present.ndim < 1 or present.shape[-1] != obstacle_pos.shape[-2]:
        raise ValueError(f"obstacle_present must have shape (..., K) with K = {obstacle_pos.shape[-2]}, got shape {present.shape}")
    batch = np.broadcast_shapes(q_batch, goal.shape[:-1], obstacle_pos.shape[:-2], present.shape[:-1])
    goal = np.broadcast_to(goal, batch + (3,))
    obstacle_pos = np.broadcast_to(obstacle_pos, batch + obstacle_pos.shape[-2:])
    present = np.broadcast_to(present, batch + present.shape[-1:])
    return batch, goal, obstacle_pos, present


def field_action(
    p_tip: np.ndarray,
    J_tip: np.ndarray,
    goal: np.ndarray,
    psp: np.ndarray,
    J_psp: np.ndarray,
    obstacle_pos: np.ndarray,
    present: np.ndarray,
    planner: PlannerConfig,
    arm: ArmConfig,
    max_speed_m_s: Optional[np.ndarray] = None,
) -> np.ndarray:
    """Steps 2-4 of the module docstring on given poses: the tip ``p_tip`` (..., 3) and its Jacobian
    ``J_tip`` (..., 3, n), the PSPs ``psp`` (..., M, 3) in the field's order and their Jacobians
    ``J_psp`` (..., M, 3, n); inputs broadcast to one batch shape. Returns the ``n`` tendon speeds
    (m/s), saturated at ``arm.max_tendon_speed_m_s``, or at ``max_speed_m_s`` (n,), one motor limit per
    tendon, if given: the whole vector scaled by the largest ``|u_i| / v_i`` above 1, which with equal
    limits is the same float operations. :func:`planner_action` gives it one segment's poses,
    :mod:`cc_rl.multi_segment.planner` those of a chain."""
    # Attraction at the tip (eq. 15), mapped by the DLS inverse of the tip Jacobian.
    u = dls_solve(J_tip, -planner.attraction_gain_1_s * (p_tip - goal), planner.damping)

    # Distances PSP -> obstacle centre: (..., K, M); argmin returns the first minimum on ties.
    diff = psp[..., None, :, :] - obstacle_pos[..., :, None, :]
    rho_all = np.linalg.norm(diff, axis=-1)
    k_star = np.argmin(rho_all, axis=-1)  # (..., K)
    p_near = np.take_along_axis(psp[..., None, :, :], k_star[..., None, None], axis=-2)[..., 0, :]  # (..., K, 3)
    J_near = np.take_along_axis(J_psp[..., None, :, :, :], k_star[..., None, None, None], axis=-3)[..., 0, :, :]
    rho = np.linalg.norm(p_near - obstacle_pos, axis=-1)
    active = present & (rho < planner.influence_distance_m)
    # Inactive slots get a dummy, harmless geometry so that the vectorised formula stays finite.
    p_near = np.where(active[..., None], p_near, obstacle_pos + planner.influence_distance_m)
    v_rep = repulsive_velocity(p_near, obstacle_pos, planner.repulsion_gain, planner.influence_distance_m)
    v_rep = np.where(active[..., None], v_rep, 0.0)
    u = u + dls_solve(J_near, v_rep, planner.damping).sum(axis=-2)

    # Saturate by scaling the whole vector (direction preserved).
    if max_speed_m_s is not None:
        # the largest fraction of its own limit any tendon asks for; vmax / |u_i| falls as |u_i| grows,
        # so with equal limits the smallest quotient is vmax / max |u_i|, float for float
        a = np.abs(u)
        factor = np.min(np.where(a > 0, max_speed_m_s / np.where(a > 0, a, 1.0), np.inf), axis=-1, keepdims=True)
        return np.where(factor < 1.0, u * factor, u)
    m = np.max(np.abs(u), axis=-1, keepdims=True)
    vmax = arm.max_tendon_speed_m_s
    return np.where(m > vmax, u * (vmax / np.where(m > 0, m, 1.0)), u)


def normalized_action(
    q_hat: np.ndarray,
    goal: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_present: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
    arm: ArmConfig = ArmConfig(),
) -> np.ndarray:
    """The planner's tendon speeds as an env action (..., 3): :func:`planner_action` divided by
    ``arm.max_tendon_speed_m_s``, clipped to [-1, 1], float32 like the action space (same inputs)."""
    u = planner_action(q_hat, goal, obstacle_pos, obstacle_present, planner, arm)
    return np.clip(u / arm.max_tendon_speed_m_s, -1.0, 1.0).astype(np.float32)
