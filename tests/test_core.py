"""cc_rl.envs.core: every numba kernel equals its numpy reference; BatchSim step semantics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cc_rl._nb import ekf as nbekf
from cc_rl._nb import geometry, layouts, linalg
from cc_rl._nb import kinematics as nbk
from cc_rl._nb import planner as nbplanner
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, TaskConfig
from cc_rl.envs import layout, threads
from cc_rl.envs.batch_sim import BatchSim
from cc_rl.envs.layout import decode_observation
from cc_rl.reference import kinematics, planner
from cc_rl.reference.estimation import PaperEKF
from cc_rl.reference.obstacles import polyline_dist2_point
from cc_rl.scenarios import EpisodeSampler, EpisodeSpec, load_scenario, resolve_sensor, sample_episode, true_position

ARM = ArmConfig()
D = ARM.tendon_distance_m


def random_q(rng, n, lo=ARM.tendon_min_m, hi=ARM.tendon_max_m):
    return rng.uniform(lo, hi, size=(n, 3))


def test_obs_layout_matches_the_documented_table():
    lay = layout.obs_layout(3)
    assert list(lay) == [
        "q_hat",
        "q_std_log",
        "tip_reading",
        "tip_reading_valid",
        "psp_hat",
        "goal",
        "goal_error_hat",
        "obstacles",
        "prev_action",
    ]
    assert [s.stop - s.start for s in lay.values()] == [3, 3, 3, 1, 9, 3, 3, 36, 3]
    assert lay["q_hat"].start == 0 and lay["prev_action"].stop == 64
    res = layout.obs_layout(3, residual=True)
    assert list(res)[-1] == "base_action" and res["base_action"] == slice(64, 67)
    for K, residual in ((0, False), (3, False), (3, True), (5, True)):
        lo, hi = layout.obs_bounds(K, residual)
        assert lo.dtype == hi.dtype == np.float32 and np.all(np.isfinite(lo)) and np.all(lo < hi)
        assert lo.shape[0] == max(s.stop for s in layout.obs_layout(K, residual).values()) == 28 + 12 * K + 3 * residual


# ------------------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("kind", ["random", "straight", "near_straight", "wide"])
def test_position_and_jacobian_equal_numpy(kind):
    rng = np.random.default_rng(1)
    if kind == "random":
        qs = random_q(rng, 200)
    elif kind == "straight":
        qs = np.repeat(rng.uniform(0.085, 0.115, size=(50, 1)), 3, axis=1)
    elif kind == "near_straight":
        qs = np.repeat(rng.uniform(0.085, 0.115, size=(50, 1)), 3, axis=1) + rng.normal(0, 1e-7, size=(50, 3))
    else:
        qs = random_q(rng, 200, 0.06, 0.14)
    for q in qs:
        for xi in (0.0, 1.0 / 3.0, 0.5, 2.0 / 3.0, 1.0, rng.uniform()):
            p = np.array(nbk.position_point(q[0], q[1], q[2], xi, D, 1.0))
            np.testing.assert_allclose(p, kinematics.position(q, xi, D), rtol=0, atol=1e-12)
            J = np.reshape(nbk.jacobian_tuple(q[0], q[1], q[2], xi, D), (3, 3))
            np.testing.assert_allclose(J, kinematics.jacobian(q, xi, D), rtol=1e-12, atol=1e-12)
            assert np.all(np.isfinite(J))


def test_point_and_jacobian_are_position_point_and_jacobian_tuple_exactly():
    """The EKF's update takes both at the tip from one evaluation; they must be the same floats."""
    rng = np.random.default_rng(2)
    qs = np.vstack([random_q(rng, 300, 0.06, 0.14), np.repeat(rng.uniform(0.085, 0.115, size=(20, 1)), 3, axis=1)])
    for q in qs:
        for xi in (1.0, 0.5, rng.uniform()):
            px, py, pz, J = nbk.point_and_jacobian(q[0], q[1], q[2], xi, D)
            assert (px, py, pz) == nbk.position_point(q[0], q[1], q[2], xi, D, 1.0)
            assert J == nbk.jacobian_tuple(q[0], q[1], q[2], xi, D)


def test_the_half_angle_walk_gives_the_backbone_points():
    """The step's estimated body and the true body's clearance walk their points by complex
    multiplication from one sin/cos (geometry.arc_steps, half_angle_step): the points of the reference."""
    rng = np.random.default_rng(3)
    qs = np.vstack([random_q(rng, 200, 0.06, 0.14), np.repeat(rng.uniform(0.085, 0.115, size=(5, 1)), 3, axis=1)])
    for q in qs:
        for scale, n in ((1.0, 11), (1.03, 21)):
            u, v, S, straight, ch, sh, ik, ik2 = geometry.arc_steps(q[0], q[1], q[2], D, scale, n)
            cm, sm = 1.0, 0.0
            for m in range(1, n):
                if straight:
                    p = (0.0, 0.0, S * (m / (n - 1)))
                else:
                    cm, sm, *p = geometry.half_angle_step(cm, sm, ch, sh, u, v, ik, ik2)
                # position_point's (and numpy's) series below w = 1e-2 is off by up to ~3e-15 m there
                np.testing.assert_allclose(p, kinematics.position(scale * q, m / (n - 1), D), rtol=0, atol=5e-15)


