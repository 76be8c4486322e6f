"""The tuned+cbf safety filter (cc_rl.policies.cbf): its programme against scipy, its barrier against finite
differences, a hand-built dodge, the field's action untouched where no sphere is near, and bad names."""

import dataclasses
import json
import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import linprog, minimize

import cc_rl
from cc_rl.config import ArmConfig
from cc_rl.envs.layout import decode_observation
from cc_rl.policies import cbf, make_policy
from cc_rl.reference import kinematics

sys.path.insert(0, str(Path(__file__).parent))
from test_mpc import T, _crossing_episode  # noqa: E402  (the MPC's hand-built crossing: a dodge exists)

ARM = ArmConfig()
ROOT = Path(__file__).resolve().parents[1]


def _programme(rng, K, scale=1.0):
    a0 = rng.uniform(-1, 1, (1, 3))
    A = rng.normal(size=(1, K, 3)) * rng.uniform(0.1, 3.0, (1, K, 1))
    b = rng.normal(scale=scale, size=(1, K))
    lo = rng.uniform(-1, -0.2, (1, 3))
    hi = rng.uniform(0.2, 1, (1, 3))
    return a0, A, b, lo, hi


def _solve(a0, A, b, lo, hi):
    out, status = cbf.project_action(a0, A, b, lo, hi)
    return out[0], int(status[0])


def _scipy_projection(a0, A, b, lo, hi):
    """The same programme by scipy's SLSQP: the independent implementation."""
    return minimize(
        lambda x: np.sum((x - a0) ** 2),
        np.clip(a0, lo, hi),
        jac=lambda x: 2 * (x - a0),
        constraints=[{"type": "ineq", "fun": lambda x: A @ x - b, "jac": lambda x: A}],
        bounds=list(zip(lo, hi)),
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )


def test_the_projection_is_the_quadratic_programmes_optimum_found_by_scipy():
    rng = np.random.default_rng(0)
    checked = 0
    for trial in range(300):
        a0, A, b, lo, hi = _programme(rng, K=int(rng.integers(1, 5)))
        feas = linprog(np.zeros(3), A_ub=-A[0], b_ub=-b[0], bounds=list(zip(lo[0], hi[0])))
        if feas.status != 0:
            continue
        a, status = _solve(a0, A, b, lo, hi)
        ref = _scipy_projection(a0[0], A[0], b[0], lo[0], hi[0])
        assert ref.success, trial
        assert status in (cbf.UNCHANGED, cbf.PROJECTED), trial
        assert np.all(A[0] @ a >= b[0] - 1e-8) and np.all(a >= lo[0] - 1e-9) and np.all(a <= hi[0] + 1e-9), trial
        assert np.sum((a - a0[0]) ** 2) <= ref.fun + 1e-9, trial  # no feasible point is nearer
        np.testing.assert_allclose(a, ref.x, atol=1e-5, err_msg=str(trial))
        checked += 1
    assert checked > 100  # most random programmes are feasible: the comparison ran


def test_an_infeasible_programme_asks_the_box_best_then_relaxes_by_the_smallest_common_amount_scipy_finds():
    rng = np.random.default_rng(1)
    capped_only = relaxed = 0
    for trial in range(300):
        a0, A, b, lo, hi = _programme(rng, K=int(rng.integers(2, 12)), scale=4.0)
        G = A[0] / np.linalg.norm(A[0], axis=1, keepdims=True)
        g = b[0] / np.linalg.norm(A[0], axis=1)
        box = list(zip(lo[0], hi[0]))
        if linprog(np.zeros(3), A_ub=-G, b_ub=-g, bounds=box).status == 0:
            continue
        a, status = _solve(a0, A, b, lo, hi)
        assert status == cbf.RELAXED, trial
        assert np.all(a >= lo[0] - 1e-9) and np.all(a <= hi[0] + 1e-9), trial
        g = np.minimum(g, np.maximum(G * lo[0], G * hi[0]).sum(axis=1))  # each condition at most what the box can do
        if linprog(np.zeros(3), A_ub=-G, b_ub=-g, bounds=box).status == 0:
            ref = _scipy_projection(a0[0], G, g, lo[0], hi[0])  # then the projection onto those, as when feasible
            assert np.all(G @ a >= g - 1e-8), trial
            np.testing.assert_allclose(a, ref.x, atol=1e-5, err_msg=str(trial))
            capped_only += 1
            continue
        # else the smallest delta with G a >= g - delta for some a in the box: an LP in (a, delta)
        lp = linprog([0, 0, 0, 1], A_ub=np.hstack([-G, -np.ones((len(g), 1))]), b_ub=-g, bounds=box + [(0, None)])
        assert lp.status == 0
        assert np.min(G @ a - g) >= -lp.fun - 1e-8, trial  # relaxed by no more than the smallest amount
        ref = _scipy_projection(a0[0], G, g - lp.fun - 1e-9, lo[0], hi[0])
        np.testing.assert_allclose(a, ref.x, atol=1e-5, err_msg=str(trial))  # and the nearest such point
        relaxed += 1
    assert capped_only > 10 and relaxed > 10


