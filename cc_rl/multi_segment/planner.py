"""The whole-body potential field (docs/model.md §5, eqs. 14-18) on an arm of S segments: PSPs along
every segment, each mapped to all ``3 S`` tendon speeds through the Jacobian of the whole chain
(:func:`cc_rl.multi_segment.kinematics.jacobian`). A numpy reference, as :mod:`cc_rl.reference.planner` is for one segment.

* PSPs at ``planner.psp_xi`` of every segment, from the tip down: ``(S-1, 1), (S-1, 2/3), ...,
  (0, 1/3)`` for ``n_psp = 3`` (the first wins a tie of distances), or the tip alone when
  ``planner.whole_body`` is False.
* The DLS inverse of a ``3 x 3 S`` Jacobian is the damped minimum-norm solution
  (:func:`cc_rl.reference.planner.dls_solve`): of all tendon speeds that give a point the field's velocity,
  the smallest.
* Saturation scales the whole ``3 S`` vector so that no tendon exceeds its motor limit (each
  segment's own, on a :class:`~cc_rl.multi_segment.kinematics.SegmentedArm`).

With ``S = 1`` this is :func:`cc_rl.reference.planner.planner_action` bit for bit. :func:`planner_action_one`
is the same field for one arm in one compiled call (:func:`cc_rl._nb.chain.chain_field`), equal to
:func:`planner_action` to ~1e-12 relative (tested); the multi-segment env and its field policy use it.
"""

from __future__ import annotations

from typing import Optional, Tuple, Union

import numpy as np

from cc_rl.config import ArmConfig, PlannerConfig
from cc_rl.multi_segment import kinematics as ms
from cc_rl.reference.planner import field_action, field_inputs

Arm = Union[ArmConfig, ms.SegmentedArm]


def psp_layout(n_segments: int, planner: PlannerConfig) -> tuple[list[int], np.ndarray]:
    """The segments that carry PSPs (tip first) and the PSPs' ``xi`` on each."""
    if not planner.whole_body:
        return [n_segments - 1], np.array([1.0])
    return list(range(n_segments - 1, -1, -1)), np.asarray(planner.psp_xi, dtype=np.float64)


def speed_limits(arm: Arm, n_segments: int) -> Tuple[ArmConfig, Optional[np.ndarray]]:
    """The field's saturation for ``arm``: ``(an ArmConfig, None)`` when every tendon has the same
    motor limit (the one-segment saturation), else ``(the first segment's, the 3 S limits)``."""
    sa = ms.segmented(arm, n_segments)
    same = bool(np.all(sa.max_tendon_speed_m_s == sa.max_tendon_speed_m_s.flat[0]))
    return sa.segments[0], (None if same else sa.max_tendon_speed_m_s.reshape(-1))


def psp_points(n_segments: int, planner: PlannerConfig = PlannerConfig()) -> list[tuple[int, float]]:
    """The PSPs ``(segment, xi)`` of an arm of ``n_segments``, in the field's order (tip first)."""
    segs, xis = psp_layout(n_segments, planner)
    return [(j, float(xi)) for j in segs for xi in xis]


def planner_action(
    q_hat: np.ndarray,
    goal: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_present: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
    arm: Arm = ArmConfig(),
) -> np.ndarray:
    """Tendon speeds ``u`` (m/s), shape (..., S, 3), from the field on the estimate ``q_hat``
    (..., S, 3) m; goal (..., 3) m; obstacle_pos (..., K, 3) m; obstacle_present (..., K) bool;
    ``arm`` one ArmConfig for every segment or a SegmentedArm."""
    if not isinstance(planner, PlannerConfig):
        raise ValueError(f"planner must be a PlannerConfig, got {type(planner).__name__}")
    q_hat, _ = ms.check_arm(q_hat)
    S = q_hat.shape[-2]
    one, vmax = speed_limits(arm, S)
    batch, goal, obstacle_pos, present = field_inputs(goal, obstacle_pos, obstacle_present, q_hat.shape[:-2])
    q_hat = np.broadcast_to(q_hat, batch + (S, 3))
    d = ms.segmented(arm, S).tendon_distance_m

    segs, xis = psp_layout(S, planner)
    u = field_action(
        ms.position(q_hat, S - 1, 1.0, d),
        ms.jacobian(q_hat, S - 1, 1.0, d),
        goal,
        np.concatenate([ms.position(q_hat[..., None, :, :], j, xis, d) for j in segs], axis=-2),
        np.concatenate([ms.jacobian(q_hat[..., None, :, :], j, xis, d) for j in segs], axis=-3),
        obstacle_pos,
        present,
        planner,
        one,
        vmax,
    )
    return u.reshape(batch + (S, 3))


def field_points(n_segments: int, planner: PlannerConfig) -> Tuple[np.ndarray, np.ndarray]:
    """The points the field reads, ``(segment (P,) int64, xi (P,))``: the tip, then the PSPs in the
    field's order (:func:`psp_layout`)."""
    segs, xis = psp_layout(n_segments, planner)
    seg = np.concatenate([[n_segments - 1], np.repeat(segs, len(xis))]).astype(np.int64)
    return seg, np.concatenate([[1.0], np.tile(xis, len(segs))])


def field_gains(planner: PlannerConfig) -> np.ndarray:
    """The field's gains as :func:`cc_rl._nb.chain.chain_field` reads them: (attraction 1/s,
    repulsion gain, influence distance m, damping)."""
    return np.array([planner.attraction_gain_1_s, planner.repulsion_gain, planner.influence_distance_m, planner.damping])


def planner_action_one(
    q_hat: np.ndarray,
    goal: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_present: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
    arm: Arm = ArmConfig(),
) -> np.ndarray:
    """:func:`planner_action` of one arm, ``q_hat`` (S, 3), goal (3,), obstacle_pos (K, 3),
    obstacle_present (K,): the tendon speeds (S, 3) m/s in one compiled call
    (:func:`cc_rl._nb.chain.chain_field`, equal to the numpy field to ~1e-12 relative, tested); what
    the multi-segment env's residual base, its batched env and its field policy command."""
    from cc_rl._nb.chain import chain_field

    q = np.ascontiguousarray(q_hat, dtype=np.float64)
    S = q.shape[0]
    sa = ms.segmented(arm, S)
    seg, xi = field_points(S, planner)
    Rb, tb, dR, de = np.empty((S + 1, 3, 3)), np.empty((S + 1, 3)), np.empty((S, 3, 3, 3)), np.empty((S, 3, 3))  # the kernel's scratch
    pos, J, rep, u = np.empty((len(seg), 3)), np.empty((len(seg), 3, 3 * S)), np.empty(3 * S), np.empty(3 * S)  # likewise
    chain_field(
        q,
        np.ascontiguousarray(goal, dtype=np.float64),
        np.ascontiguousarray(obstacle_pos, dtype=np.float64),
        np.ascontiguousarray(obstacle_present, dtype=np.bool_),
        seg,
        xi,
        sa.tendon_distance_m,
        field_gains(planner),
        np.ascontiguousarray(sa.max_tendon_speed_m_s.reshape(-1)),
        Rb,
        tb,
        dR,
        de,
        pos,
        J,
        rep,
        u,
    )
    return u.reshape(S, 3)


__all__ = ["psp_points", "field_points", "field_gains", "planner_action", "planner_action_one"]