def test_the_vectorised_chord_distances_are_the_scalar_segment_distances_exactly():
    """chord_distances2 / chord_closest2 (branch-free loops that LLVM vectorises) give each chord the
    floats of segment_distance2 / segment_closest, in every branch: before a chord's start, past its end,
    inside it, on it, and on a degenerate chord; first_min is the first of equal minima."""
    rng = np.random.default_rng(11)
    n = 40
    xs, ys, zs = (rng.normal(0.0, 0.03, n) for _ in range(3))
    xs[7], ys[7], zs[7] = xs[6], ys[6], zs[6]  # a chord of zero length
    points = list(rng.normal(0.0, 0.04, (300, 3)))
    points += [(xs[3], ys[3], zs[3]), (0.5 * (xs[4] + xs[5]), 0.5 * (ys[4] + ys[5]), 0.5 * (zs[4] + zs[5]))]
    seen = set()
    for p in points:
        d2, c2 = np.full(n, -1.0), np.full(n, -1.0)
        geometry.chord_distances2(xs, ys, zs, n - 1, p[0], p[1], p[2], d2)
        geometry.chord_closest2(xs, ys, zs, n - 1, p[0], p[1], p[2], c2)
        assert d2[n - 1] == c2[n - 1] == -1.0, "nothing past the last chord is written"
        for m in range(n - 1):
            a, b = (xs[m], ys[m], zs[m]), (xs[m + 1], ys[m + 1], zs[m + 1])
            assert d2[m] == geometry.segment_distance2(*a, *b, *p)
            assert c2[m] == geometry.segment_closest(*a, *b, *p)[0]
            dot = np.dot(np.subtract(p, a), np.subtract(b, a))
            seen.add("before" if dot <= 0 else "after" if dot >= np.dot(np.subtract(b, a), np.subtract(b, a)) else "inside")
    assert seen == {"before", "after", "inside"}
    poly = np.stack([xs, ys, zs], axis=1)[None]
    for p in points:  # and the polyline distance of the multi-segment body and the samplers
        d2 = np.empty(n - 1)
        geometry.chord_distances2(xs, ys, zs, n - 1, p[0], p[1], p[2], d2)
        assert geometry.first_min(d2, n - 1)[1] == polyline_dist2_point(poly, 0, p[0], p[1], p[2])
    assert geometry.first_min(np.array([3.0, 1.0, 2.0, 1.0]), 4) == (1, 1.0)
    assert geometry.first_min(np.array([np.nan, 2.0, 0.5]), 2) == (1, 2.0)


def test_true_arm_position_is_scaled_tendons_with_true_d():
    rng = np.random.default_rng(2)
    for q in random_q(rng, 100):
        d_true, scale, xi = rng.uniform(0.012, 0.015), rng.uniform(0.9, 1.1), rng.uniform()
        p = np.array(nbk.position_point(q[0], q[1], q[2], xi, d_true, scale))
        np.testing.assert_allclose(p, true_position(q, xi, d_true, scale), rtol=0, atol=1e-12)