def test_one_hopeless_sphere_does_not_switch_off_the_others():
    """Sphere 1 asks for more than full speed along x; sphere 2 asks for a_y >= 0.5: the first gets the
    box's best (a_x = 1), the second its own condition, and the rest stays the field's."""
    a, status = _solve(
        np.array([[0.0, -1.0, 0.0]]),
        np.array([[[5e-5, 0, 0], [0, 5e-4, 0]]]),
        np.array([[1e-3, 2.5e-4]]),
        -np.ones((1, 3)),
        np.ones((1, 3)),
    )
    assert status == cbf.RELAXED
    np.testing.assert_allclose(a, [1.0, 0.5, 0.0], atol=1e-9)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"b": np.zeros((1, 1))}, "b must have shape (1, 2)"),
        ({"a0": np.zeros((2, 3))}, "A must have shape (2, 2, 3)"),
        ({"A": np.full((1, 2, 3), np.nan)}, "A contains non-finite values"),
        ({"lo": np.ones((1, 3)), "hi": -np.ones((1, 3))}, "lo must be <= hi"),
    ],
)
def test_the_programme_refuses_bad_arrays_naming_them(change, message):
    args = {"a0": np.zeros((1, 3)), "A": np.ones((1, 2, 3)), "b": np.zeros((1, 2)), "lo": -np.ones((1, 3)), "hi": np.ones((1, 3))}
    with pytest.raises(ValueError, match=re.escape(message)):
        cbf.project_action(**{**args, **change})


def test_an_action_that_meets_every_condition_is_returned_bit_for_bit():
    a0 = np.array([[0.123456789, -0.5, 1.0]])
    A = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # the second row moves nothing: dropped
    b = np.array([[0.1, 5.0]])
    a, status = _solve(a0, A, b, -np.ones((1, 3)), np.ones((1, 3)))
    assert status == cbf.UNCHANGED and a.tobytes() == a0[0].tobytes()


def _decoded(q, centre, vel, radius=0.005, q_std=0.0):
    return {
        "q_hat": np.asarray(q, float)[None],
        "q_std": np.full((1, 3), q_std),
        "obstacle_pos": np.asarray(centre, float)[None, None],
        "obstacle_vel": np.asarray(vel, float)[None, None],
        "obstacle_radius": np.array([[radius]]),
        "obstacle_present": np.array([[True]]),
    }


def test_the_barriers_condition_is_its_finite_difference_derivative_along_the_step():
    """``A a - b`` is the one-step change of the barrier, ``h(q + v dt a, c + dt w) - (1 - gamma) h``, to
    first order: checked by finite differences of h along random actions, a still and a moving sphere."""
    cfg = cbf.CBFConfig(lookahead_s=0.0, n_body=401)  # a fine body: h is smooth between points
    rng = np.random.default_rng(2)
    q = np.array([0.094, 0.103, 0.106])
    gamma = cfg.barrier_rate_1_s * ARM.dt_s
    for w in (np.zeros(3), np.array([0.0, -0.03, 0.01])):
        centre = kinematics.position(q, 0.6) + np.array([0.01, 0.02, 0.0])
        h0, A, b = cbf.barrier_constraints(_decoded(q, centre, w), ARM, cfg)
        for _ in range(5):
            a = rng.uniform(-1, 1, 3)
            eps = 1e-3  # a thousandth of a step
            step = ARM.max_tendon_speed_m_s * ARM.dt_s * eps
            hp, _, _ = cbf.barrier_constraints(_decoded(q + step * a, centre + eps * ARM.dt_s * w, w), ARM, cfg)
            hm, _, _ = cbf.barrier_constraints(_decoded(q - step * a, centre - eps * ARM.dt_s * w, w), ARM, cfg)
            dh = (hp - hm)[0, 0] / (2 * eps)  # the change over one step, to first order
            assert dh + gamma * h0[0, 0] == pytest.approx(A[0, 0] @ a - b[0, 0], abs=2e-7)


