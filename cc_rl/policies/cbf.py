"""A classical safety filter: the potential field's action, corrected by a control barrier function.

``tuned+cbf`` applies the tendon speed nearest to the ``tuned`` field's that keeps, for every tracked
sphere ``j``, the discrete-time barrier condition on the EKF estimate

``h_j(t+1) >= (1 - gamma) h_j(t)``,  ``gamma = min(1, barrier_rate_1_s dt)``,

with the barrier the estimated clearance of the whole body minus a margin that grows with the EKF
covariance,

``h_j = min_{tau, xi} |p(q_hat, xi) - (c_j + tau w_j)| - r_j - body_radius_m - (margin_m + sigma_gain sigma_tip)``,

the estimated clearance of the backbone (``n_body`` evenly spaced points ``xi``) to where the sphere
will be within ``lookahead_s`` (times ``tau = 0, lookahead_step_s, ...``) at its tracked velocity
``w_j`` from its tracked centre ``c_j``; ``r_j`` is its radius, ``(tau*, xi*)`` the nearest pair and
``sigma_tip = min(sigma_max_m, sqrt(sum_i |J(q_hat, 1)[:, i]|^2 q_std_i^2))`` the tip position std
implied by the EKF's tendon-length stds, capped (the MPC's margin; the std of the nearest point itself would jump whenever the
nearest point does, and the barrier with it). The lookahead is what makes the filter work here: with ``lookahead_s = 0``
(the clearance to where the sphere is) the arm, whose body moves about as fast as a sphere, is let
into states from which no action within the motor limit escapes, and the filter removes only half of
the field's collisions (``python -m cc_rl.policies.cbf tune``). Linearised over one step (``q_{t+1} = q_t +
v_max dt a``, the sphere moving on at ``w_j``), the condition on the normalised action ``a`` is one
half-space per sphere,

``v_max dt n_j^T J(q_hat, xi*) a  >=  dt n_j^T w_j - gamma h_j``,  ``n_j = (p - c_j - tau* w_j) / |...|``,

and the filter solves the quadratic programme

``min |a - a_field|^2  s.t.  those half-spaces,  lo <= a <= hi``,

with ``[lo, hi]`` the motor limit ``[-1, 1]`` narrowed to the speeds that keep each estimated tendon
length inside its end stops over the step (the true tendon stops there and the EKF's prediction does
not: a condition met by pushing a tendon past its stop would hold on the estimate only),

exactly (:func:`project_action`: three unknowns, so the optimum's active set has at most three
constraints, and the enumeration of those sets finds the unique KKT point). Where the field's action
already meets every condition it is applied unchanged, bit for bit. Where no action within the motor
limit meets them all, a condition no action in the box meets (a sphere approaches faster than the
nearest body point can retreat) is replaced by the best the box does on it, so that one hopeless
sphere does not switch off the others; if they still cannot all be met together, every condition is
relaxed by the same, smallest amount (in normalised action, an exact LP) that makes the
programme feasible.

This is the answer the safe-control literature (Ames et al. 2017; safe-control-gym) gives to "keep a
nominal controller safe": it reacts to where the spheres are and where they are heading in the next
step, with no horizon, unlike the MPC (:mod:`cc_rl.policies.mpc`). It is not privileged: it reads the observation only.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cc_rl._nb.alloc import empty, empty_int
from cc_rl._nb.jit import jit_kernel
from cc_rl._nb.planner import compiled_normalized_action
from cc_rl.config import ArmConfig, base_planner_config, config_with_overrides
from cc_rl.policies.base import BatchPolicy
from cc_rl.reference import kinematics
from cc_rl.rollout import as_batch, observation_size

#: Planners the filter can sit on (``<planner>+cbf``).
FIELD_PLANNERS: Tuple[str, ...] = ("paper", "tip-only", "tuned")
#: Feasibility tolerance of the projection, in normalised action (rows are scaled to unit norm).
FEASIBILITY_TOL = 1e-9
#: Projections tried at the smallest common relaxation, widened by 1, 10, 100, ... x FEASIBILITY_TOL.
RELAX_RETRIES = 8
#: A condition is dropped from the projection when another asks more than it by at least this much
#: (normalised action) everywhere in the box (:func:`_drop_dominated_conditions`); it is far above the
#: feasibility tolerance and the few 1e-9 a candidate may sit outside the box, which is what makes the
#: dropping exact, and far below any condition's size, so that it still drops most of them.
DOMINANCE_MARGIN = 1e-6
#: A lookahead time's barrier this far (m) above its sphere's minimum gets no condition: one step
#: moves a barrier by at most the body's and the sphere's speeds times dt, a few mm.
BAND_M = 0.01

#: The most look-ahead times a filter may use.
MAX_LOOKAHEAD_TIMES = 50

#: ``status`` of a row after :func:`project_action`.
UNCHANGED, PROJECTED, RELAXED = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class CBFConfig:
    """Knobs of :class:`CBFPolicy` (module docstring). Lengths in m, rates in 1/s."""

    #: how fast the barrier may fall towards 0: ``dh/dt >= -barrier_rate_1_s h`` (larger: closer, later).
    #: This and ``lookahead_s`` are the best point of ``python -m cc_rl.policies.cbf tune`` (the grid's longest look-ahead)
    barrier_rate_1_s: float = 16.0
    #: fixed part of the margin subtracted from the estimated clearance (the MPC's default)
    margin_m: float = 0.004
    #: stds of the tip position added to the margin (the MPC's default)
    sigma_gain: float = 2.0
    #: the tip std counted at most (m): the EKF starts from a prior of about a metre, under which every
    #: barrier would be negative and the filter would throw the arm about at full speed for nothing
    sigma_max_m: float = 0.005
    #: backbone points searched for the point nearest to each sphere (0 to 1 of the arc, evenly spaced)
    n_body: int = 21
    #: the barrier is the clearance to where each sphere will be within this much time at its tracked
    #: velocity (the minimum over times 0, ``lookahead_step_s``, ... up to it), not only to where it is
    lookahead_s: float = 3.0
    lookahead_step_s: float = 0.1

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "n_body":
                if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 1000:
                    raise ValueError(f"CBFConfig.n_body must be an int in [2, 1000], got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"CBFConfig.{f.name} must be a finite number >= 0, got {v!r}")
        if not self.lookahead_step_s > 0:
            raise ValueError(f"CBFConfig.lookahead_step_s must be > 0, got {self.lookahead_step_s!r}")
        if len(self.lookahead_times_s) > MAX_LOOKAHEAD_TIMES:
            raise ValueError(
                f"CBFConfig: lookahead_s / lookahead_step_s gives {len(self.lookahead_times_s)} look-ahead times, more than "
                f"{MAX_LOOKAHEAD_TIMES} (each is a condition per sphere in a programme solved every step)"
            )

    @property
    def lookahead_times_s(self) -> np.ndarray:
        """The times (s) at which the barrier looks at the spheres' extrapolated centres: 0, step, ... <= lookahead_s."""
        return self.lookahead_step_s * np.arange(int(math.floor(self.lookahead_s / self.lookahead_step_s + 1e-9)) + 1)


