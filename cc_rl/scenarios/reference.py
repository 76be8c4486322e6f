"""The plain numpy definition of episode sampling (what the compiled sampler reproduces bit for bit):
one draw (:func:`sample_once`), its judgement (:func:`reject_reason`), the avoidability certificate
(:func:`certificate_reference`) and the draw-until-accepted loop (:func:`reference_sample`)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Optional, Tuple

import numpy as np

from cc_rl.config import ArmConfig, SensorConfig
from cc_rl.reference import kinematics
from cc_rl.reference.obstacles import BouncePath, LinearPath, polyline_distance, trajectory
from cc_rl.scenarios.schema import N_AVOID_POINTS, N_BODY_POINTS, PARKED_POSITION_M, EpisodeSpec, Scenario


def true_position(q: np.ndarray, xi: Any, d_true: float, length_scale: float) -> np.ndarray:
    """True backbone points (m): ``kinematics.position(length_scale * q, xi, d_true)``.

    Scaling all tendons leaves curvature and bending plane unchanged and scales the arc length, so
    this is the arm of the model with ``d = d_true`` and ``s = length_scale * mean(q)``.
    """
    return kinematics.position(np.asarray(q) * length_scale, xi, d_true)


def true_bodies(q: np.ndarray, d_true: float, scale: float, n: int = N_BODY_POINTS) -> np.ndarray:
    """Dense backbone polylines (C, n, 3) of configurations q (C, 3)."""
    return true_position(np.asarray(q)[:, None, :], np.linspace(0.0, 1.0, n), d_true, scale)


def body_clearances(bodies: np.ndarray, pos: np.ndarray, radius: np.ndarray, body_radius: float) -> np.ndarray:
    """Clearance (m), (C, N) for bodies (C, M, 3) and obstacle centres pos (N, 3) with radii (N,)."""
    return polyline_distance(bodies, pos) - radius[None, :] - body_radius


_GRID_CACHE: Dict[Tuple[float, float, int], np.ndarray] = {}


def candidate_grid(arm: ArmConfig, n_samples: int) -> np.ndarray:
    """A fixed tendon grid (deterministic, independent of any rng), n_per_axis = round(cbrt(n))."""
    k = max(2, int(round(n_samples ** (1.0 / 3.0))))
    key = (arm.tendon_min_m, arm.tendon_max_m, k)
    if key not in _GRID_CACHE:
        g = np.linspace(arm.tendon_min_m, arm.tendon_max_m, k)
        _GRID_CACHE[key] = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return _GRID_CACHE[key]


def move_and_hold(q0: np.ndarray, q_target: np.ndarray, arm: ArmConfig, T: int) -> np.ndarray:
    """Tendon lengths (T+1, 3) at steps 0..T when every tendon moves from ``q0`` towards ``q_target``
    at the motor limit (``max_tendon_speed_m_s * dt_s`` per step) and then holds it: the trajectory of
    an avoidability certificate."""
    dq = np.asarray(q_target, dtype=np.float64) - np.asarray(q0, dtype=np.float64)
    lim = (arm.max_tendon_speed_m_s * arm.dt_s) * np.arange(T + 1, dtype=np.float64)[:, None]
    return np.asarray(q0, dtype=np.float64) + np.clip(dq, -lim, lim)


def arrival_step(dq_max: float, vstep: float) -> int:
    """First step at which a move of ``dq_max`` (m, the largest tendon change) at ``vstep`` m per step
    has arrived (the compiled search computes it with the same operations)."""
    return int(math.ceil(dq_max / vstep))


def certificate_reference(
    spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002
) -> Optional[np.ndarray]:
    """The avoidability certificate of ``spec``: the first candidate target (``q_true0`` itself, i.e.
    stay put, then a fixed grid of ~``n_samples`` configurations within the tendon limits) whose
    :func:`move_and_hold` trajectory keeps the whole TRUE body (polyline of backbone points,
    ``arm.body_radius_m``) at least ``margin_m`` (m) from every present obstacle at every step 0..T;
    None if there is none.

    While moving (steps before arrival) every step is checked. While holding, steps are checked with a
    stride keeping checked centres <= ``spacing_m`` apart and the margin raised by half that spacing:
    clearance is 1-Lipschitz in the centre, so this guarantees the margin at every step (conservative:
    may only reject more). A move-and-hold witness is sufficient, not necessary: a cleverer trajectory
    may avoid more.
    """
    present = np.asarray(spec.obstacle_present, dtype=bool)
    q0 = np.asarray(spec.q_true0, dtype=np.float64)
    if not present.any():
        return q0.copy()
    pos_all = spec.obstacle_pos[:, present, :]
    n = pos_all.shape[0]
    rad = spec.obstacle_radius[present]
    step = np.linalg.norm(np.diff(pos_all, axis=0), axis=-1).max() if n > 1 else 0.0
    stride = max(1, int(spacing_m // step)) if step > 0 else n
    idx = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    margin_hold = margin_m + 0.5 * step * stride if stride > 1 else margin_m
    d, s = spec.true_tendon_distance_m, spec.true_length_scale
    vstep = arm.max_tendon_speed_m_s * arm.dt_s
    cands = np.vstack([q0[None, :], candidate_grid(arm, n_samples)])
    bodies = true_bodies(cands, d, s, N_AVOID_POINTS)
    for c in range(cands.shape[0]):
        dq = cands[c] - q0
        n_arr = arrival_step(float(np.max(np.abs(dq))), vstep)
        held = idx[idx >= n_arr - stride]
        if held.size:
            dist = polyline_distance(bodies[c : c + 1], pos_all[held].reshape(-1, 3))[0]
            if np.any(dist < np.tile(rad, held.size) + arm.body_radius_m + margin_hold):
                continue
        n_move = min(n_arr, n)  # steps 0..n_move-1 are spent moving (all of them in a short episode)
        if n_move > 0:
            moving = true_bodies(move_and_hold(q0, cands[c], arm, n_move - 1), d, s, N_AVOID_POINTS)
            dist = np.stack([polyline_distance(moving[t : t + 1], pos_all[t])[0] for t in range(n_move)])
            if np.any(dist < rad[None, :] + arm.body_radius_m + margin_m):
                continue
        return cands[c].copy()
    return None


def _uniform(rng: np.random.Generator, r: Tuple[float, float], size: Any = None) -> Any:
    return rng.uniform(r[0], r[1], size)


def sample_once(
    rng: np.random.Generator, sc: Scenario, arm: ArmConfig, sensor: SensorConfig, T: int, K: int
) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """One draw (always the same sequence of rng calls for a given scenario). Returns (spec, extras)."""
    lo, hi = arm.tendon_min_m, arm.tendon_max_m
    mm = sc.mismatch
    d_true = arm.tendon_distance_m * float(_uniform(rng, mm.tendon_distance_scale))
    scale = float(_uniform(rng, mm.length_scale))

    st = sc.start
    if st.mode == "fixed":
        q0 = np.asarray(st.q_m) + rng.uniform(-st.jitter_m, st.jitter_m, 3)
    else:
        q0 = rng.uniform(lo + st.limit_margin_m, hi - st.limit_margin_m, 3)
    q0 = np.clip(q0, lo, hi)
    tip0 = true_position(q0, 1.0, d_true, scale)

    gs = sc.goal
    if gs.mode == "fixed":
        qg = np.clip(np.asarray(gs.q_m) + rng.uniform(-gs.jitter_m, gs.jitter_m, 3), lo, hi)
    else:
        # Redraw (bounded) until the goal is far enough from the start tip; 64 draws always consumed.
        qgs = rng.uniform(lo, hi, (64, 3))
        ok = np.linalg.norm(true_position(qgs, 1.0, d_true, scale) - tip0, axis=1) >= gs.min_distance_m
        qg = qgs[int(np.argmax(ok))]
    goal = true_position(qg, 1.0, d_true, scale)

    es = sc.estimate
    sign = rng.choice([-1.0, 1.0], 3)
    off = _uniform(rng, es.offset_m, 3)
    qr = rng.uniform(lo, hi, 3)
    q_hat0 = {"random": qr, "true": q0.copy(), "offset": np.clip(q0 + sign * off, lo, hi)}[es.mode]

    ob = sc.obstacles
    n_obs = int(rng.integers(ob.count[0], ob.count[1] + 1))
    radius = np.zeros(K)
    present = np.zeros(K, dtype=bool)
    pos = np.tile(PARKED_POSITION_M, (T + 1, K, 1))
    vel = np.zeros((T + 1, K, 3))
    bad_bounce = False
    for k in range(K):
        # Draw every slot's parameters even when unused, so the rng stream does not depend on n_obs.
        lam, xi = _uniform(rng, ob.ref_lambda), _uniform(rng, ob.ref_xi)
        psi = rng.uniform(0.0, 2.0 * np.pi)
        elev = _uniform(rng, ob.elevation_rad) * rng.choice([-1.0, 1.0])
        side = rng.choice([-1.0, 1.0])
        offset, speed = _uniform(rng, ob.offset_m), _uniform(rng, ob.speed_m_s)
        tc, r = _uniform(rng, ob.crossing_time_s), _uniform(rng, ob.radius_m)
        bounce = rng.random() < ob.bounce_prob
        if k >= n_obs:
            continue
        ref = true_position((1.0 - lam) * q0 + lam * qg, xi, d_true, scale)
        direction = np.array([np.cos(elev) * np.cos(psi), np.cos(elev) * np.sin(psi), np.sin(elev)])
        normal = side * np.array([-np.sin(psi), np.cos(psi), 0.0])
        closest = ref + offset * normal
        start = closest - direction * speed * tc
        v = direction * speed
        if bounce:
            blo, bhi = np.asarray(ob.box_min_m) + r, np.asarray(ob.box_max_m) - r
            if np.any(start < blo) or np.any(start > bhi):
                bad_bounce = True
                continue
            path: Any = BouncePath(start, v, np.asarray(ob.box_min_m), np.asarray(ob.box_max_m))
        else:
            path = LinearPath(start, v)
        pos[:, k], vel[:, k] = trajectory(path, r, T, arm.dt_s)
        radius[k], present[k] = r, True

    tip_noise = rng.standard_normal((T, 3)) * sensor.tip_noise_std_m
    missing = rng.random(T) < sensor.missing_reading_prob
    pn = rng.standard_normal((T + 1, K, 3)) * sensor.obstacle_position_noise_std_m
    vn = rng.standard_normal((T + 1, K, 3)) * sensor.obstacle_velocity_noise_std_m_s
    pn[:, ~present] = 0.0
    vn[:, ~present] = 0.0
    spec = EpisodeSpec(
        q_true0=q0,
        q_hat0=q_hat0,
        goal=goal,
        obstacle_radius=radius,
        obstacle_present=present,
        obstacle_pos=pos,
        obstacle_vel=vel,
        tip_noise=tip_noise,
        reading_missing=missing,
        obstacle_pos_noise=pn,
        obstacle_vel_noise=vn,
        true_tendon_distance_m=float(d_true),
        true_length_scale=scale,
    )
    return spec, {"q_goal": qg, "bad_bounce": bad_bounce}


def reject_reason(spec: EpisodeSpec, sc: Scenario, arm: ArmConfig, extras: Dict[str, Any]) -> Optional[str]:
    """Why a draw is rejected (None = accepted; then ``extras["certificate_q"]`` is its certificate)."""
    if extras["bad_bounce"]:
        return "bounce_start_outside_box"
    p = spec.obstacle_present
    if not p.any():
        extras["certificate_q"] = spec.q_true0.copy()
        return None
    rad = spec.obstacle_radius[p]
    body0 = true_bodies(spec.q_true0[None], spec.true_tendon_distance_m, spec.true_length_scale)
    c0 = body_clearances(body0, spec.obstacle_pos[0, p], rad, arm.body_radius_m)[0]
    lo, hi = sc.obstacles.initial_clearance_m
    if np.any(c0 < lo) or (hi is not None and np.any(c0 > hi)):
        return "initial_clearance"
    column = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, sc.base_keepout_m + 1e-12]]])
    allpos = spec.obstacle_pos[:, p].reshape(-1, 3)
    allrad = np.tile(rad, spec.obstacle_pos.shape[0])
    if np.any(body_clearances(column, allpos, allrad, arm.body_radius_m) < sc.avoid_margin_m):
        return "base_keepout"
    cert = certificate_reference(spec, arm, margin_m=sc.avoid_margin_m)
    if cert is None:
        return "not_avoidable"
    extras["certificate_q"] = cert
    return None


def reference_sample(
    rng: np.random.Generator, sc: Scenario, arm: ArmConfig, sensor: SensorConfig, T: int, K: int
) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """The plain numpy definition of sample_episode_with_stats (what the kernel reproduces)."""
    rejections: Dict[str, int] = {}
    for _ in range(sc.max_retries):
        spec, extras = sample_once(rng, sc, arm, sensor, T, K)
        reason = reject_reason(spec, sc, arm, extras)
        if reason is None:
            spec = dataclasses.replace(spec, certificate_q=extras["certificate_q"])
            return spec, {"rejections": rejections, "q_goal": extras["q_goal"]}
        rejections[reason] = rejections.get(reason, 0) + 1
    raise RuntimeError(f"scenario {sc.name!r}: no acceptable episode in {sc.max_retries} draws; rejections {rejections}")