def test_each_look_ahead_condition_is_the_condition_on_the_sphere_moved_on_by_its_time():
    """Row k of a sphere is the no-look-ahead condition (checked by finite differences above) on the
    sphere placed where it will be at time tau_k, still moving at its velocity; rows farther than the
    band above the sphere's minimum are dropped (all zero)."""
    q = np.array([0.097, 0.104, 0.101])
    w = np.array([-0.02, 0.01, 0.0])
    centre = kinematics.position(q, 0.8) + np.array([0.03, -0.01, 0.0])
    cfg = cbf.CBFConfig(lookahead_s=1.5)
    h, A, b = cbf.barrier_constraints(_decoded(q, centre, w, q_std=5e-4), ARM, cfg)
    times = cfg.lookahead_times_s
    assert A.shape == (1, len(times), 3)
    now = dataclasses.replace(cfg, lookahead_s=0.0)
    h_k = []
    for k, tau in enumerate(times):
        hk, Ak, bk = cbf.barrier_constraints(_decoded(q, centre + tau * w, w, q_std=5e-4), ARM, now)
        h_k.append(hk[0, 0])
        if hk[0, 0] <= h[0, 0] + cbf.BAND_M:
            np.testing.assert_allclose(A[0, k], Ak[0, 0], rtol=1e-12, atol=1e-18)
            assert b[0, k] == pytest.approx(bk[0, 0], rel=1e-12, abs=1e-15)
        else:
            assert not A[0, k].any() and b[0, k] == -1.0
    assert h[0, 0] == pytest.approx(min(h_k), abs=1e-15)
    assert max(h_k) > h[0, 0] + cbf.BAND_M  # the case has dropped rows too


def test_the_margin_grows_with_the_ekf_std_and_the_barrier_looks_ahead_along_the_tracked_velocity():
    q = np.array([0.1, 0.1, 0.1])
    centre = kinematics.position(q, 0.5) + np.array([0.04, 0.0, 0.0])  # 40 mm beside the middle of the body
    cfg = cbf.CBFConfig()
    still, _, _ = cbf.barrier_constraints(_decoded(q, centre, np.zeros(3)), ARM, cfg)
    assert still[0, 0] == pytest.approx(0.04 - 0.005 - ARM.body_radius_m - cfg.margin_m, abs=1e-9)
    unsure, _, _ = cbf.barrier_constraints(_decoded(q, centre, np.zeros(3), q_std=1e-3), ARM, cfg)
    sigma = np.sqrt(np.sum(kinematics.jacobian(q, 1.0) ** 2)) * 1e-3  # the tip's std, whichever point is nearest
    assert unsure[0, 0] == pytest.approx(still[0, 0] - cfg.sigma_gain * sigma, abs=1e-9)
    prior, _, _ = cbf.barrier_constraints(_decoded(q, centre, np.zeros(3), q_std=1.0), ARM, cfg)  # the EKF's start
    assert prior[0, 0] == pytest.approx(still[0, 0] - cfg.sigma_gain * cfg.sigma_max_m, abs=1e-9)
    coming = np.array([-0.02, 0.0, 0.0])  # 20 mm/s towards the body: 20 mm nearer within a 1 s lookahead
    one_s = dataclasses.replace(cfg, lookahead_s=1.0)
    ahead, _, _ = cbf.barrier_constraints(_decoded(q, centre, coming), ARM, one_s)
    assert ahead[0, 0] == pytest.approx(still[0, 0] - 0.02 * one_s.lookahead_s, abs=1e-9)
    now, _, _ = cbf.barrier_constraints(_decoded(q, centre, coming), ARM, dataclasses.replace(cfg, lookahead_s=0.0))
    assert now[0, 0] == pytest.approx(still[0, 0], abs=1e-12)