def config_from_name(name: str) -> Tuple[str, CBFConfig]:
    """``(planner, config)`` of a filter's policy name: ``<planner>+cbf`` (planner one of
    :data:`FIELD_PLANNERS`), optionally followed by ``:KEY=VALUE`` overrides of :class:`CBFConfig`
    fields, e.g. ``tuned+cbf:barrier_rate_1_s=8``. ValueError naming the bad part."""
    base, *parts = name.split(":")
    planner, plus, tail = base.partition("+")
    if not plus or tail != "cbf" or planner not in FIELD_PLANNERS:
        raise ValueError(f"{name!r} is not a safety filter's name (<planner>+cbf with planner one of {list(FIELD_PLANNERS)})")
    return planner, config_with_overrides(CBFConfig, name, parts)


# --------------------------------------------------------------------------------------------------
# The projection: min |a - a0|^2 s.t. G a >= g (m rows of unit norm), exact for 3 unknowns


@jit_kernel
def _solve_small(M, r, s, x):
    """Solve the ``s`` x ``s`` system ``M[:s, :s] x = r[:s]`` (s <= 4) by Gaussian elimination with
    partial pivoting, in place of M and r; False when it is singular (a pivot below 1e-12)."""
    for c in range(s):
        p = c
        for i in range(c + 1, s):
            if abs(M[i, c]) > abs(M[p, c]):
                p = i
        if abs(M[p, c]) < 1e-12:
            return False
        if p != c:
            for j in range(s):
                t = M[c, j]
                M[c, j] = M[p, j]
                M[p, j] = t
            t = r[c]
            r[c] = r[p]
            r[p] = t
        for i in range(c + 1, s):
            f = M[i, c] / M[c, c]
            for j in range(c, s):
                M[i, j] -= f * M[c, j]
            r[i] -= f * r[c]
    for c in range(s - 1, -1, -1):
        acc = r[c]
        for j in range(c + 1, s):
            acc -= M[c, j] * x[j]
        x[c] = acc / M[c, c]
    return True


