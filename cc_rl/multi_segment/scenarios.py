"""Episodes of the multi-segment arm (:mod:`cc_rl.envs.multi_segment_arm`): their scenarios, their
sampler and the avoidability certificate. A draw's content after its start and goal configurations
comes from one compiled call that consumes numpy's generator stream as the numpy reference does
(``reference=True``; the same floats to rounding, bit for bit where libm's trigonometry is numpy's);
the decisions that scan many candidates are compiled (the certificate, the goal's distance, the
start's clearance), any case within :data:`GUARD_M` of its threshold decided by numpy, so every
draw's verdict is the numpy definition's (:func:`reference_certificate`).

An episode is drawn as on one segment (:mod:`cc_rl.scenarios`): a start and a goal configuration of
all ``3 S`` tendons within their limits (the goal is the tip of the goal configuration), an initial
EKF estimate, spheres on straight lines that pass near a reference point of the body, and every noise
sample of the episode. A sphere's reference point is the backbone point at arc fraction ``ref_s``
(0 at the base, 1 at the tip; segment ``j`` covers ``[j / S, (j + 1) / S]``) of the configuration
``(1 - lambda) q_start + lambda q_goal``; the sphere passes it ``offset_m`` to one side, closest at
``crossing_time_s``.

Every accepted episode is **certified avoidable under the motor limit**: some configuration of the
fixed candidate set (:func:`candidate_targets`: stay, the goal configuration, then 256 fixed
configurations within the limits) is such that moving every tendon towards it at the motor limit and
then holding it keeps the whole true body (the polyline through ``n_points`` backbone points per
segment, with ``arm.body_radius_m``) at least ``avoid_margin_m`` from every sphere at every step. A
draw without one is rejected and drawn again (at most ``max_retries`` times).

Scenarios (:data:`SCENARIOS`):

==================  ===================================================================================
``random``          random start and goal, 1-3 spheres (3-8 mm, 0.02-0.08 m/s) crossing near any part of
                    the body along the start-goal motion
``middle-crossing`` one 5 mm sphere at 0.04 m/s crossing the middle of the arm (arc fraction 0.4-0.6:
                    the joint of two segments, the middle segment of three) beside the goal
                    configuration, where repulsion at the tip does not help
``opposite-bends``  the goal configuration bends every segment the same way (a C), and a slow sphere
                    (0.01-0.02 m/s) lingers on the inside of the proximal segment (``xi`` 0.6-0.9): the C
                    runs into it, so reaching the goal asks the proximal segment to bend less or the
                    other way than the distal ones (an S)
==================  ===================================================================================

The true arm is the model (no parameter mismatch on several segments).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Iterator, Optional, Tuple

import numpy as np

from cc_rl import _pcg64
from cc_rl._nb.alloc import empty
from cc_rl._nb.chain import chain_point, chain_points_into, chain_tip, polyline_reach
from cc_rl._nb.jit import jit_kernel, jit_kernel_py
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment.mpc import MAX_SEGMENTS, Arm, body_points
from cc_rl.reference import kinematics as kin
from cc_rl.reference.obstacles import LinearPath, first_clear_polyline, polyline_dist2_point, polyline_distance_paired, trajectory

#: Backbone points per segment of the true body's polyline (the joint counted once: ``S (n - 1) + 1``).
N_POINTS_PER_SEGMENT = 17
#: Where an absent sphere slot's centre is kept (m), as on one segment: far below the base.
PARKED_POSITION_M = np.array([0.0, 0.0, -1.0])
#: Fixed candidate configurations of the certificate beyond "stay" and "the goal configuration".
N_CANDIDATES = 256
#: The seed of that fixed set (it never depends on an episode's generator).
CANDIDATE_SEED = 20161


@dataclasses.dataclass(frozen=True)
class MultiSegmentScenario:
    """How one family of episodes is drawn (module docstring); ranges are ``(low, high)``."""

    name: str
    description: str
    goal_min_distance_m: float = 0.02
    #: "random": every tendon uniform in its limits; "c-shape": every segment bent the same way
    goal_mode: str = "random"
    #: "c-shape" goal: the bend ``kappa d`` of every segment (the tendons' relative length change)
    goal_bend: Tuple[float, float] = (0.06, 0.1)
    start_limit_margin_m: float = 0.002
    count: Tuple[int, int] = (1, 3)
    radius_m: Tuple[float, float] = (0.003, 0.008)
    speed_m_s: Tuple[float, float] = (0.02, 0.08)
    ref_lambda: Tuple[float, float] = (0.0, 1.0)
    ref_s: Tuple[float, float] = (0.2, 1.0)
    #: the reference point on this segment at ``xi = ref_s`` (its own backbone coordinate) instead of the
    #: whole arm's arc fraction (None)
    ref_segment: Optional[int] = None
    offset_m: Tuple[float, float] = (0.0, 0.015)
    #: "random": either side of the motion; "inside": towards the bend's centre (the goal's side)
    side: str = "random"
    elevation_rad: Tuple[float, float] = (0.0, 0.3)
    crossing_time_s: Tuple[float, float] = (1.5, 8.0)
    initial_clearance_m: float = 0.03
    avoid_margin_m: float = 0.003
    base_keepout_m: float = 0.02
    max_retries: int = 200

    def __post_init__(self) -> None:
        if self.goal_mode not in ("random", "c-shape"):
            raise ValueError(f"goal_mode must be 'random' or 'c-shape', got {self.goal_mode!r}")
        if self.side not in ("random", "inside"):
            raise ValueError(f"side must be 'random' or 'inside', got {self.side!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and not (len(v) == 2 and v[0] <= v[1]):
                raise ValueError(f"{f.name} must be a (low, high) range with low <= high, got {v!r}")
        if not (0.0 <= self.ref_s[0] and self.ref_s[1] <= 1.0):
            raise ValueError(f"ref_s must lie in [0, 1] (arc fraction from base to tip), got {self.ref_s!r}")
        if self.ref_segment is not None and not (isinstance(self.ref_segment, int) and self.ref_segment >= 0):
            raise ValueError(f"ref_segment must be None or a segment index >= 0, got {self.ref_segment!r}")


SCENARIOS: Dict[str, MultiSegmentScenario] = {
    s.name: s
    for s in (
        MultiSegmentScenario("random", "random start/goal, 1-3 spheres (3-8 mm, 0.02-0.08 m/s) crossing near the body"),
        MultiSegmentScenario(
            "middle-crossing",
            "one 5 mm sphere at 0.04 m/s crossing the middle of the arm beside the goal configuration",
            goal_min_distance_m=0.03,
            count=(1, 1),
            radius_m=(0.005, 0.005),
            speed_m_s=(0.04, 0.04),
            ref_lambda=(0.85, 1.0),
            ref_s=(0.4, 0.6),
            offset_m=(0.006, 0.012),
            elevation_rad=(0.0, 0.0),
            crossing_time_s=(3.0, 4.0),
            initial_clearance_m=0.04,
        ),
        MultiSegmentScenario(
            "opposite-bends",
            "a C-shaped goal configuration with a slow sphere on the inside of the proximal segment",
            goal_mode="c-shape",
            count=(1, 1),
            radius_m=(0.005, 0.008),
            speed_m_s=(0.01, 0.02),
            ref_lambda=(1.0, 1.0),
            ref_segment=0,
            ref_s=(0.6, 0.9),
            offset_m=(0.0, 0.006),
            side="inside",
            elevation_rad=(0.0, 0.0),
            crossing_time_s=(2.0, 4.0),
        ),
    )
}


def scenario_by_name(name: str) -> MultiSegmentScenario:
    """The bundled scenario ``name``; ValueError naming the choices."""
    if isinstance(name, MultiSegmentScenario):
        return name
    if name not in SCENARIOS:
        raise ValueError(f"unknown multi-segment scenario {name!r}; valid: {list(SCENARIOS)}")
    return SCENARIOS[name]


@dataclasses.dataclass(frozen=True, eq=False)
class MultiSegmentEpisode:
    """Everything random in one episode of ``S`` segments, ``m`` trackers, ``K`` slots, ``T`` steps (float64)."""

    q_true0: np.ndarray  # (S, 3) m
    q_hat0: np.ndarray  # (S, 3) m
    q_goal: np.ndarray  # (S, 3) m, the configuration whose tip is the goal (hidden)
    goal: np.ndarray  # (3,) m
    obstacle_radius: np.ndarray  # (K,) m, 0 where absent
    obstacle_present: np.ndarray  # (K,) bool
    obstacle_pos: np.ndarray  # (T+1, K, 3) m
    obstacle_vel: np.ndarray  # (T+1, K, 3) m/s
    tracker_noise: np.ndarray  # (T, m, 3) m, steps 1..T
    reading_missing: np.ndarray  # (T, m) bool
    obstacle_pos_noise: np.ndarray  # (T+1, K, 3) m
    obstacle_vel_noise: np.ndarray  # (T+1, K, 3) m/s
    #: (S, 3) m: the certified target (module docstring)
    certificate_q: np.ndarray


_CANDIDATES: Dict[Tuple[int, bytes, bytes], np.ndarray] = {}


def candidate_targets(n_segments: int, arm: Arm) -> np.ndarray:
    """The certificate's fixed candidates ``(N_CANDIDATES, S, 3)`` within each tendon's limits: the
    same for every episode (drawn once from :data:`CANDIDATE_SEED`)."""
    sa = ms.segmented(arm, n_segments)
    key = (n_segments, sa.tendon_min_m.tobytes(), sa.tendon_max_m.tobytes())
    if key not in _CANDIDATES:
        g = np.random.default_rng([CANDIDATE_SEED, n_segments])
        _CANDIDATES[key] = g.uniform(sa.tendon_min_m, sa.tendon_max_m, (N_CANDIDATES, n_segments, 3))
    return _CANDIDATES[key]


def move_and_hold(q0: np.ndarray, target: np.ndarray, arm: Arm, T: int) -> np.ndarray:
    """Tendon lengths ``(T + 1, S, 3)`` at steps 0..T when every tendon moves from ``q0`` towards
    ``target`` at its motor limit (``max_tendon_speed_m_s dt_s`` per step), then holds it."""
    sa = ms.segmented(arm, q0.shape[0])
    lim = (sa.max_tendon_speed_m_s * sa.dt_s) * np.arange(T + 1, dtype=np.float64)[:, None, None]
    return q0 + np.clip(target - q0, -lim, lim)


def paired_clearance(bodies: np.ndarray, centres: np.ndarray, radius: np.ndarray, body_radius_m: float) -> np.ndarray:
    """Clearance (m) of body ``t`` (polyline ``bodies[t]``, (T, P, 3)) to the spheres of step ``t``
    (``centres`` (T, K, 3), ``radius`` (K,)): shape (T, K)."""
    return polyline_distance_paired(bodies, centres) - radius - body_radius_m


def _reference_clear(
    c: int, q0: np.ndarray, cands: np.ndarray, held_bodies: np.ndarray, arrival: np.ndarray, obstacle_pos: np.ndarray,
    threshold: np.ndarray, radius: np.ndarray, arm: ms.SegmentedArm, margin_m: float, n_points: int,
) -> bool:  # fmt: skip
    """The certificate's verdict on candidate ``c`` in numpy (the definition): the held body clear of
    every sphere from its arrival on, and the moving body at least ``margin_m`` from them before."""
    T = obstacle_pos.shape[0] - 1
    n_move = min(int(arrival[c]), T + 1)  # steps 0 .. n_move - 1 are spent moving
    held = obstacle_pos[n_move:].reshape(-1, 3)
    if held.size and first_clear_polyline(held_bodies[c : c + 1], held, np.tile(threshold, T + 1 - n_move)) != 0:
        return False
    if n_move > 0:
        moving = body_points(move_and_hold(q0, cands[c], arm, n_move - 1), n_points, arm.tendon_distance_m)
        if np.any(paired_clearance(moving, obstacle_pos[:n_move], radius, arm.body_radius_m) < margin_m):
            return False
    return True


def _certificate_inputs(
    q0: np.ndarray, q_goal: np.ndarray, arm: Arm, n_points: int
) -> Tuple[ms.SegmentedArm, np.ndarray, np.ndarray, np.ndarray]:
    """The arm, the candidates (C, S, 3), their held bodies (numpy's) and their arrival steps."""
    arm, cands, arrival = _candidates(q0, q_goal, arm)
    return arm, cands, body_points(cands, n_points, arm.tendon_distance_m), arrival


def _candidates(q0: np.ndarray, q_goal: np.ndarray, arm: Arm) -> Tuple[ms.SegmentedArm, np.ndarray, np.ndarray]:
    """The arm, the certificate's candidates (C, S, 3) from ``q0`` and their arrival steps (C,)."""
    S = q0.shape[0]
    sa = ms.segmented(arm, S)
    cands = np.concatenate([q0[None], q_goal[None], candidate_targets(S, sa)])
    # the slowest tendon's steps; fl(x / v) grows with x, so with equal limits this is max |x| / v exactly
    arrival = np.ceil(np.max(np.abs(cands - q0) / (sa.max_tendon_speed_m_s * sa.dt_s), axis=(1, 2))).astype(np.int64)
    return sa, cands, arrival


def _reference_certified(
    q0: np.ndarray, q_goal: np.ndarray, obstacle_pos: np.ndarray, radius: np.ndarray, arm: Arm, margin_m: float, n_points: int
) -> Iterator[Tuple[int, np.ndarray]]:
    """The candidates that certify, in order, ``(index, candidate)``, judged by numpy one by one."""
    sa, cands, held_bodies, arrival = _certificate_inputs(q0, q_goal, arm, n_points)
    threshold = radius + sa.body_radius_m + margin_m
    for c in range(len(cands)):
        if _reference_clear(c, q0, cands, held_bodies, arrival, obstacle_pos, threshold, radius, sa, margin_m, n_points):
            yield c, cands[c]


def reference_certificate(
    q0: np.ndarray,
    q_goal: np.ndarray,
    obstacle_pos: np.ndarray,
    radius: np.ndarray,
    arm: Arm,
    margin_m: float,
    n_points: int = N_POINTS_PER_SEGMENT,
) -> Optional[np.ndarray]:
    """:func:`certificate` in numpy, candidate by candidate: the definition the compiled one is held to."""
    for _, cand in _reference_certified(q0, q_goal, obstacle_pos, radius, arm, margin_m, n_points):
        return cand.copy()
    return None


#: How near a compiled distance may come to a decision's threshold (m) before numpy decides: the
#: compiled body points differ from numpy's by at most a few 1e-15 m (numpy's truncated series of a
#: nearly straight segment), far inside this band.
GUARD_M = 1e-10


@jit_kernel
def _certify_from(
    start, q0, cands, held_own, held_fixed, arrival, obstacle_pos, radius, vstep, n_points, d, body_r, margin, guard, blocker
):  # fmt: skip
    """The compiled scan of :func:`reference_certificate` from candidate ``start``: ``(c, 1)`` for the
    first candidate clear by more than ``guard`` in every test, ``(c, 0)`` if a test of ``c`` falls
    within ``guard`` of its threshold and no other fails it (numpy must judge), ``(-1, -1)`` if none
    is. A held test that fails is remembered in ``blocker`` (2,) (step, sphere) and tried first on the
    next candidate: a verdict is a minimum over every step and sphere, so the order moves no decision.
    The held bodies (:func:`chain_points_into`) of stay and the goal configuration are ``held_own``
    (2, P, 3), those of the fixed candidates ``held_fixed`` (C - 2, P, 3)."""
    C, S = cands.shape[0], q0.shape[0]
    T, K = obstacle_pos.shape[0] - 1, obstacle_pos.shape[1]
    P = S * (n_points - 1) + 1
    body = empty((1, P, 3))  # written by the chain before it is read
    q = empty((S, 3))  # likewise
    for c in range(start, C):
        n_move = min(arrival[c], T + 1)
        fail, near = False, False
        if n_move <= T:
            held, h = (held_own, c) if c < 2 else (held_fixed, c - 2)
            b0, b1 = blocker[0], blocker[1]
            if K > 0 and n_move <= b0:  # the step and sphere that blocked the last candidate first
                lo = max(radius[b1] + body_r + margin - guard, 0.0)
                d2 = polyline_dist2_point(held, h, obstacle_pos[b0, b1, 0], obstacle_pos[b0, b1, 1], obstacle_pos[b0, b1, 2])
                if d2 < lo * lo:
                    fail = True
            if not fail:
                # the held body lies within ``reach`` of its centroid: a sphere centre farther than
                # reach + thr + guard is neither a fail nor a close call
                mx, my, mz, reach = polyline_reach(held, h)
                for t in range(n_move, T + 1):
                    for k in range(K):
                        thr = radius[k] + body_r + margin
                        ex, ey, ez = obstacle_pos[t, k, 0] - mx, obstacle_pos[t, k, 1] - my, obstacle_pos[t, k, 2] - mz
                        far = reach + thr + guard
                        if ex * ex + ey * ey + ez * ez > far * far:
                            continue
                        lo = max(thr - guard, 0.0)  # a fail below it, a close call up to thr + guard
                        d2 = polyline_dist2_point(held, h, obstacle_pos[t, k, 0], obstacle_pos[t, k, 1], obstacle_pos[t, k, 2])
                        if d2 < lo * lo:
                            fail = True
                            blocker[0], blocker[1] = t, k
                            break
                        if d2 < (thr + guard) * (thr + guard):
                            near = True
                    if fail:
                        break
        if not fail:
            for t in range(n_move):  # moving towards the candidate at the motor limit (move_and_hold)
                for j in range(S):
                    for e in range(3):
                        lim = vstep[j, e] * float(t)
                        q[j, e] = q0[j, e] + min(max(cands[c, j, e] - q0[j, e], -lim), lim)
                chain_points_into(q, n_points, d, body[0])
                mx, my, mz, reach = polyline_reach(body, 0)
                for k in range(K):
                    ex, ey, ez = obstacle_pos[t, k, 0] - mx, obstacle_pos[t, k, 1] - my, obstacle_pos[t, k, 2] - mz
                    far = reach + radius[k] + body_r + margin + guard
                    if ex * ex + ey * ey + ez * ez > far * far:  # as the held test's cull
                        continue
                    clr = math.sqrt(polyline_dist2_point(body, 0, obstacle_pos[t, k, 0], obstacle_pos[t, k, 1], obstacle_pos[t, k, 2]))
                    clr = clr - radius[k] - body_r
                    if clr < margin - guard:
                        fail = True
                        break
                    if clr < margin + guard:
                        near = True
                if fail:
                    break
        if not fail:
            return c, 0 if near else 1
    return -1, -1


@jit_kernel
def _held_bodies(qs, n_points, d, out):
    for c in range(qs.shape[0]):
        chain_points_into(qs[c], n_points, d, out[c])


_HELD: Dict[Tuple[int, bytes, bytes, bytes, int], np.ndarray] = {}


def _fixed_held_bodies(arm: ms.SegmentedArm, n_points: int) -> np.ndarray:
    """The compiled bodies (N_CANDIDATES, P, 3) of the fixed candidates held, the same for every
    episode of an arm: computed once per arm and body resolution (shared: never written after)."""
    S = arm.tendon_distance_m.shape[0]
    key = (S, arm.tendon_min_m.tobytes(), arm.tendon_max_m.tobytes(), arm.tendon_distance_m.tobytes(), n_points)
    held = _HELD.get(key)
    if held is None:
        held = np.empty((N_CANDIDATES, S * (n_points - 1) + 1, 3))  # every row written by the chain
        _held_bodies(candidate_targets(S, arm), n_points, arm.tendon_distance_m, held)
        if len(_HELD) >= 16:  # arms of their own per env: keep a few
            _HELD.clear()
        _HELD[key] = held
    return held


def _certified(
    q0: np.ndarray, q_goal: np.ndarray, obstacle_pos: np.ndarray, radius: np.ndarray, arm: Arm, margin_m: float, n_points: int
) -> Iterator[Tuple[int, np.ndarray]]:
    """The candidates that certify, in order: ``(index, candidate)``, decided by the compiled scan
    (:func:`_certify_from`) and, within :data:`GUARD_M` of a threshold, by numpy."""
    sa, cands, arrival = _candidates(q0, q_goal, arm)
    vstep = sa.max_tendon_speed_m_s * sa.dt_s
    opos = np.ascontiguousarray(obstacle_pos, dtype=np.float64)
    rad = np.ascontiguousarray(radius, dtype=np.float64)
    held_own = np.empty((2, q0.shape[0] * (n_points - 1) + 1, 3))  # both rows written by the chain
    _held_bodies(cands[:2], n_points, sa.tendon_distance_m, held_own)
    held_fixed = _fixed_held_bodies(sa, n_points)
    blocker = np.zeros(2, dtype=np.int64)
    held_bodies: Optional[np.ndarray] = None  # numpy's, made the first time numpy must judge
    start = 0
    while start < len(cands):
        c, status = _certify_from(
            start, q0, cands, held_own, held_fixed, arrival, opos, rad, vstep, n_points, sa.tendon_distance_m, sa.body_radius_m, margin_m,
            GUARD_M, blocker,
        )  # fmt: skip
        if c < 0:
            return
        if status == 0:
            if held_bodies is None:
                held_bodies = _certificate_inputs(q0, q_goal, sa, n_points)[2]
            thr = rad + sa.body_radius_m + margin_m
            if _reference_clear(c, q0, cands, held_bodies, arrival, opos, thr, rad, sa, margin_m, n_points):
                yield c, cands[c]
        else:
            yield c, cands[c]
        start = c + 1


def certificate(
    q0: np.ndarray,
    q_goal: np.ndarray,
    obstacle_pos: np.ndarray,
    radius: np.ndarray,
    arm: Arm,
    margin_m: float,
    n_points: int = N_POINTS_PER_SEGMENT,
) -> Optional[np.ndarray]:
    """The first candidate (stay, the goal configuration, then :func:`candidate_targets`) whose
    :func:`move_and_hold` keeps the true body at least ``margin_m`` from the present spheres
    (``obstacle_pos`` (T+1, K', 3), ``radius`` (K',)) at every step 0..T, or None.

    Compiled, with the decisions of :func:`reference_certificate`: a candidate whose distances all
    clear their thresholds by more than :data:`GUARD_M` either way is decided by the compiled scan, one
    within that band by numpy (:func:`certified_candidates` lists every candidate's verdict)."""
    for _, cand in _certified(q0, q_goal, obstacle_pos, radius, arm, margin_m, n_points):
        return cand.copy()
    return None


def certified_candidates(
    q0: np.ndarray,
    q_goal: np.ndarray,
    obstacle_pos: np.ndarray,
    radius: np.ndarray,
    arm: Arm,
    margin_m: float,
    n_points: int = N_POINTS_PER_SEGMENT,
    reference: bool = False,
) -> np.ndarray:
    """The indices of every candidate of :func:`certificate` that certifies (its first is the
    certificate), from the compiled scan, or from numpy candidate by candidate (``reference``)."""
    judged = _reference_certified if reference else _certified
    return np.array([c for c, _ in judged(q0, q_goal, obstacle_pos, radius, arm, margin_m, n_points)], dtype=np.int64)


def _u(rng: np.random.Generator, r: Tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _goal_configuration(rng: np.random.Generator, sc: MultiSegmentScenario, q0: np.ndarray, arm: ms.SegmentedArm) -> np.ndarray:
    S, lo, hi, d = q0.shape[0], arm.tendon_min_m, arm.tendon_max_m, arm.tendon_distance_m
    if sc.goal_mode == "c-shape":
        phi = rng.uniform(0.0, 2.0 * np.pi)
        bend = rng.uniform(sc.goal_bend[0], sc.goal_bend[1], S)  # kappa d of each segment
        if arm.uniform:  # one call on all segments: the arrays (and their trigonometry) of one ArmConfig
            one = arm.segments[0]
            q = kin.config_to_tendons(bend / one.tendon_distance_m, np.full(S, phi), np.full(S, one.rest_length_m), one.tendon_distance_m)
        else:
            q = np.stack([kin.config_to_tendons(np.asarray(bend)[j] / d[j], phi, arm.rest_length_m[j], d[j]) for j in range(S)])
        return np.clip(q, lo, hi)
    qgs = rng.uniform(lo, hi, (64, S, 3))  # 64 draws always consumed: the stream does not depend on the answer
    i = _first_far_goal(q0, qgs, d, sc.goal_min_distance_m, GUARD_M)
    if i < 0:  # a tip within the guard band of the distance: numpy decides (the definition)
        ok = np.linalg.norm(ms.tip_position(qgs, d) - ms.tip_position(q0, d), axis=-1) >= sc.goal_min_distance_m
        i = int(np.argmax(ok))
    return qgs[i]


@jit_kernel
def _first_far_goal(q0, qgs, d, min_distance, guard):
    """The first of the goal configurations ``qgs`` (G, S, 3) whose tip lies at least ``min_distance``
    from the tip of ``q0`` (0 if none does), from compiled tips; -1 if a tip within ``guard`` of that
    distance comes first (numpy must decide)."""
    S = q0.shape[0]
    Rb, tb = empty((S + 1, 3, 3)), empty((S + 1, 3))  # written by the chain before they are read
    x0, y0, z0 = chain_tip(q0, d, Rb, tb)
    for g in range(qgs.shape[0]):
        x, y, z = chain_tip(qgs[g], d, Rb, tb)
        dx, dy, dz = x - x0, y - y0, z - z0
        e = math.sqrt(dx * dx + dy * dy + dz * dz)
        if abs(e - min_distance) <= guard:
            return -1
        if e > min_distance:
            return g
    return 0


@jit_kernel
def _initial_clearance_verdict(q0, centres, radius, n_points, d, body_r, min_clearance, guard):
    """1 if the body of ``q0`` clears every sphere (``centres`` (K', 3), ``radius`` (K',)) by at least
    ``min_clearance`` (m), 0 if not, -1 if a clearance falls within ``guard`` of it (numpy must decide)."""
    S = q0.shape[0]
    body = empty((1, S * (n_points - 1) + 1, 3))  # written by the chain before it is read
    chain_points_into(q0, n_points, d, body[0])
    verdict = 1
    for k in range(centres.shape[0]):
        clr = math.sqrt(polyline_dist2_point(body, 0, centres[k, 0], centres[k, 1], centres[k, 2])) - radius[k] - body_r
        if clr < min_clearance - guard:
            return 0
        if clr < min_clearance + guard:
            verdict = -1
    return verdict


def sample_once(
    rng: np.random.Generator,
    sc: MultiSegmentScenario,
    n_segments: int,
    arm: Arm,
    tracker_noise_std_m: np.ndarray,
    missing_reading_prob: float,
    obstacle_noise_std: Tuple[float, float],
    T: int,
    K: int,
    n_points: int = N_POINTS_PER_SEGMENT,
    reference: bool = False,
) -> Tuple[MultiSegmentEpisode, Optional[str]]:
    """One draw and why it is rejected (None: accepted, with its certificate for a body of ``n_points``
    backbone points per segment). Its content after the start and goal configurations (the goal, the
    initial estimate, the spheres, every noise sample) comes from one compiled call, or from numpy
    (``reference``): the same generator stream and decisions, the same floats to rounding (tested)."""
    arm = ms.segmented(arm, n_segments)
    S, lo, hi = n_segments, arm.tendon_min_m, arm.tendon_max_m
    q0 = rng.uniform(lo + sc.start_limit_margin_m, hi - sc.start_limit_margin_m, (S, 3))
    qg = _goal_configuration(rng, sc, q0, arm)
    draw = _content_numpy if reference else _content_compiled
    content = draw(rng, sc, q0, qg, arm, np.asarray(tracker_noise_std_m, dtype=np.float64), missing_reading_prob, obstacle_noise_std, T, K)
    return _judged(dict(q_true0=q0, q_goal=qg, **dict(zip(_CONTENT_FIELDS, content))), sc, arm, n_points)


#: The episode's fields a draw's content holds, in the order both content functions return them.
_CONTENT_FIELDS = (
    "goal",
    "q_hat0",
    "obstacle_radius",
    "obstacle_present",
    "obstacle_pos",
    "obstacle_vel",
    "tracker_noise",
    "reading_missing",
    "obstacle_pos_noise",
    "obstacle_vel_noise",
)


def _content_numpy(
    rng: np.random.Generator,
    sc: MultiSegmentScenario,
    q0: np.ndarray,
    qg: np.ndarray,
    arm: ms.SegmentedArm,
    tracker_noise_std_m: np.ndarray,
    missing_reading_prob: float,
    obstacle_noise_std: Tuple[float, float],
    T: int,
    K: int,
) -> Tuple[np.ndarray, ...]:
    """The draw after the start and goal configurations, in numpy's generator calls and vector
    arithmetic (the reference of :func:`_content_compiled`; the goal and reference points from the
    compiled chain, as the envs compute their points): the goal, the initial estimate, the spheres and
    every noise sample, in the order of :data:`_CONTENT_FIELDS`."""
    S, lo, hi, d = q0.shape[0], arm.tendon_min_m, arm.tendon_max_m, arm.tendon_distance_m
    goal = np.array(chain_point(qg, S - 1, 1.0, d))
    q_hat0 = rng.uniform(lo, hi, (S, 3))
    n_obs = int(rng.integers(sc.count[0], sc.count[1] + 1))
    radius, present = np.zeros(K), np.zeros(K, dtype=bool)
    pos = np.tile(PARKED_POSITION_M, (T + 1, K, 1))
    vel = np.zeros((T + 1, K, 3))
    for k in range(K):
        # every slot's parameters are drawn, used or not: the stream does not depend on n_obs
        lam, s_ref = _u(rng, sc.ref_lambda), _u(rng, sc.ref_s)
        psi = rng.uniform(0.0, 2.0 * np.pi)
        elev = _u(rng, sc.elevation_rad) * rng.choice([-1.0, 1.0])
        side = rng.choice([-1.0, 1.0])
        offset, speed, tc, r = _u(rng, sc.offset_m), _u(rng, sc.speed_m_s), _u(rng, sc.crossing_time_s), _u(rng, sc.radius_m)
        if k >= n_obs:
            continue
        q_ref = (1.0 - lam) * q0 + lam * qg
        if sc.ref_segment is not None:  # that segment's own coordinate
            j, xi = min(sc.ref_segment, S - 1), s_ref
        else:  # the arc fraction of the whole arm
            j = min(int(s_ref * S), S - 1)
            xi = s_ref * S - j
        ref = np.array(chain_point(q_ref, j, float(xi), d))
        direction = np.array([np.cos(elev) * np.cos(psi), np.cos(elev) * np.sin(psi), np.sin(elev)])
        if sc.side == "inside":  # towards the bend's centre: the horizontal direction of the goal tip
            lateral = np.array([goal[0], goal[1], 0.0])
            normal = lateral / max(np.linalg.norm(lateral), 1e-12)
            direction = np.array([-normal[1], normal[0], 0.0])  # passing across it, horizontally
        else:
            normal = side * np.array([-np.sin(psi), np.cos(psi), 0.0])
        closest = ref + offset * normal
        pos[:, k], vel[:, k] = trajectory(LinearPath(closest - direction * speed * tc, direction * speed), r, T, arm.dt_s)
        radius[k], present[k] = r, True
    m = len(tracker_noise_std_m)
    tracker_noise = rng.standard_normal((T, m, 3)) * np.asarray(tracker_noise_std_m)[None, :, None]
    missing = rng.random((T, m)) < missing_reading_prob
    pn = rng.standard_normal((T + 1, K, 3)) * obstacle_noise_std[0]
    vn = rng.standard_normal((T + 1, K, 3)) * obstacle_noise_std[1]
    pn[:, ~present] = 0.0
    vn[:, ~present] = 0.0
    return goal, q_hat0, radius, present, pos, vel, tracker_noise, missing, pn, vn


# the scenario's numbers as _content_nb reads them
(_C_N0, _C_N1, _C_LAM0, _C_LAM1, _C_S0, _C_S1, _C_EL0, _C_EL1, _C_OFF0, _C_OFF1, _C_SPD0, _C_SPD1, _C_TC0, _C_TC1,
 _C_R0, _C_R1, _C_REFSEG, _C_INSIDE, _C_MISS, _C_PN, _C_VN, _C_DT, _C_N) = range(23)  # fmt: skip


def _content_params(sc: MultiSegmentScenario, missing_prob: float, obstacle_noise_std: Tuple[float, float], dt: float) -> np.ndarray:
    """The scenario's numbers of the draw, the readings' dropout and the sphere tracker's noise (``_C_*``)."""
    c = np.zeros(_C_N)
    c[[_C_N0, _C_N1]], c[[_C_LAM0, _C_LAM1]], c[[_C_S0, _C_S1]] = sc.count, sc.ref_lambda, sc.ref_s
    c[[_C_EL0, _C_EL1]], c[[_C_OFF0, _C_OFF1]], c[[_C_SPD0, _C_SPD1]] = sc.elevation_rad, sc.offset_m, sc.speed_m_s
    c[[_C_TC0, _C_TC1]], c[[_C_R0, _C_R1]] = sc.crossing_time_s, sc.radius_m
    c[_C_REFSEG] = -1.0 if sc.ref_segment is None else sc.ref_segment
    c[_C_INSIDE] = float(sc.side == "inside")
    c[_C_MISS], c[_C_PN], c[_C_VN], c[_C_DT] = missing_prob, obstacle_noise_std[0], obstacle_noise_std[1], dt
    return c


def _content_compiled(
    rng: np.random.Generator,
    sc: MultiSegmentScenario,
    q0: np.ndarray,
    qg: np.ndarray,
    arm: ms.SegmentedArm,
    tracker_noise_std_m: np.ndarray,
    missing_reading_prob: float,
    obstacle_noise_std: Tuple[float, float],
    T: int,
    K: int,
) -> Tuple[np.ndarray, ...]:
    """:func:`_content_numpy` in one compiled call: the same generator calls in the same order (numba's
    Generator methods and :mod:`cc_rl._pcg64`'s noise, numpy's numbers) and the same formulas, so the
    same floats where numpy's scalar trigonometry is libm's (tested)."""
    c = _content_params(sc, missing_reading_prob, obstacle_noise_std, arm.dt_s)
    return _content_nb(
        rng, _pcg64.native_next64_address(), q0, qg, arm.tendon_min_m, arm.tendon_max_m, arm.tendon_distance_m, c,
        tracker_noise_std_m, PARKED_POSITION_M, T, K, len(tracker_noise_std_m),
    )  # fmt: skip


@jit_kernel_py
def _content_nb(rng, native_next64, q0, qg, lo, hi, d, c, std, parked, T, K, m):
    """:func:`_content_compiled`'s kernel (``c`` from :func:`_content_params`)."""
    S = q0.shape[0]
    state_addr, next64 = _pcg64.bitgen_pointers(rng.bit_generator)  # type: ignore[call-arg, var-annotated]  # numba intrinsic
    native = native_next64 != 0 and next64 == native_next64
    gx, gy, gz = chain_point(qg, S - 1, 1.0, d)
    goal = np.array([gx, gy, gz])
    q_hat0 = empty((S, 3))
    for j in range(S):
        for e in range(3):  # rng.uniform(lo, hi, (S, 3)): low + (high - low) u, in C order
            q_hat0[j, e] = lo[j, e] + (hi[j, e] - lo[j, e]) * rng.random()
    n_obs = rng.integers(int(c[_C_N0]), int(c[_C_N1]) + 1)
    radius, present = np.zeros(K), np.zeros(K, dtype=np.bool_)
    pos, vel = empty((T + 1, K, 3)), np.zeros((T + 1, K, 3))
    q_ref = empty((S, 3))
    two_pi = 2.0 * np.pi
    for k in range(K):
        # every slot's parameters are drawn, used or not: the stream does not depend on n_obs
        lam, s_ref = rng.uniform(c[_C_LAM0], c[_C_LAM1]), rng.uniform(c[_C_S0], c[_C_S1])
        psi = rng.uniform(0.0, two_pi)
        elev = rng.uniform(c[_C_EL0], c[_C_EL1]) * (1.0 if rng.integers(0, 2) == 1 else -1.0)  # rng.choice([-1.0, 1.0])
        side = 1.0 if rng.integers(0, 2) == 1 else -1.0
        offset, speed = rng.uniform(c[_C_OFF0], c[_C_OFF1]), rng.uniform(c[_C_SPD0], c[_C_SPD1])
        tc, r = rng.uniform(c[_C_TC0], c[_C_TC1]), rng.uniform(c[_C_R0], c[_C_R1])
        if k >= n_obs:
            for t in range(T + 1):
                for e in range(3):
                    pos[t, k, e] = parked[e]
            continue
        for j in range(S):
            for e in range(3):
                q_ref[j, e] = (1.0 - lam) * q0[j, e] + lam * qg[j, e]
        if c[_C_REFSEG] >= 0.0:  # that segment's own coordinate
            j, xi = min(int(c[_C_REFSEG]), S - 1), s_ref
        else:  # the arc fraction of the whole arm
            j = min(int(s_ref * S), S - 1)
            xi = s_ref * S - j
        rx, ry, rz = chain_point(q_ref, j, xi, d)
        ce = math.cos(elev)
        dx, dy, dz = ce * math.cos(psi), ce * math.sin(psi), math.sin(elev)
        if c[_C_INSIDE] > 0.5:  # towards the bend's centre: the horizontal direction of the goal tip
            nrm = max(math.sqrt(goal[0] * goal[0] + goal[1] * goal[1]), 1e-12)
            nx, ny, nz = goal[0] / nrm, goal[1] / nrm, 0.0
            dx, dy, dz = -ny, nx, 0.0  # passing across it, horizontally
        else:
            nx, ny, nz = side * -math.sin(psi), side * math.cos(psi), 0.0
        vx, vy, vz = dx * speed, dy * speed, dz * speed
        sx, sy, sz = rx + offset * nx - vx * tc, ry + offset * ny - vy * tc, rz + offset * nz - vz * tc
        for t in range(T + 1):
            tt = t * c[_C_DT]
            pos[t, k, 0], pos[t, k, 1], pos[t, k, 2] = sx + tt * vx, sy + tt * vy, sz + tt * vz
            vel[t, k, 0], vel[t, k, 1], vel[t, k, 2] = vx, vy, vz
        radius[k], present[k] = r, True
    n_tr, n_ob = 3 * T * m, 3 * (T + 1) * K
    if native:
        buf = empty(n_tr + T * m + 2 * n_ob)
        _pcg64.fill(state_addr, buf, n_tr, T * m, False)
        _pcg64.fill(state_addr, buf[n_tr + T * m :], 2 * n_ob, 0, False)
        tn, u = buf[:n_tr].reshape((T, m, 3)).copy(), buf[n_tr : n_tr + T * m].reshape((T, m))
        pn = buf[n_tr + T * m : n_tr + T * m + n_ob].reshape((T + 1, K, 3)).copy()
        vn = buf[n_tr + T * m + n_ob :].reshape((T + 1, K, 3)).copy()
    else:
        tn, u = rng.standard_normal((T, m, 3)), rng.random((T, m))
        pn, vn = rng.standard_normal((T + 1, K, 3)), rng.standard_normal((T + 1, K, 3))
    for t in range(T):
        for i in range(m):
            for e in range(3):
                tn[t, i, e] = tn[t, i, e] * std[i]
    missing = np.zeros((T, m), dtype=np.bool_)
    for t in range(T):
        for i in range(m):
            missing[t, i] = u[t, i] < c[_C_MISS]
    for t in range(T + 1):
        for k in range(K):
            for e in range(3):
                pn[t, k, e] = pn[t, k, e] * c[_C_PN] if present[k] else 0.0
                vn[t, k, e] = vn[t, k, e] * c[_C_VN] if present[k] else 0.0
    return goal, q_hat0, radius, present, pos, vel, tn, missing, pn, vn


def _judged(
    ep: Dict[str, np.ndarray], sc: MultiSegmentScenario, arm: ms.SegmentedArm, n_points: int
) -> Tuple[MultiSegmentEpisode, Optional[str]]:
    """The draw ``ep`` as an episode and why it is rejected (None: accepted, with its certificate)."""
    q0, qg, d = ep["q_true0"], ep["q_goal"], arm.tendon_distance_m
    present, radius, pos = ep["obstacle_present"], ep["obstacle_radius"], ep["obstacle_pos"]
    T = pos.shape[0] - 1
    if not present.any():
        return MultiSegmentEpisode(**ep, certificate_q=q0.copy()), None
    p_pos, p_rad = pos[:, present], radius[present]
    clear = _initial_clearance_verdict(
        q0, np.ascontiguousarray(p_pos[0]), p_rad, n_points, d, arm.body_radius_m, sc.initial_clearance_m, GUARD_M
    )
    if clear < 0:  # within the guard band: numpy decides (the definition)
        body0 = body_points(q0, n_points, d)
        clear = int(not np.any(paired_clearance(body0[None], p_pos[:1], p_rad, arm.body_radius_m)[0] < sc.initial_clearance_m))
    if not clear:
        return MultiSegmentEpisode(**ep, certificate_q=q0), "initial_clearance"
    column = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, sc.base_keepout_m + 1e-12]]])
    keep = np.tile(p_rad + arm.body_radius_m + sc.avoid_margin_m, T + 1)
    if first_clear_polyline(column, p_pos.reshape(-1, 3), keep) != 0:
        return MultiSegmentEpisode(**ep, certificate_q=q0), "base_keepout"
    cert = certificate(q0, qg, p_pos, p_rad, arm, sc.avoid_margin_m, n_points)
    if cert is None:
        return MultiSegmentEpisode(**ep, certificate_q=q0), "not_avoidable"
    return MultiSegmentEpisode(**ep, certificate_q=cert), None