def test_3x3_tuple_products_and_inverse_equal_numpy():
    rng = np.random.default_rng(11)
    for _ in range(100):
        A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        ta, tb = tuple(A.ravel()), tuple(B.ravel())
        np.testing.assert_allclose(np.reshape(linalg.mm(ta, tb), (3, 3)), A @ B, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(np.reshape(linalg.mm_t(ta, tb), (3, 3)), A @ B.T, rtol=1e-13, atol=1e-14)
        S = A @ A.T + 0.1 * np.eye(3)  # the EKF's innovation covariance is SPD
        np.testing.assert_allclose(np.reshape(linalg.inv3_tuple(tuple(S.ravel())), (3, 3)), np.linalg.inv(S), rtol=1e-9)


def test_solve3_equals_numpy_and_pivots():
    rng = np.random.default_rng(3)
    for trial in range(300):
        A = rng.normal(size=(3, 3))
        if trial % 3 == 0:  # a zero leading entry: needs a row swap (then a tiny one: needs the larger pivot)
            A[0, 0] = 0.0 if trial % 2 else 1e-14
        if trial % 5 == 0:
            A[1, 1] = A[0, 1] * A[1, 0] / A[0, 0] if A[0, 0] else 0.0  # a zero second pivot without a swap
        b = rng.normal(size=3)
        x = np.array(linalg.solve3(tuple(A.ravel()), *b))
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------------------------------- EKF
def _ekf_kernel_run(x0, us, ys, ekf, arm):
    x, P = np.array(x0, dtype=float), ekf.p0_m2 * np.eye(3)
    out = []
    for u, y in zip(us, ys):
        has = y is not None
        yy = y if has else np.zeros(3)
        nbekf.ekf_point(x, P, u[0], u[1], u[2], has, yy[0], yy[1], yy[2], arm.dt_s, ekf.q_m2, ekf.r_m2, arm.tendon_distance_m)
        out.append((x.copy(), P.copy()))
    return out


@pytest.mark.parametrize("missing_prob", [0.0, 0.3])
def test_ekf_step_equals_paper_ekf_over_trajectory(missing_prob):
    rng = np.random.default_rng(4)
    ekf = EKFConfig()
    q = np.array([0.1, 0.095, 0.105])
    x0 = q + rng.normal(0, 3e-3, 3)
    us, ys = [], []
    for _ in range(400):
        u = rng.uniform(-ARM.max_tendon_speed_m_s, ARM.max_tendon_speed_m_s, 3)
        q = np.clip(q + ARM.dt_s * u, ARM.tendon_min_m, ARM.tendon_max_m)
        y = kinematics.position(q, 1.0) + rng.normal(0, 5e-3, 3)
        us.append(u)
        ys.append(None if rng.uniform() < missing_prob else y)
    ref = PaperEKF(x0, ekf, ARM.dt_s, D)
    got = _ekf_kernel_run(x0, us, ys, ekf, ARM)
    for (x, P), u, y in zip(got, us, ys):
        ref.predict(u)
        ref.update(y)
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, ref.P, rtol=1e-9, atol=1e-15)


# --------------------------------------------------------------------------------------- planner
def _planner_kernel(q_hat, goal, opos, present, pl, arm):
    prm = BatchSim(1, arm, EKFConfig(), pl, TaskConfig())._prm
    out = np.zeros(3)
    K = opos.shape[0]
    nbplanner.planner_point(
        np.asarray(q_hat, float),
        np.asarray(goal, float),
        opos.reshape(-1).copy(),
        present.astype(float),
        K,
        prm,
        np.asarray(pl.psp_xi, float),
        out,
    )
    return out