@jit_kernel
def _try_active_set(a0, G, g, m, idx, s, M, r, lam, out):
    """The projection of ``a0`` onto ``{G[idx] a = g[idx]}``; True (``out`` set) when it is the KKT
    point of the whole programme: multipliers >= 0 and every row of ``G a >= g`` met."""
    for i in range(s):
        for j in range(s):
            acc = 0.0
            for k in range(3):
                acc += G[idx[i], k] * G[idx[j], k]
            M[i, j] = acc
        acc = g[idx[i]]
        for k in range(3):
            acc -= G[idx[i], k] * a0[k]
        r[i] = acc
    if not _solve_small(M, r, s, lam):
        return False
    for i in range(s):
        if lam[i] < -FEASIBILITY_TOL:
            return False
    for k in range(3):
        acc = a0[k]
        for i in range(s):
            acc += G[idx[i], k] * lam[i]
        out[k] = acc
    for i in range(m):
        acc = 0.0
        for k in range(3):
            acc += G[i, k] * out[k]
        if acc < g[i] - FEASIBILITY_TOL:
            return False
    return True


@jit_kernel
def _project(a0, G, g, m, out):
    """``argmin |a - a0|^2`` over ``G[:m] a >= g[:m]`` into ``out``; False when the set is empty."""
    idx = np.zeros(3, np.int64)
    M = np.zeros((3, 3))
    r = np.zeros(3)
    lam = np.zeros(3)
    if _try_active_set(a0, G, g, m, idx, 0, M, r, lam, out):
        return True
    for i in range(m):
        idx[0] = i
        if _try_active_set(a0, G, g, m, idx, 1, M, r, lam, out):
            return True
    for i in range(m):
        for j in range(i + 1, m):
            idx[0], idx[1] = i, j
            if _try_active_set(a0, G, g, m, idx, 2, M, r, lam, out):
                return True
    for i in range(m):
        for j in range(i + 1, m):
            for k in range(j + 1, m):
                idx[0], idx[1], idx[2] = i, j, k
                if _try_active_set(a0, G, g, m, idx, 3, M, r, lam, out):
                    return True
    return False


@jit_kernel
def _worst_shortfall(G, g, n, x):
    """``max(0, max_i g[i] - G[i] x)`` over the first ``n`` rows: how far ``x`` is from meeting them all."""
    worst = 0.0
    for i in range(n):
        acc = 0.0
        for k in range(3):
            acc += G[i, k] * x[k]
        worst = max(worst, g[i] - acc)
    return worst