def _run(spec, name):
    env = gym.make(cc_rl.ENV_ID, scenario="paper-body")
    obs, _ = env.reset(seed=0, options={"episode": spec})
    pol = make_policy(name, env)
    steps = []
    for _ in range(T):
        a, _ = pol.predict(obs)
        steps.append((obs.copy(), a, int(getattr(pol, "last_status", [0])[0])))
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return steps, info, pol


def test_where_the_field_collides_and_a_dodge_exists_the_filter_keeps_the_barrier_condition_and_avoids():
    spec = _crossing_episode(speed=0.02)
    _, info, _ = _run(spec, "tuned")
    assert info["ever_collided"]
    steps, info, pol = _run(spec, "tuned+cbf")
    assert not info["ever_collided"] and info["tip_error_m"] < 0.01
    gamma = min(1.0, pol.config.barrier_rate_1_s * ARM.dt_s)
    barriers = []
    for obs, a, status in steps:
        dec = decode_observation(obs[None].astype(np.float64), ARM, pol.max_obstacles)
        h, A, b = cbf.barrier_constraints(dec, ARM, pol.config)
        barriers.append(h[0, 0])
        if status == cbf.RELAXED:
            # infeasible only outside the safe set: at the start, while the EKF's wide std widens the margin
            assert h[0, 0] < 0
            continue
        assert np.all(A[0] @ a >= b[0] - 1e-7)  # the linearised conditions, as solved
        # and the barrier of the estimate's one-step prediction (the model the filter assumes)
        step = ARM.max_tendon_speed_m_s * ARM.dt_s * a
        nxt = dict(dec, q_hat=dec["q_hat"] + step, obstacle_pos=dec["obstacle_pos"] + ARM.dt_s * dec["obstacle_vel"])
        h1, _, _ = cbf.barrier_constraints(nxt, ARM, pol.config)
        assert h1[0, 0] >= (1 - gamma) * h[0, 0] - 2e-5  # to the linearisation's second order (a step moves <= 0.9 mm)
    barriers = np.array(barriers)
    inside = int(np.argmax(barriers >= 0))
    assert 0 < inside < len(barriers) // 2  # the safe set is reached early
    assert barriers[inside:].min() > -1e-4  # and the estimate stays in it (to the EKF's corrections)


def test_with_no_sphere_near_the_filter_applies_the_fields_action_exactly():
    spec = _crossing_episode(speed=0.02)
    far = dataclasses.replace(spec, obstacle_pos=spec.obstacle_pos + np.array([1.0, 1.0, 0.0]))
    env = gym.make(cc_rl.ENV_ID, scenario="paper-body")
    obs, _ = env.reset(seed=0, options={"episode": far})
    field, filt = make_policy("tuned", env), make_policy("tuned+cbf", env)
    for _ in range(60):
        a, _ = filt.predict(obs)
        assert a.dtype == np.float32 and a.tobytes() == field.predict(obs)[0].tobytes()
        obs, *_ = env.step(a)
    batch = np.stack([obs, obs])
    assert filt.predict(batch)[0].shape == (2, 3) and list(filt.last_status) == [cbf.UNCHANGED] * 2


def _broadcast_barriers(dec, arm, config):
    """The barriers and conditions of ``cbf.barrier_constraints`` as one numpy broadcast over
    (row, sphere, look-ahead time, body point): the formula the compiled loops replaced."""
    q, q_std = dec["q_hat"], dec["q_std"]
    centre, vel, radius, present = dec["obstacle_pos"], dec["obstacle_vel"], dec["obstacle_radius"], dec["obstacle_present"]
    d, dt, v_max = arm.tendon_distance_m, arm.dt_s, arm.max_tendon_speed_m_s
    n, K = centre.shape[:2]
    xi, tau = np.linspace(0.0, 1.0, config.n_body), config.lookahead_times_s
    body = kinematics.position(q[:, None, :], xi, d)
    ahead = centre[:, :, None, :] + tau[None, None, :, None] * vel[:, :, None, :]
    diff = body[:, None, None, :, :] - ahead[:, :, :, None, :]
    dist = np.linalg.norm(diff, axis=-1)
    near = np.argmin(dist, axis=-1)
    rho = np.take_along_axis(dist, near[..., None], axis=-1)[..., 0]
    normal = np.take_along_axis(diff, near[..., None, None], axis=-2)[..., 0, :] / np.maximum(rho, 1e-12)[..., None]
    J = kinematics.jacobian(q[:, None, None, :], xi[near], d)
    sigma = np.sqrt(np.sum((kinematics.jacobian(q, 1.0, d) * q_std[:, None, :]) ** 2, axis=(-2, -1)))
    sigma = np.minimum(sigma, config.sigma_max_m)
    h_k = rho - radius[..., None] - arm.body_radius_m - (config.margin_m + config.sigma_gain * sigma)[:, None, None]
    h = h_k.min(axis=-1)
    gamma = min(1.0, config.barrier_rate_1_s * dt)
    A = v_max * dt * np.einsum("nkti,nktij->nktj", normal, J)
    b = dt * np.einsum("nkti,nki->nkt", normal, vel) - gamma * h_k
    keep = present[..., None] & (h_k <= h[..., None] + cbf.BAND_M)
    A = np.where(keep[..., None], A, 0.0).reshape(n, K * len(tau), 3)
    b = np.where(keep, b, -1.0).reshape(n, K * len(tau))
    return np.where(present, h, np.inf), A, b