@pytest.mark.parametrize(
    "pl",
    [
        PlannerConfig(),
        PlannerConfig(repulsion_gain=2e-6),
        PlannerConfig(repulsion_gain=2e-6, whole_body=False),
        PlannerConfig(repulsion_gain=1e-5, n_psp=5, damping=1e-2),
    ],
    ids=["paper", "tuned", "tip_only", "five_psp"],
)
def test_planner_equals_reference(pl):
    rng = np.random.default_rng(5)
    n_active = 0
    n_sat = 0
    for _trial in range(300):
        q = random_q(rng, 1)[0]
        goal = kinematics.position(random_q(rng, 1)[0], 1.0)
        K = 3
        xi = rng.uniform(0.2, 1.0, K)
        body = kinematics.position(q, xi)
        near = rng.uniform() < 0.7
        dist = rng.uniform(0.003, 0.07, K) if near else rng.uniform(0.1, 0.3, K)
        dirs = rng.normal(size=(K, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        opos = body + dist[:, None] * dirs
        present = rng.uniform(size=K) < 0.8
        ref = planner.planner_action(q, goal, opos, present, pl, ARM)
        got = _planner_kernel(q, goal, opos, present, pl, ARM)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
        n_active += bool(near and present.any())
        n_sat += np.isclose(np.abs(ref).max(), ARM.max_tendon_speed_m_s)
    assert n_active > 50 and n_sat > 10  # both branches exercised


# ------------------------------------------------------------------------------------- collision
def test_clearance_equals_brute_force_on_dense_points():
    rng = np.random.default_rng(6)
    r_body = ARM.body_radius_m
    for _trial in range(60):
        q = random_q(rng, 1)[0]
        d_true, scale = rng.uniform(0.012, 0.015), rng.uniform(0.9, 1.1)
        K = 3
        pos = true_position(q, rng.uniform(0, 1, K), d_true, scale) + rng.normal(0, 0.02, (K, 3))
        rad = rng.uniform(0.003, 0.008, K)
        present = np.array([1.0, 1.0, float(rng.uniform() < 0.5)])
        # (a) the kernel's polyline (33 points) vs 10,001 points dense ALONG that polyline
        n = 33
        knots = true_position(q, np.linspace(0, 1, n), d_true, scale)
        s = np.linspace(0, n - 1, 10001)
        idx = np.minimum(s.astype(int), n - 2)
        frac = (s - idx)[:, None]
        dense_poly = knots[idx] * (1 - frac) + knots[idx + 1] * frac
        # (b) 10,001 points dense along the TRUE arc
        dense_arc = true_position(q, np.linspace(0, 1, 10001), d_true, scale)

        def brute(pts):
            c = [np.linalg.norm(pts - pos[j], axis=1).min() - rad[j] - r_body for j in range(K) if present[j] > 0.5]  # noqa: B023 (called in this iteration only)
            return min(c)

        got33 = geometry.body_clearance(q[0], q[1], q[2], d_true, scale, 33, pos.reshape(-1), rad, present, K, r_body)
        assert abs(got33 - brute(dense_poly)) < 1e-5
        # against the true arc the 33-point polyline is off by at most its sagitta (<= ~2e-5 m at max bend)
        kappa = kinematics.tendons_to_config(q * scale, d_true)[0]
        seg = scale * q.mean() / (n - 1)
        sagitta = (1 - np.cos(kappa * seg / 2)) / max(kappa, 1e-12)
        assert abs(got33 - brute(dense_arc)) <= sagitta + 1e-9
        got129 = geometry.body_clearance(q[0], q[1], q[2], d_true, scale, 129, pos.reshape(-1), rad, present, K, r_body)
        assert abs(got129 - brute(dense_arc)) < 1e-5


def test_no_obstacle_clearance_is_documented_constant():
    q = np.array([0.1, 0.1, 0.1])
    c = geometry.body_clearance(q[0], q[1], q[2], D, 1.0, 33, np.zeros(9), np.zeros(3), np.zeros(3), 3, ARM.body_radius_m)
    assert c == geometry.CLEARANCE_NO_OBSTACLE == 1.0


# ------------------------------------------------------------------------------------- BatchSim
def make_spec(
    T, K=3, q_true0=(0.1, 0.095, 0.105), q_hat0=None, goal=(0.01, 0.0, 0.09), obstacles=(), d_true=D, scale=1.0, missing=None, noise=None
):
    """obstacles: list of (pos (3,), radius) static spheres."""
    opos = np.zeros((T + 1, K, 3))
    rad = np.zeros(K)
    present = np.zeros(K, dtype=bool)
    for j, (p, r) in enumerate(obstacles):
        opos[:, j] = p
        rad[j] = r
        present[j] = True
    q_true0 = np.asarray(q_true0, float)
    return EpisodeSpec(
        q_true0=q_true0,
        q_hat0=q_true0.copy() if q_hat0 is None else np.asarray(q_hat0, float),
        goal=np.asarray(goal, float),
        obstacle_radius=rad,
        obstacle_present=present,
        obstacle_pos=opos,
        obstacle_vel=np.zeros((T + 1, K, 3)),
        tip_noise=np.zeros((T, 3)) if noise is None else noise,
        reading_missing=np.zeros(T, dtype=bool) if missing is None else missing,
        obstacle_pos_noise=np.zeros((T + 1, K, 3)),
        obstacle_vel_noise=np.zeros((T + 1, K, 3)),
        true_tendon_distance_m=d_true,
        true_length_scale=scale,
    )


def new_sim(n=1, task=TaskConfig(), pl=PlannerConfig(), residual_scale=None, **kw):
    return BatchSim(n, ARM, EKFConfig(), pl, task, residual_scale=residual_scale, **kw)


def sampled_spec(rng, name="random", T=400):
    sc = load_scenario(name)
    return sample_episode(rng, sc, ARM, resolve_sensor(sc), max_steps=T, max_obstacles=3)


def test_tendon_limits_hold_under_saturating_actions():
    rng = np.random.default_rng(7)
    sim = new_sim(4, task=TaskConfig(reward_mode="constrained"))
    for i in range(4):
        sim.load_episode(i, make_spec(400))
    for _t in range(400):
        a = np.sign(rng.normal(size=(4, 3))) * rng.uniform(0.5, 3.0, size=(4, 3))  # out-of-range too
        sim.step(a)
        assert np.all(sim.true_q >= ARM.tendon_min_m) and np.all(sim.true_q <= ARM.tendon_max_m)
        assert np.all(np.abs(sim.action) <= 1.0)
    assert np.isclose(sim.true_q, ARM.tendon_min_m).any() or np.isclose(sim.true_q, ARM.tendon_max_m).any()


def test_ekf_in_sim_equals_paper_ekf_with_commanded_speeds():
    rng = np.random.default_rng(8)
    spec = sampled_spec(rng, "mismatch")
    sim = new_sim()
    sim.load_episode(0, spec)
    ref = PaperEKF(spec.q_hat0, EKFConfig(), ARM.dt_s, D)
    for t in range(1, 401):
        sim.step(rng.uniform(-1, 1, (1, 3)))
        u = sim.action[0] * ARM.max_tendon_speed_m_s  # commanded, even where the end stop clipped the arm
        ref.predict(u)
        if spec.reading_missing[t - 1]:
            ref.update(None)
            assert sim.obs[0, 9] == 0.0
        else:
            y = true_position(sim.true_q[0], 1.0, spec.true_tendon_distance_m, spec.true_length_scale) + spec.tip_noise[t - 1]
            ref.update(y)
            np.testing.assert_allclose(sim.obs[0, 6:9] * layout.POS_SCALE_M, y, atol=1e-8)
        np.testing.assert_allclose(sim.q_hat[0], ref.x, rtol=0, atol=1e-9)
        if sim.truncated[0]:
            break
    assert t == 400 and sim.truncated[0]


def test_clearance_is_on_the_true_arm_not_the_estimate():
    T = 20
    q_true = np.array([0.1, 0.1, 0.1])  # straight, true tip at (0, 0, 0.1)
    q_hat = np.array([0.09, 0.11, 0.11])  # estimate bent far away
    p_hat_mid = kinematics.position(q_hat, 1.0)  # estimated tip, ~47 mm beside the true body
    # obstacle ON the estimated body but 5 cm from the true one: no collision
    sim = new_sim(task=TaskConfig(max_episode_steps=T))
    sim.load_episode(0, make_spec(T, q_true0=q_true, q_hat0=q_hat, obstacles=[(p_hat_mid, 0.005)]))
    sim.step(np.zeros((1, 3)))
    assert sim.collided[0] == 0.0 and sim.clearance_m[0] > 0.02
    # obstacle on the TRUE body, far from the estimate: collision, termination
    sim.load_episode(0, make_spec(T, q_true0=q_true, q_hat0=q_hat, obstacles=[(np.array([0.0, 0.01, 0.06]), 0.005)]))
    sim.step(np.zeros((1, 3)))
    assert sim.collided[0] == 1.0 and sim.terminated[0] and sim.cost[0] == 1.0
    np.testing.assert_allclose(sim.clearance_m[0], 0.01 - 0.005 - ARM.body_radius_m, atol=1e-12)
    # with model mismatch the true (scaled) arm decides: obstacle just above the nominal tip
    tip_nominal = kinematics.position(q_true, 1.0)
    obst = tip_nominal + np.array([0, 0, 0.02 + ARM.body_radius_m])  # 20 mm above, radius 5 mm
    sim.load_episode(0, make_spec(T, q_true0=q_true, obstacles=[(obst, 0.005)], scale=1.0))
    sim.step(np.zeros((1, 3)))
    assert abs(sim.clearance_m[0] - 0.015) < 1e-12
    sim.load_episode(0, make_spec(T, q_true0=q_true, obstacles=[(obst, 0.005)], scale=1.1))  # true arm 1 cm longer
    sim.step(np.zeros((1, 3)))
    assert abs(sim.clearance_m[0] - 0.005) < 1e-12


def test_collision_does_not_terminate_when_configured_and_success_needs_no_collision():
    T = 10
    q = np.array([0.1, 0.1, 0.1])
    tip = kinematics.position(q, 1.0)
    sim = new_sim(task=TaskConfig(max_episode_steps=T, reward_mode="constrained"))
    sim.load_episode(0, make_spec(T, q_true0=q, goal=tip, obstacles=[(np.array([0.0, 0.0, 0.05]), 0.005)]))
    for _t in range(T):
        sim.step(np.zeros((1, 3)))
        assert not sim.terminated[0] and sim.collided[0] == 1.0
        assert sim.is_success[0] == 0.0  # at the goal, but collided
        np.testing.assert_allclose(sim.reward[0], 0.0, atol=1e-9)  # constrained: no penalty (the cost is info["cost"])
        assert sim.cost[0] == 1.0
    assert sim.truncated[0] and sim.step_count[0] == T
    # no obstacle: at the goal -> success at the last step
    sim.load_episode(0, make_spec(T, q_true0=q, goal=tip))
    for _t in range(T):
        sim.step(np.zeros((1, 3)))
    assert sim.is_success[0] == 1.0 and sim.clearance_m[0] == geometry.CLEARANCE_NO_OBSTACLE


@pytest.mark.parametrize("mode", ["penalty", "constrained"])
def test_reward_formula(mode):
    rng = np.random.default_rng(9)
    task = TaskConfig(reward_mode=mode)
    sim = new_sim(task=task)
    spec = sampled_spec(rng)
    sim.load_episode(0, spec)
    for _ in range(50):
        a = rng.uniform(-1.5, 1.5, (1, 3))
        sim.step(a)
        tip = true_position(sim.true_q[0], 1.0, spec.true_tendon_distance_m, spec.true_length_scale)
        err = np.linalg.norm(tip - spec.goal)
        applied = np.clip(a, -1, 1)
        expect = -(
            task.distance_weight * min(err / task.distance_scale_m, 1.0)
            + task.goal_weight * (err >= task.goal_tolerance_m)
            + task.effort_weight * np.mean(applied**2)
        )
        if mode == "penalty":
            expect -= (task.max_episode_steps + 1) * (task.distance_weight + task.goal_weight + task.effort_weight) * sim.collided[0]
        np.testing.assert_allclose(sim.reward[0], expect, atol=1e-12)
        np.testing.assert_allclose(sim.tip_error_m[0], err, atol=1e-12)
        assert -task.max_step_cost <= expect + (task.collision_penalty * sim.collided[0]) <= 0.0
        if sim.terminated[0]:
            break


def test_penalty_exceeds_the_worst_collision_free_episode():
    for T, w in ((400, 0.05), (1, 0.0), (37, 2.0)):
        task = TaskConfig(max_episode_steps=T, effort_weight=w, goal_weight=0.3)
        worst_free = -T * (0.5 + 0.3 + w)  # every step at the largest cost
        best_collided = -task.collision_penalty  # a collision on the first step at zero cost
        assert best_collided < worst_free and task.max_step_cost == 0.5 + 0.3 + w
    assert TaskConfig(reward_mode="constrained").collision_penalty == 0.0
    with pytest.raises(ValueError, match="reward_mode"):
        TaskConfig(reward_mode="lagrangian")


def test_non_finite_action_raises_and_leaves_every_arm_untouched():
    rng = np.random.default_rng(10)
    sim = new_sim(3)
    for i in range(3):
        sim.load_episode(i, sampled_spec(rng))
    sim.step(rng.uniform(-1, 1, (3, 3)))
    before = {k: v.copy() for k, v in sim.buffers().items()}
    for bad in (np.nan, np.inf, -np.inf):
        a = rng.uniform(-1, 1, (3, 3))
        a[2, 1] = bad
        with pytest.raises(ValueError, match="env 2"):
            sim.step(a)
        for k, v in sim.buffers().items():  # every buffer of every arm untouched
            np.testing.assert_array_equal(before[k], v, err_msg=k)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((2, 3)))


def test_residual_zero_reproduces_planner_from_observed_quantities():
    rng = np.random.default_rng(11)
    pl = PlannerConfig(repulsion_gain=2e-6)
    sim = new_sim(pl=pl, residual_scale=2.0)
    spec = sampled_spec(rng)
    sim.load_episode(0, spec)
    lay = sim.layout
    for t in range(400):
        # the obs shows the estimate and the TRACKED obstacles (true + tracker noise) ...
        seen = decode_observation(sim.obs[:1], ARM, 3, residual=True)
        opos = spec.obstacle_pos[t] + spec.obstacle_pos_noise[t]
        np.testing.assert_allclose(seen["obstacle_pos"][0, spec.obstacle_present], opos[spec.obstacle_present], atol=1e-8)
        np.testing.assert_allclose(seen["q_hat"][0], sim.q_hat[0], atol=1e-8)
        # ... and the base action is the planner on exactly those (float32) observed values
        u = planner.planner_action(seen["q_hat"][0], seen["goal"][0], seen["obstacle_pos"][0], seen["obstacle_present"][0], pl, ARM)
        np.testing.assert_allclose(sim.next_base_action[0], u / ARM.max_tendon_speed_m_s, atol=1e-9)
        np.testing.assert_allclose(sim.obs[0, lay["base_action"]], u / ARM.max_tendon_speed_m_s, atol=1e-6)
        sim.step(np.zeros((1, 3)))
        np.testing.assert_allclose(sim.action[0], u / ARM.max_tendon_speed_m_s, atol=1e-9)
        if sim.terminated[0] or sim.truncated[0]:
            break


def test_observation_features_equal_a_numpy_computation_on_the_estimate():
    """The scaled entries and the derived clearance features, recomputed here from the EKF estimate
    and the tracked obstacles with kinematics.position and a dense brute-force distance."""
    rng = np.random.default_rng(13)
    sim = new_sim(task=TaskConfig(reward_mode="constrained"))
    spec = sampled_spec(rng)
    sim.load_episode(0, spec)
    lay = sim.layout
    c, h = 0.5 * (ARM.tendon_min_m + ARM.tendon_max_m), 0.5 * (ARM.tendon_max_m - ARM.tendon_min_m)
    checked = 0
    for t in range(120):
        sim.step(rng.uniform(-1, 1, (1, 3)))
        o = sim.obs[0].astype(np.float64)
        x = sim.q_hat[0]
        np.testing.assert_allclose(o[lay["q_hat"]], (x - c) / h, atol=1e-6)
        np.testing.assert_allclose(o[lay["q_std_log"]], np.clip(np.log10(np.sqrt(np.diag(sim.P[0])) / 1e-3), -3, 3), atol=1e-6)
        tip_hat = kinematics.position(x, 1.0, D)
        np.testing.assert_allclose(o[lay["psp_hat"]].reshape(3, 3) * 0.1, kinematics.position(x, np.array([1, 2 / 3, 1 / 3]), D), atol=1e-8)
        np.testing.assert_allclose(o[lay["goal_error_hat"]] * 0.05, spec.goal - tip_hat, atol=1e-8)
        slots = o[lay["obstacles"]].reshape(3, 12)
        row = t + 1
        dense = kinematics.position(x, np.linspace(0, 1, 11), D)  # the estimated 11-point polyline, densified
        seg = dense[:-1, None, :] + np.linspace(0, 1, 2001)[None, :, None] * (dense[1:] - dense[:-1])[:, None, :]
        seg = seg.reshape(-1, 3)
        for j in range(3):
            if not spec.obstacle_present[j]:
                assert np.all(slots[j, :8] == 0) and slots[j, 8] == layout.CLEARANCE_OBS_MAX and np.all(slots[j, 9:] == 0)
                continue
            centre = spec.obstacle_pos[row, j] + spec.obstacle_pos_noise[row, j]
            np.testing.assert_allclose(slots[j, 0:3] * 0.1, centre, atol=1e-8)
            np.testing.assert_allclose(slots[j, 3:6] * 0.05, spec.obstacle_vel[row, j] + spec.obstacle_vel_noise[row, j], atol=1e-8)
            np.testing.assert_allclose(slots[j, 6] * 0.01, spec.obstacle_radius[j], atol=1e-9)
            dist = np.linalg.norm(seg - centre, axis=1)
            k = np.argmin(dist)
            clear = (dist[k] - spec.obstacle_radius[j] - ARM.body_radius_m) / 0.05
            if -1 < clear < 4:
                np.testing.assert_allclose(slots[j, 8], clear, atol=1e-4)
                unit = (centre - seg[k]) / dist[k]
                np.testing.assert_allclose(slots[j, 9:12], unit, atol=2e-3)
                assert abs(np.linalg.norm(slots[j, 9:12]) - 1) < 1e-6
                checked += 1
    assert checked > 50


def test_batch_equals_single():
    rng = np.random.default_rng(12)
    specs = [sampled_spec(rng) for _ in range(3)]
    acts = rng.uniform(-1, 1, (100, 3, 3))
    batch = new_sim(3, task=TaskConfig(reward_mode="constrained"))
    for i, s in enumerate(specs):
        batch.load_episode(i, s)
    singles = [new_sim(1, task=TaskConfig(reward_mode="constrained")) for _ in range(3)]
    for s, sp in zip(singles, specs):
        s.load_episode(0, sp)
    for t in range(100):
        batch.step(acts[t])
        for i, s in enumerate(singles):
            s.step(acts[t, i : i + 1])
            np.testing.assert_array_equal(batch.obs[i], s.obs[0])
            assert batch.reward[i] == s.reward[0]


def test_true_state_is_read_only():
    sim = new_sim(task=TaskConfig(max_episode_steps=10))
    sim.load_episode(0, make_spec(10))
    with pytest.raises(ValueError):
        sim.true_q[0, 0] = 0.0


def test_pickle_round_trip_keeps_views_live():
    import pickle

    rng = np.random.default_rng(13)
    sim = new_sim(2)
    for i in range(2):
        sim.load_episode(i, sampled_spec(rng))
    sim.step(rng.uniform(-1, 1, (2, 3)))
    sim2 = pickle.loads(pickle.dumps(sim))
    for _ in range(20):
        a = rng.uniform(-1, 1, (2, 3))
        sim.step(a)
        sim2.step(a)
        np.testing.assert_array_equal(sim.obs, sim2.obs)
        np.testing.assert_array_equal(sim.clearance_m, sim2.clearance_m)
        np.testing.assert_array_equal(sim2.clearance_m, sim2.buffers()["info"][:, layouts.I_CLEAR])
        np.testing.assert_array_equal(sim2.true_q, sim2.buffers()["st"][:, layouts.S_Q : layouts.S_Q + 3])


def test_load_sampled_equals_sampling_a_spec_then_loading_it():
    # The fused compiled path (draw straight into the buffers) is load_episode(sample_episode(rng)).
    sc = load_scenario("mismatch")
    sampler = EpisodeSampler(sc, ARM, resolve_sensor(sc), 400, 3)
    fused, plain = new_sim(2, parallel=False), new_sim(2, parallel=False)
    for i, seed in enumerate((3, 4)):
        ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
        assert fused.load_sampled(i, ra, sampler) == 0
        plain.load_episode(i, sampler.sample(rb))
        assert ra.bit_generator.state == rb.bit_generator.state
    for k, v in fused.buffers().items():  # the episode rows and statics, the arms, observations, infos
        np.testing.assert_array_equal(v, plain.buffers()[k], err_msg=k)


def test_load_sampled_and_load_episode_refuse_what_would_overrun_the_buffers():
    sc = load_scenario("random")
    sim = new_sim(2)
    with pytest.raises(IndexError):
        sim.load_sampled(2, np.random.default_rng(0), EpisodeSampler(sc, ARM, None, 400, 3))
    with pytest.raises(ValueError, match="T=50"):
        sim.load_sampled(0, np.random.default_rng(0), EpisodeSampler(sc, ARM, None, 50, 3))
    spec = sampled_spec(np.random.default_rng(0))
    for field, bad in (
        ("obstacle_vel", spec.obstacle_vel[:10]),
        ("obstacle_pos_noise", spec.obstacle_pos_noise[:, :2]),
        ("reading_missing", spec.reading_missing[:5]),
    ):
        with pytest.raises(ValueError, match=field):
            sim.load_episode(0, dataclasses.replace(spec, **{field: bad}))


def test_episode_buffer_on_huge_pages_is_zeroed_writable_and_pickles():
    import pickle

    a = threads.zeros_huge_pages((64, 401, 31))  # 6 MB: the mmap path where the OS has it
    assert a.shape == (64, 401, 31) and a.dtype == np.float64 and a.flags.writeable and not a.any()
    a[3, 4, 5] = 1.5
    b = pickle.loads(pickle.dumps(a))
    assert b[3, 4, 5] == 1.5 and b.sum() == 1.5


def test_parallel_none_threads_only_large_batches():
    assert new_sim(threads.AUTO_PARALLEL_MIN_ENVS - 1).n_threads() == 1
    assert new_sim(4, parallel=True).n_threads() == min(4, threads.available_cores())
    assert new_sim(threads.AUTO_PARALLEL_MIN_ENVS, parallel=False).n_threads() == 1


def test_skipped_arms_are_untouched_and_the_others_step_as_usual():
    rng = np.random.default_rng(21)
    specs = [sampled_spec(rng) for _ in range(4)]
    a, b = new_sim(4), new_sim(4)
    for i, s in enumerate(specs):
        a.load_episode(i, s)
        b.load_episode(i, s)
    skip = np.array([False, True, False, True])
    keys = ("st", "info", "obs", "t")
    before = [b.buffers()[k].copy() for k in keys]
    act = rng.uniform(-1, 1, (4, 3))
    act_nan = act.copy()
    act_nan[3] = np.nan  # a skipped arm's action is not read
    a.step(act)
    b.step(act_nan, skip=skip)
    for x, y, y0 in zip((a.buffers()[k] for k in keys), (b.buffers()[k] for k in keys), before):
        np.testing.assert_array_equal(x[~skip], y[~skip])
        np.testing.assert_array_equal(y[skip], y0[skip])
    with pytest.raises(ValueError, match="skip"):
        b.step(act, skip=np.ones(3, dtype=bool))


def test_the_kernel_state_refuses_a_buffer_the_kernels_could_not_write_in_place():
    """ArmBatchState holds the sim's own arrays: a wrong dtype, dimension or a strided view (which numba
    would see as another type, or copy) is refused with the field's name."""
    from cc_rl._nb.state import FIELDS, arm_batch_state

    good = [np.zeros((2,) * typ.ndim, dtype=str(typ.dtype)) for _, typ, _ in FIELDS]
    arm_batch_state(*good)  # accepted
    for k, bad in ((4, good[4][:, ::2]), (6, good[6].astype(np.float64)), (5, good[5][None])):
        args = list(good)
        args[k] = bad
        with pytest.raises(ValueError, match=f"field {FIELDS[k][0]!r} must be a writable C-contiguous"):
            arm_batch_state(*args)
    with pytest.raises(ValueError, match="takes 12 arrays"):
        arm_batch_state(*good[:-1])


def test_the_kernel_state_module_imports_without_docstrings_and_runs_without_the_jit():
    """``python -OO`` strips docstrings (the state module appends its field table to its own), and
    ``NUMBA_DISABLE_JIT=1`` runs the kernels as Python (the state is then a plain namespace)."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np\nfrom cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, TaskConfig\n"
        "from cc_rl.envs.batch_sim import BatchSim\n"
        "s = BatchSim(2, ArmConfig(), EKFConfig(), PlannerConfig(), TaskConfig(max_episode_steps=5), max_obstacles=1)\n"
        "s.step(np.zeros((2, 3))); print(s.step_count.tolist())\n"
    )
    for flags, env in ((["-OO"], {}), ([], {"NUMBA_DISABLE_JIT": "1"})):
        r = subprocess.run([sys.executable, *flags, "-c", code], capture_output=True, text=True, timeout=300, env={**os.environ, **env})
        assert r.returncode == 0 and r.stdout.strip() == "[1, 1]", (flags, env, r.stderr[-1500:])


def test_the_buffers_are_read_only_views_of_the_kernels_state_by_its_field_names():
    from cc_rl._nb.state import FIELDS

    sim = new_sim(2)
    bufs = sim.buffers()
    assert list(bufs) == [name for name, _, _ in FIELDS]
    assert bufs["obs"].base is not None and np.shares_memory(bufs["obs"], sim.obs)  # views, not copies
    with pytest.raises(ValueError, match="read-only"):
        bufs["st"][0, 0] = 1.0
    sim.step(np.full((2, 3), 0.5))
    assert sim.buffers()["t"].tolist() == [1, 1] and np.array_equal(bufs["t"], [1, 1])  # the live state