def project_action(a0: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(out, status)``: the filter's programme for a batch. For each row ``n``, ``out[n] = argmin
    |a - a0[n]|^2`` over ``A[n] a >= b[n]`` (K half-spaces, rows of any norm; an all-zero row is
    dropped) and ``lo[n] <= a <= hi[n]``. Where that set is empty, a half-space no point of the box
    meets is replaced by the best the box does on it, and if the set is still empty every half-space
    is relaxed by the smallest common distance that makes it feasible (module docstring).
    ``status[n]``: :data:`UNCHANGED` (``a0`` met every condition and is copied bit for bit),
    :data:`PROJECTED` or :data:`RELAXED`.

    a0, lo, hi (n, 3) with lo <= hi; A (n, K, 3); b (n, K); out (n, 3) float64; status (n,) int64.
    ValueError naming the argument for other shapes or non-finite values.
    """
    arrays = {name: np.ascontiguousarray(x, dtype=np.float64) for name, x in (("a0", a0), ("A", A), ("b", b), ("lo", lo), ("hi", hi))}
    n = arrays["a0"].shape[0] if arrays["a0"].ndim == 2 else -1
    K = arrays["A"].shape[1] if arrays["A"].ndim == 3 else -1
    want = {"a0": (n, 3), "A": (n, K, 3), "b": (n, K), "lo": (n, 3), "hi": (n, 3)}
    for name, x in arrays.items():
        if n < 0 or K < 0 or x.shape != want[name]:
            raise ValueError(f"project_action: {name} must have shape {want[name]} (a0 (n, 3), A (n, K, 3)), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"project_action: {name} contains non-finite values (NaN or inf)")
    if np.any(arrays["lo"] > arrays["hi"]):
        raise ValueError("project_action: lo must be <= hi in every entry")
    out, status = np.empty((n, 3)), np.empty(n, np.int64)
    _project_rows(arrays["a0"], arrays["A"], arrays["b"], arrays["lo"], arrays["hi"], out, status)
    return out, status


@jit_kernel
def _min_common_relaxation(G, g, n_cbf, m, start):
    """The smallest ``t >= 0`` for which some ``a`` meets ``G[i] a >= g[i] - t`` for the first ``n_cbf``
    rows and ``G[i] a >= g[i]`` for the rest (the box, rows ``n_cbf..m-1``): an LP in ``(a, t)``, solved
    exactly by enumerating its vertices (four tight constraints; ``t >= 0`` is the last). ``start``, a
    point of the box, bounds it from above by its own shortfall."""
    best = _worst_shortfall(G, g, n_cbf, start)
    total = m + 1  # row m is t >= 0
    M = np.zeros((4, 4))
    r = np.zeros(4)
    x = np.zeros(4)
    idx = np.zeros(4, np.int64)
    for i0 in range(total):
        for i1 in range(i0 + 1, total):
            for i2 in range(i1 + 1, total):
                for i3 in range(i2 + 1, total):
                    idx[0], idx[1], idx[2], idx[3] = i0, i1, i2, i3
                    for a in range(4):
                        i = idx[a]
                        if i == m:
                            M[a, 0] = M[a, 1] = M[a, 2] = 0.0
                            M[a, 3] = 1.0
                            r[a] = 0.0
                        else:
                            for k in range(3):
                                M[a, k] = G[i, k]
                            M[a, 3] = 1.0 if i < n_cbf else 0.0
                            r[a] = g[i]
                    if not _solve_small(M, r, 4, x):
                        continue
                    t = x[3]
                    if t < -FEASIBILITY_TOL or t >= best:
                        continue
                    ok = True
                    for i in range(m):
                        acc = x[0] * G[i, 0] + x[1] * G[i, 1] + x[2] * G[i, 2]
                        if i < n_cbf:
                            acc += t
                        if acc < g[i] - FEASIBILITY_TOL:
                            ok = False
                            break
                    if ok:
                        best = t
    return max(best, 0.0)


@jit_kernel
def _drop_dominated_conditions(G, g, n_cbf, m, lo, hi, dominated):
    """Remove from ``G a >= g`` (rows ``0..n_cbf-1`` conditions, ``n_cbf..m-1`` the box) every condition
    another condition dominates on the box by more than :data:`DOMINANCE_MARGIN`, keeping the order of
    the rest; returns the number of conditions kept.

    Row ``j`` is dominated by row ``i`` when ``g_j - G_j a < g_i - G_i a - margin`` for every ``a`` of
    the box (closed form: ``g_j - g_i + sum_k max(D_k lo_k, D_k hi_k) < -margin``, ``D = G_i - G_j``).
    Then wherever row ``i`` is met to the tolerance, so is row ``j``, and wherever row ``j`` is tight, row
    ``i`` is broken by more than the tolerance: the enumerations of :func:`_project` and
    :func:`_min_common_relaxation` accept exactly the same candidates with or without row ``j``, and so
    return the same floats bit for bit, from C(m, 3) and C(m + 1, 4) fewer candidates."""
    for j in range(n_cbf):
        dominated[j] = False
        for i in range(n_cbf):
            if i == j:
                continue
            worst = g[j] - g[i]
            for k in range(3):
                d = G[i, k] - G[j, k]
                worst += max(d * lo[k], d * hi[k])
            if worst < -DOMINANCE_MARGIN:
                dominated[j] = True
                break
    w = 0
    for i in range(m):
        if i < n_cbf and dominated[i]:
            continue
        if w != i:
            for k in range(3):
                G[w, k] = G[i, k]
            g[w] = g[i]
        w += 1
    return n_cbf - (m - w)


@jit_kernel
def _project_rows(a0, A, b, lo, hi, out, status, drop_dominated=True):
    """:func:`project_action` on checked arrays: writes every entry of ``out`` and ``status``.
    ``drop_dominated=False`` enumerates every condition (the reference the tests compare with)."""
    n, K = A.shape[0], A.shape[1]
    G = np.zeros((K + 6, 3))
    g = np.zeros(K + 6)
    gr = np.zeros(K + 6)
    dominated = np.zeros(K, np.bool_)
    clipped = np.zeros(3)
    for row in range(n):
        m = 0
        for j in range(K):
            norm = math.sqrt(A[row, j, 0] ** 2 + A[row, j, 1] ** 2 + A[row, j, 2] ** 2)
            if norm < 1e-12:  # no action moves this barrier (e.g. its nearest point is the fixed base)
                continue
            for k in range(3):
                G[m, k] = A[row, j, k] / norm
            g[m] = b[row, j] / norm
            m += 1
        n_cbf = m
        inside = True
        for k in range(3):  # the box: a_k >= lo_k and -a_k >= -hi_k
            for sign in (1.0, -1.0):
                for c in range(3):
                    G[m, c] = 0.0
                G[m, k] = sign
                g[m] = lo[row, k] if sign > 0 else -hi[row, k]
                m += 1
            inside = inside and lo[row, k] <= a0[row, k] <= hi[row, k]
        # the relaxation starts where a point of the box meets every relaxed half-space: a0 clipped to the box
        for k in range(3):
            clipped[k] = min(hi[row, k], max(lo[row, k], a0[row, k]))
        worst = _worst_shortfall(G, g, n_cbf, clipped)
        if worst <= 0.0 and inside:
            for k in range(3):
                out[row, k] = a0[row, k]
            status[row] = UNCHANGED
            continue
        # a condition no action in the box meets is asked for what the box can do at best on it, so that
        # one hopeless sphere (it approaches faster than the body can retreat) does not relax the others
        capped = False
        for i in range(n_cbf):
            reach = 0.0
            for k in range(3):
                reach += max(G[i, k] * lo[row, k], G[i, k] * hi[row, k])
            if g[i] > reach:
                g[i] = reach
                capped = True
        if drop_dominated:
            n_kept = _drop_dominated_conditions(G, g, n_cbf, m, lo[row], hi[row], dominated)
            m -= n_cbf - n_kept
            n_cbf = n_kept
        if _project(a0[row], G, g, m, out[row]):
            status[row] = RELAXED if capped else PROJECTED
            continue
        # still empty together: relax every condition by the same, smallest amount (an exact LP), then
        # project onto the relaxed set; rounding can leave that set empty by a hair, so widen by tolerances
        relax = _min_common_relaxation(G, g, n_cbf, m, clipped)
        found = False
        extra = 0.0
        for _ in range(RELAX_RETRIES):
            for i in range(m):
                gr[i] = g[i] - (relax + extra) if i < n_cbf else g[i]
            if _project(a0[row], G, gr, m, out[row]):
                found = True
                break
            extra = FEASIBILITY_TOL if extra == 0.0 else 10.0 * extra
        if not found:  # the clipped a0 meets every condition relaxed by its own shortfall
            for k in range(3):
                out[row, k] = clipped[k]
        status[row] = RELAXED


# --------------------------------------------------------------------------------------------------
# Barriers of the estimate and the policy


def barrier_constraints(dec: Dict[str, np.ndarray], arm: ArmConfig, config: CBFConfig) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(h, A, b)``: the barriers ``h`` (n, K) in m and their one-step conditions ``A a >= b`` on the
    normalised action, one per sphere and lookahead time (A (n, K T, 3), b (n, K T), sphere-major), from
    decoded observations ``dec`` (:func:`cc_rl.envs.layout.decode_observation`).

    The barrier of a sphere is a minimum over lookahead times, which is not differentiable where the
    nearest time changes; so each time's barrier ``h_jk`` (differentiable: its nearest body point moves
    smoothly) gets its own condition ``h_jk(t+1) >= (1 - gamma) h_jk(t)``, which keeps the minimum's.
    A time whose barrier exceeds its sphere's minimum by more than :data:`BAND_M` cannot become the
    minimum within one step and gets an all-zero row (dropped), as do absent spheres (``h = inf``)."""
    q, q_std = dec["q_hat"], dec["q_std"]
    centre, vel, radius, present = dec["obstacle_pos"], dec["obstacle_vel"], dec["obstacle_radius"], dec["obstacle_present"]
    d, dt, v_max = arm.tendon_distance_m, arm.dt_s, arm.max_tendon_speed_m_s
    n, K = centre.shape[:2]
    # a NaN barrier would fail the band test below and silently drop its sphere's conditions
    for name, x in (("q_hat", q), ("q_std", q_std)):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"barrier_constraints: {name} contains non-finite values (NaN or inf)")
    for name, x in (("obstacle_pos", centre), ("obstacle_vel", vel), ("obstacle_radius", radius[..., None])):
        if not np.all(np.isfinite(x[present])):
            raise ValueError(f"barrier_constraints: {name} of a present sphere contains non-finite values (NaN or inf)")
    xi = np.linspace(0.0, 1.0, config.n_body)
    tau = config.lookahead_times_s
    body = kinematics.position(q[:, None, :], xi, d)  # (n, M, 3)
    J = kinematics.jacobian(q[:, None, :], xi, d)  # (n, M, 3, 3)
    # the tip's std, as the MPC's margin: the nearest point's own would jump as the nearest point does
    sigma = np.sqrt(np.sum((kinematics.jacobian(q, 1.0, d) * q_std[:, None, :]) ** 2, axis=(-2, -1)))  # (n,)
    sigma = np.minimum(sigma, config.sigma_max_m)
    margin = config.margin_m + config.sigma_gain * sigma  # (n,)
    gamma = min(1.0, config.barrier_rate_1_s * dt)
    T = len(tau)
    h, A, b = np.empty((n, K)), np.empty((n, K * T, 3)), np.empty((n, K * T))
    f64 = np.float64
    _barrier_rows(
        np.ascontiguousarray(body),
        np.ascontiguousarray(J),
        np.ascontiguousarray(centre, f64),
        np.ascontiguousarray(vel, f64),
        np.ascontiguousarray(radius, f64),
        np.ascontiguousarray(present, np.bool_),
        tau,
        margin,
        float(arm.body_radius_m),
        float(v_max * dt),
        float(dt),
        float(gamma),
        h,
        A,
        b,
    )
    return h, A, b