def _filter_observations(scenario, episodes, steps=400):
    """Decoded observations the filter meets on a scenario's episodes (the filter driving)."""
    env = gym.make(cc_rl.ENV_ID, scenario=scenario)
    pol = make_policy("tuned+cbf", env)
    seen = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            seen.append(obs)
            obs, _, term, trunc, _ = env.step(pol.predict(obs)[0])
            if term or trunc:
                break
    sim = env.unwrapped.sim
    return decode_observation(np.stack(seen).astype(np.float64), sim.arm, sim.max_obstacles), pol


@pytest.mark.parametrize("scenario", ["random", "paper-body"])
def test_the_compiled_barriers_equal_the_broadcast_formula_bit_for_bit(scenario):
    dec, pol = _filter_observations(scenario, episodes=3)
    for config in (pol.config, dataclasses.replace(pol.config, lookahead_s=0.0, n_body=7)):
        got, want = cbf.barrier_constraints(dec, pol.arm, config), _broadcast_barriers(dec, pol.arm, config)
        for g, w in zip(got, want):
            assert g.shape == w.shape and g.tobytes() == w.tobytes()
    # spheres the episodes do not bring near: moved and spread by hand, some absent
    rng = np.random.default_rng(4)
    wild = dict(dec, obstacle_pos=dec["obstacle_pos"] + rng.normal(scale=0.03, size=dec["obstacle_pos"].shape))
    wild["obstacle_present"] = dec["obstacle_present"] & (rng.uniform(size=dec["obstacle_present"].shape) < 0.7)
    for g, w in zip(cbf.barrier_constraints(wild, pol.arm, pol.config), _broadcast_barriers(wild, pol.arm, pol.config)):
        assert g.tobytes() == w.tobytes()


def _rows(a0, A, b, lo, hi, drop_dominated):
    out, status = np.empty((len(a0), 3)), np.empty(len(a0), np.int64)
    cbf._project_rows(a0, A, b, lo, hi, out, status, drop_dominated)
    return out, status


def test_dropping_dominated_conditions_changes_no_projection_bit_for_bit():
    """Every projection, relaxed or not, equals the full enumeration's, on the programmes the filter
    builds on its own episodes (many conditions from one sphere's look-ahead times, often infeasible)
    and on random ones with weakened copies of their rows."""
    dec, pol = _filter_observations("random", episodes=4)
    _, A, b = cbf.barrier_constraints(dec, pol.arm, pol.config)
    lo, hi = cbf.tendon_speed_box(dec["q_hat"], pol.arm)
    a0 = np.random.default_rng(0).uniform(-1, 1, (len(A), 3))
    rng = np.random.default_rng(5)
    for _ in range(300):
        ra0, rA, rb, rlo, rhi = _programme(rng, 6, scale=rng.choice([0.3, 3.0]))
        weaker = rb - rng.uniform(0.0, 0.5, rb.shape)  # the same normals asking less: dominated copies
        a0 = np.vstack([a0, ra0])
        A = np.vstack([A, np.pad(np.concatenate([rA, rA], 1), ((0, 0), (0, A.shape[1] - 12), (0, 0)))])
        b = np.vstack([b, np.pad(np.concatenate([rb, weaker], 1), ((0, 0), (0, b.shape[1] - 12)), constant_values=-1.0)])
        lo, hi = np.vstack([lo, rlo]), np.vstack([hi, rhi])
    fast, full = _rows(a0, A, b, lo, hi, True), _rows(a0, A, b, lo, hi, False)
    assert fast[0].tobytes() == full[0].tobytes() and fast[1].tobytes() == full[1].tobytes()
    assert np.sum(full[1] == cbf.RELAXED) > 50 and np.sum(full[1] == cbf.PROJECTED) > 50  # both paths were exercised