def sample_episode(
    rng: np.random.Generator,
    scenario: MultiSegmentScenario,
    n_segments: int,
    arm: Arm,
    tracker_noise_std_m: np.ndarray,
    missing_reading_prob: float = 0.0,
    obstacle_noise_std: Tuple[float, float] = (0.0, 0.0),
    T: int = 400,
    K: int = 3,
    n_points: int = N_POINTS_PER_SEGMENT,
    reference: bool = False,
) -> Tuple[MultiSegmentEpisode, Dict[str, int]]:
    """Draws until one is accepted (certified avoidable with the body of ``n_points`` backbone points
    per segment, the env's ``n_body_points``); ``(episode, rejections by reason)``. RuntimeError after
    ``scenario.max_retries`` rejected draws. ``reference``: every draw's content in numpy
    (:func:`sample_once`)."""
    if not 2 <= n_segments <= MAX_SEGMENTS:
        raise ValueError(f"n_segments must be 2 to {MAX_SEGMENTS} (one segment is cc_rl/TendonArmAvoid-v1), got {n_segments!r}")
    rejections: Dict[str, int] = {}
    for _ in range(scenario.max_retries):
        ep, reason = sample_once(
            rng, scenario, n_segments, arm, tracker_noise_std_m, missing_reading_prob, obstacle_noise_std, T, K, n_points, reference
        )
        if reason is None:
            return ep, rejections
        rejections[reason] = rejections.get(reason, 0) + 1
    raise RuntimeError(
        f"multi-segment scenario {scenario.name!r}: no acceptable episode in {scenario.max_retries} draws; rejections {rejections}"
    )


__all__ = [
    "SCENARIOS",
    "MultiSegmentScenario",
    "MultiSegmentEpisode",
    "scenario_by_name",
    "candidate_targets",
    "move_and_hold",
    "paired_clearance",
    "certificate",
    "reference_certificate",
    "certified_candidates",
    "sample_once",
    "sample_episode",
]