@jit_kernel
def _barrier_rows(body, J, centre, vel, radius, present, tau, margin, body_radius, v_dt, dt, gamma, h, A, b):
    """The loops of :func:`barrier_constraints` on its backbone points ``body`` (n, M, 3) and their
    Jacobians ``J`` (n, M, 3, 3), per row the margin ``margin`` (n,); writes every entry of ``h`` (n, K),
    ``A`` (n, K T, 3) and ``b`` (n, K T). Each float is computed in the order numpy's broadcast formula
    computes it (``tests/test_cbf.py`` holds that formula and asks for equality, bit for bit)."""
    n, M = body.shape[0], body.shape[1]
    K, T = centre.shape[1], tau.shape[0]
    h_k = empty(T)
    near = empty_int(T)
    rho = empty(T)
    diff = empty(3)
    ahead = empty((T, 3))  # each look-ahead time's sphere centre, kept for the conditions
    for row in range(n):
        for j in range(K):
            h_min = np.inf
            for t in range(T):
                for c in range(3):
                    ahead[t, c] = centre[row, j, c] + tau[t] * vel[row, j, c]
                best, arg = np.inf, 0
                for p in range(M):
                    acc = 0.0
                    for c in range(3):
                        x = body[row, p, c] - ahead[t, c]
                        acc += x * x
                    dist = math.sqrt(acc)
                    if dist < best:  # the first minimum on ties, as argmin
                        best, arg = dist, p
                near[t], rho[t] = arg, best
                h_k[t] = rho[t] - radius[row, j] - body_radius - margin[row]
                h_min = min(h_min, h_k[t])
            h[row, j] = h_min if present[row, j] else np.inf
            for t in range(T):
                i = j * T + t
                if not (present[row, j] and h_k[t] <= h_min + BAND_M):
                    A[row, i, 0] = A[row, i, 1] = A[row, i, 2] = 0.0
                    b[row, i] = -1.0
                    continue
                for c in range(3):
                    diff[c] = body[row, near[t], c] - ahead[t, c]
                scale = max(rho[t], 1e-12)
                for c in range(3):
                    diff[c] = diff[c] / scale
                # summed (0 + 2) + 1: the order in which numpy's einsum of the broadcast formula sums it
                wv = (diff[0] * vel[row, j, 0] + diff[2] * vel[row, j, 2]) + diff[1] * vel[row, j, 1]
                for c in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += diff[k] * J[row, near[t], k, c]
                    A[row, i, c] = v_dt * acc
                b[row, i] = dt * wv - gamma * h_k[t]