def test_a_condition_another_asks_more_than_everywhere_in_the_box_is_dropped_and_equal_ones_kept():
    lo, hi = -np.ones(3), np.ones(3)
    G = np.zeros((8, 3))
    g = np.zeros(8)
    G[:4] = [[1, 0, 0], [1, 0, 0], [1, 0, 0], [0.6, 0.8, 0]]
    g[:4] = [0.5, 0.2, 0.5, 0.2]  # row 1 asks less than row 0 by 0.3 everywhere; rows 0 and 2 are equal
    # row 3: a - b for rows 0 and 3 is 0.3 + 0.4 x - 0.8 y, which is positive somewhere in the box: kept
    for k in range(3):
        G[4 + k] = np.eye(3)[k]
    kept = cbf._drop_dominated_conditions(G, g, 4, 7, lo, hi, np.zeros(4, np.bool_))
    assert kept == 3
    np.testing.assert_array_equal(g[:3], [0.5, 0.5, 0.2])
    np.testing.assert_array_equal(G[:6], [[1, 0, 0], [1, 0, 0], [0.6, 0.8, 0], *np.eye(3)])


def test_a_non_finite_observation_is_refused_not_filtered_away():
    env = gym.make(cc_rl.ENV_ID, scenario="random")
    obs, _ = env.reset(seed=0)
    filt = make_policy("tuned+cbf", env)
    bad = obs.copy()
    bad[3] = np.nan  # an EKF std: its barrier would be NaN and its conditions dropped
    with pytest.raises(ValueError, match="non-finite"):
        filt.predict(bad)
    dec = decode_observation(obs[None].astype(np.float64), ARM, env.unwrapped.sim.max_obstacles)
    dec["obstacle_vel"][0, 0, 1] = np.inf
    dec["obstacle_present"][0, 0] = True
    with pytest.raises(ValueError, match="obstacle_vel of a present sphere"):
        cbf.barrier_constraints(dec, ARM, cbf.CBFConfig())


@pytest.mark.parametrize(
    "name, message",
    [
        ("zero+cbf", "not a safety filter's name"),
        ("tuned+cbf:speed=1", "is not KEY=VALUE with KEY one of"),
        ("tuned+cbf:margin_m=-1", "margin_m must be a finite number >= 0"),
        ("tuned+cbf:n_body=1", "n_body must be an int in [2, 1000]"),
        ("tuned+cbf:lookahead_step_s=0.001", "more than 50"),
        ("tuned+cbf:lookahead_step_s=0", "lookahead_step_s must be > 0"),
        ("tuned+cbf:n_body=x", "n_body must be int, got 'x'"),
        ("tuned+cbf:lookahead_s=1:lookahead_s=2", "lookahead_s is given twice"),
    ],
)
def test_a_bad_filter_name_is_refused_naming_the_part(name, message):
    with pytest.raises(ValueError) as ei:
        make_policy(name)
    assert message in str(ei.value) and name in str(ei.value)


def test_the_filters_defaults_are_the_best_point_of_its_published_tuning():
    res = json.loads((ROOT / "baselines/comparison/cbf/tuning.json").read_text())
    assert res["grid"] == {k: list(v) for k, v in cbf.TUNING_GRID.items()}
    best = max(res["board"], key=lambda b: (b["score"], -b["index"]))
    assert best["config"] == res["best"]
    defaults = cbf.CBFConfig()
    assert {k: getattr(defaults, k) for k in res["best"]} == res["best"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scenario", "nowhere"], "unknown scenario(s) ['nowhere']"),
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["--n-envs", "0"], "--n-envs must be >= 1, got 0"),
    ],
)
def test_bad_tuning_arguments_are_one_line_and_nothing_is_written(tmp_path, capsys, args, message):
    assert cbf._main(["tune", *args, "--out", str(tmp_path / "t.json")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "t.json").exists()