def tendon_speed_box(q_hat: np.ndarray, arm: ArmConfig) -> Tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (n, 3): the normalised actions within the motor limit that keep the estimated tendon
    lengths ``q_hat`` (n, 3) m inside ``[tendon_min_m, tendon_max_m]`` over one step; a length already
    outside may only move back (the bound at 0 on that side)."""
    step = arm.max_tendon_speed_m_s * arm.dt_s
    lo = np.clip((arm.tendon_min_m - q_hat) / step, -1.0, 0.0)
    hi = np.clip((arm.tendon_max_m - q_hat) / step, 0.0, 1.0)
    return lo, hi


class CBFPolicy(BatchPolicy):
    """The field planner ``planner`` (``paper``, ``tip-only`` or ``tuned``) with the barrier filter of
    the module docstring on top; not privileged, stateless. ``last_status`` holds the last ``predict``
    call's :data:`UNCHANGED` / :data:`PROJECTED` / :data:`RELAXED` per row."""

    privileged = False

    def __init__(
        self,
        planner: str = "tuned",
        config: CBFConfig = CBFConfig(),
        arm: ArmConfig = ArmConfig(),
        max_obstacles: int = 1,
        residual: bool = False,
        name: Optional[str] = None,
    ) -> None:
        if planner not in FIELD_PLANNERS:
            raise ValueError(f"unknown field planner {planner!r} for the safety filter; valid: {list(FIELD_PLANNERS)}")
        if not isinstance(config, CBFConfig):
            raise ValueError(f"config must be a CBFConfig, got {type(config).__name__}")
        self.planner = base_planner_config(planner)
        self.config, self.arm = config, arm
        self.max_obstacles, self.residual = max_obstacles, residual
        self.obs_dim = observation_size(max_obstacles, residual)
        self.name = name or f"{planner}+cbf"
        self.last_status = np.zeros(0, np.int64)

    def act(self, observations: np.ndarray, episode_start: Any) -> np.ndarray:
        dec = self._decode_rows(observations)
        field = compiled_normalized_action(dec["q_hat"], dec["goal"], dec["obstacle_pos"], dec["obstacle_present"], self.planner, self.arm)
        # an unchanged row is the field's float32 action, exactly
        return self._project(dec, field.astype(np.float64)).astype(np.float32)

    def project(self, observation: np.ndarray, nominal: np.ndarray) -> np.ndarray:
        """The filter applied to any ``nominal`` action (n, 3) in [-1, 1] instead of the field's, on the
        observations (n, D) (float64 (n, 3)): the nearest action that keeps the barrier conditions, the
        nominal itself where it already keeps them. A shield on a residual agent's action
        (``shield=True`` of the residual env) is this on ``base + residual``."""
        dec = self._decode_rows(as_batch(observation, self.obs_dim)[0])
        a = np.array(nominal, dtype=np.float64).reshape(len(dec["q_hat"]), 3)  # a copy: the caller keeps its array
        if not np.all(np.isfinite(a)):
            raise ValueError(f"nominal actions must be finite, got {a.tolist()}")
        return self._project(dec, a)

    def _decode_rows(self, o: np.ndarray) -> Dict[str, np.ndarray]:
        """The decoded observations of the rows ``o`` (n, obs_dim) float64, refused when not finite."""
        from cc_rl.envs.layout import decode_observation

        if not np.all(np.isfinite(o)):
            raise ValueError("observation contains non-finite values (NaN or inf): the filter's barriers would drop their conditions")
        return decode_observation(o, self.arm, self.max_obstacles, self.residual)

    def _project(self, dec: Dict[str, np.ndarray], nominal: np.ndarray) -> np.ndarray:
        _, A, b = barrier_constraints(dec, self.arm, self.config)
        lo, hi = tendon_speed_box(dec["q_hat"], self.arm)
        out, status = project_action(nominal, A, b, lo, hi)
        self.last_status = status
        return np.clip(out, -1.0, 1.0)  # a projection may sit outside the box by the tolerance


# --------------------------------------------------------------------------------------------------
# Tuning: a grid on training seeds

#: The grid of :func:`tune_filter` (every other knob at its default).
#: A rate of 40/s is ``gamma = 1`` at the benchmark's 40 Hz: only ``h(t+1) >= 0`` is asked.
TUNING_GRID: Dict[str, Tuple[float, ...]] = {"lookahead_s": (0.0, 0.5, 1.0, 1.5, 2.0, 3.0), "barrier_rate_1_s": (4.0, 8.0, 16.0, 40.0)}


def tune_filter(scenarios: Sequence[str], episodes: int = 64, seed: int = 0, n_envs: int = 16, log: Any = print) -> Dict[str, Any]:
    """Score every :data:`TUNING_GRID` point of ``tuned+cbf`` on TRAINING seeds (those of
    :func:`cc_rl.seeds.tuning_seeds`, as the field's own tuning): mean over ``scenarios`` of success rate
    minus collision rate over ``episodes`` episodes each; ties by the first grid point. Returns the best
    point and the board."""
    import itertools
    import time

    import gymnasium as gym

    from cc_rl import ENV_ID
    from cc_rl.rollout import env_info, run_episodes
    from cc_rl.seeds import tuning_seeds

    seeds = tuning_seeds(seed, episodes)
    envs = {sc: [gym.make(ENV_ID, scenario=sc) for _ in range(min(n_envs, episodes))] for sc in scenarios}
    keys = list(TUNING_GRID)
    points: List[Dict[str, Any]] = [dict(zip(keys, values)) for values in itertools.product(*(TUNING_GRID[k] for k in keys))]
    board: List[Dict[str, Any]] = []
    t0, c0 = time.time(), time.process_time()
    for i, point in enumerate(points):
        per = {}
        for sc in scenarios:
            info = env_info(envs[sc][0])
            pol = CBFPolicy("tuned", dataclasses.replace(CBFConfig(), **point), info.arm, info.max_obstacles, info.residual)
            recs = run_episodes(envs[sc], pol, seeds)
            per[sc] = {
                "success_rate": float(np.mean([r["success"] for r in recs])),
                "collision_rate": float(np.mean([r["collided"] for r in recs])),
            }
        score = float(np.mean([v["success_rate"] - v["collision_rate"] for v in per.values()]))
        board.append({"index": i, "config": point, "score": score, "per_scenario": per})
        log(f"[cbf tune] {i + 1}/{len(points)} {point} score={score:+.3f} ({time.time() - t0:.0f} s, {time.process_time() - c0:.0f} s CPU)")
    for es in envs.values():
        for e in es:
            e.close()
    best = max(board, key=lambda b: (b["score"], -b["index"]))
    return {"best": best["config"], "score": best["score"], "board": board}


def _main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse
    import json
    import sys

    from cc_rl.cli import write_text_atomic

    ap = argparse.ArgumentParser(prog="python -m cc_rl.policies.cbf", description="The tuned+cbf safety filter: its tuning grid.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tune", help="score the TUNING_GRID on training seeds", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--scenario", default="all", help="scenario name, comma list or 'all'")
    t.add_argument("--episodes", type=int, default=64, help="training episodes per scenario and grid point")
    t.add_argument("--seed", type=int, default=0, help="seed of the training episodes")
    t.add_argument("--n-envs", type=int, default=16, help="envs stepped in lockstep")
    t.add_argument("--out", default="runs/cbf_tuning.json", help="the JSON written (the grid, every score, the best point)")
    args = ap.parse_args(argv)
    from cc_rl.scenarios import SCENARIOS

    names = list(SCENARIOS) if args.scenario == "all" else [s for s in args.scenario.split(",") if s]
    bad = [s for s in names if s not in SCENARIOS]
    problem = (
        f"unknown scenario(s) {bad}; valid: {list(SCENARIOS)}"
        if bad
        else next(
            (f"{flag} must be >= 1, got {v}" for flag, v in (("--episodes", args.episodes), ("--n-envs", args.n_envs)) if v < 1), None
        )
    )
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    res = tune_filter(names, args.episodes, args.seed, args.n_envs, log=lambda m: print(m, flush=True))
    res = {
        "command": "python -m cc_rl.policies.cbf " + " ".join(sys.argv[1:] if argv is None else argv),
        "grid": {k: list(v) for k, v in TUNING_GRID.items()},
        "scenarios": names,
        "episodes_per_scenario": args.episodes,
        "score": "mean over scenarios of success_rate - collision_rate, training seeds (cc_rl.seeds.tuning_seeds)",
        **res,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, json.dumps(res, indent=1) + "\n")
    print(f"wrote {out}: best {res['best']} score={res['score']:+.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
