"""Kinematics of an arm of S constant-curvature segments (cc_rl.multi_segment.kinematics), against independent
references: a product of matrix exponentials of each segment's twist, central finite differences, and
the one-segment module itself for S = 1 (bit for bit)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from cc_rl.multi_segment import kinematics as ms
from cc_rl.reference import kinematics as kin

D = kin.TENDON_DISTANCE_M
XIS = (0.0, 0.3, 0.75, 1.0)


def _twist_exp(q_j: np.ndarray, xi: float, d: float) -> np.ndarray:
    """Segment pose at ``xi`` as ``expm(xi s X)``: the arc moves along its z axis and turns with
    angular velocity ``(-v, u, 0)`` per unit arc length, ``(u, v)`` the bending vector of the tendons."""
    l1, l2, l3 = q_j
    lp = l1 + l2 + l3
    u, v = np.sqrt(3.0) * (l2 - l3) / (d * lp), (l2 + l3 - 2.0 * l1) / (d * lp)
    wx, wy, wz = -v, u, 0.0
    X = np.zeros((4, 4))
    X[:3, :3] = [[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]
    X[2, 3] = 1.0
    return expm(xi * (lp / 3.0) * X)


def _poe(q: np.ndarray, segment: int, xi: float, d) -> np.ndarray:
    dd = np.broadcast_to(np.asarray(d, dtype=float), (q.shape[0],))
    T = np.eye(4)
    for i in range(segment):
        T = T @ _twist_exp(q[i], 1.0, dd[i])
    return T @ _twist_exp(q[segment], xi, dd[segment])


def _arms(rng: np.random.Generator, S: int):
    """Bent arms and arms with straight segments (l1 = l2 = l3), where the paper's parametrisation is singular."""
    bent = rng.uniform(0.17, 0.23, (S, 3))
    straight = bent.copy()
    straight[::2] = straight[::2, :1]  # every other segment straight
    return [bent, straight, np.full((S, 3), 0.2)]


@pytest.mark.parametrize("S", [1, 2, 3])
def test_poses_and_points_equal_a_product_of_exponentials_of_the_segments_twists(S):
    rng = np.random.default_rng(S)
    for q in _arms(rng, S):
        for j in range(S):
            for xi in XIS:
                ref = _poe(q, j, xi, D)
                np.testing.assert_allclose(ms.transform(q, j, xi), ref, atol=1e-14)
                np.testing.assert_allclose(ms.position(q, j, xi), ref[:3, 3], atol=1e-14)
    np.testing.assert_allclose(ms.tip_position(q), _poe(q, S - 1, 1.0, D)[:3, 3], atol=1e-14)


def test_each_segment_can_have_its_own_tendon_distance():
    q, d = np.random.default_rng(7).uniform(0.17, 0.23, (3, 3)), [0.0134, 0.010, 0.008]
    for j in range(3):
        np.testing.assert_allclose(ms.position(q, j, 0.6, d), _poe(q, j, 0.6, d)[:3, 3], atol=1e-14)
        h = 1e-7
        fd = np.stack(
            [(ms.position(q + e.reshape(3, 3), j, 0.6, d) - ms.position(q - e.reshape(3, 3), j, 0.6, d)) / (2 * h) for e in h * np.eye(9)],
            -1,
        )
        np.testing.assert_allclose(ms.jacobian(q, j, 0.6, d), fd, atol=1e-7)


@pytest.mark.parametrize("S", [1, 2, 3])
def test_the_jacobian_against_all_3S_tendons_is_the_central_difference_also_with_straight_segments(S):
    rng, h = np.random.default_rng(10 + S), 1e-7
    for q in _arms(rng, S):
        for j in range(S):
            for xi in XIS:
                J = ms.jacobian(q, j, xi)
                assert J.shape == (3, 3 * S) and np.all(np.isfinite(J))
                fd = np.stack(
                    [
                        (ms.position(q + e.reshape(S, 3), j, xi) - ms.position(q - e.reshape(S, 3), j, xi)) / (2 * h)
                        for e in h * np.eye(3 * S)
                    ],
                    -1,
                )
                np.testing.assert_allclose(J, fd, atol=2e-7)  # entries of order 1; the difference's error ~1e-9
                assert np.all(J[:, 3 * (j + 1) :] == 0.0)  # a point does not move with the segments after it


def test_the_pose_derivative_of_one_segment_is_the_central_difference_and_its_translation_is_the_jacobian():
    rng, h = np.random.default_rng(3), 1e-7
    for q in (rng.uniform(0.17, 0.23, 3), np.full(3, 0.2), np.array([0.2, 0.2, 0.2 + 1e-7])):
        for xi in XIS:
            dT = kin.transform_jacobian(q, xi)
            fd = np.stack([(kin.transform(q + e, xi) - kin.transform(q - e, xi)) / (2 * h) for e in h * np.eye(3)], -1)
            assert dT.shape == (4, 4, 3) and np.all(np.isfinite(dT))
            np.testing.assert_allclose(dT, fd, atol=1e-7)
            np.testing.assert_allclose(dT[:3, 3, :], kin.jacobian(q, xi), atol=1e-15)
            assert np.all(dT[3] == 0.0)


def test_one_segment_is_todays_arm_bit_for_bit():
    rng = np.random.default_rng(0)
    q = rng.uniform(0.17, 0.23, (6, 3))
    q[0] = 0.2  # straight
    xi = np.linspace(0.0, 1.0, 11)
    one = q[:, None, None, :]  # (6, 1, S=1, 3): six arms, broadcast over the 11 points
    assert np.array_equal(ms.position(one, 0, xi), kin.position(q[:, None, :], xi))
    assert np.array_equal(ms.transform(one, 0, xi), kin.transform(q[:, None, :], xi))
    assert np.array_equal(ms.jacobian(one, 0, xi), kin.jacobian(q[:, None, :], xi))
    assert np.array_equal(ms.tip_position(q[:, None, :]), kin.position(q, 1.0))


def test_batches_broadcast_like_the_one_segment_module():
    rng = np.random.default_rng(5)
    q, xi = rng.uniform(0.17, 0.23, (4, 2, 3)), np.array([0.0, 0.5, 1.0])
    P, J = ms.position(q[:, None], 1, xi), ms.jacobian(q[:, None], 1, xi)
    assert P.shape == (4, 3, 3) and J.shape == (4, 3, 3, 6)
    for n in range(4):
        for m in range(3):
            np.testing.assert_array_equal(P[n, m], ms.position(q[n], 1, xi[m]))
            np.testing.assert_allclose(J[n, m], ms.jacobian(q[n], 1, xi[m]), atol=1e-15)


def test_the_body_is_continuous_across_segment_joints():
    q = np.random.default_rng(9).uniform(0.17, 0.23, (3, 3))
    for j in range(2):
        np.testing.assert_allclose(ms.transform(q, j, 1.0), ms.transform(q, j + 1, 0.0), atol=1e-15)
    np.testing.assert_array_equal(ms.base_transforms(q)[:, :3, 3][0], np.zeros(3))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: ms.position(np.full(3, 0.2), 0), r"shape \(\.\.\., S, 3\)"),
        (lambda: ms.position(np.full((2, 4), 0.2), 0), r"shape \(\.\.\., S, 3\)"),
        (lambda: ms.position(np.full((2, 3), 0.2), 2), r"segment must be an int in \[0, 1\]"),
        (lambda: ms.jacobian(np.full((2, 3), 0.2), -1), "segment must be an int"),
        (lambda: ms.position(np.full((2, 3), 0.2), True), "segment must be an int"),
        (lambda: ms.position(np.array([[0.2, 0.2, 0.2], [0.2, np.nan, 0.2]]), 0), "non-finite"),
        (lambda: ms.position(np.array([[0.2, 0.2, 0.2], [0.2, -0.1, 0.2]]), 0), "positive tendon lengths"),
        (lambda: ms.position(np.full((2, 3), 0.2), 1, d=[0.01, 0.01, 0.01]), "one per segment"),
        (lambda: ms.position(np.full((2, 3), 0.2), 1, d=[0.01, 0.0]), "finite and > 0"),
        (lambda: ms.position(np.full((2, 3), 0.2), 1, xi=1.5), r"xi must lie in \[0, 1\]"),
    ],
)
def test_bad_input_is_a_value_error_naming_the_problem(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# --------------------------------------------------------------------------------------------------
# The estimator: an EKF over the 3S tendon lengths with a tracker at segment ends


def _simulate(f, x, rng, steps, umax, q_m2, r_m2):
    """The true arm (process noise of the filter's own Q), readings at the filter's trackers; returns the final true state."""
    for _ in range(steps):
        u = rng.uniform(-umax, umax, x.shape)
        x = x + f.dt_s * u + rng.normal(0.0, np.sqrt(q_m2), x.shape)
        f.predict(u)
        f.update([ms.position(x, j, 1.0) + rng.normal(0.0, np.sqrt(r_m2), 3) for j in f.trackers])
    return x


def test_the_ekf_is_filterpys_on_two_segments_also_when_a_tracker_misses_a_reading():
    from filterpy.kalman import ExtendedKalmanFilter

    from cc_rl.config import EKFConfig
    from cc_rl.multi_segment.ekf import MultiSegmentEKF, measurement, measurement_jacobian

    rng, cfg, r = np.random.default_rng(4), EKFConfig(p0_m2=1e-5, q_m2=1e-9, r_m2=1e-6), np.array([4e-6, 1e-6])
    x = rng.uniform(0.18, 0.22, (2, 3))
    mine = MultiSegmentEKF(x + 0.002, trackers=(0, 1), ekf=cfg, dt_s=0.05, tracker_r_m2=r)
    ref = ExtendedKalmanFilter(dim_x=6, dim_z=6, dim_u=6)
    ref.x, ref.F, ref.B = (x + 0.002).reshape(6, 1), np.eye(6), 0.05 * np.eye(6)
    ref.P, ref.Q = cfg.p0_m2 * np.eye(6), cfg.q_m2 * np.eye(6)
    for t in range(40):
        u = rng.uniform(-0.01, 0.01, (2, 3))
        x = x + 0.05 * u
        mine.predict(u)
        ref.predict(u=u.reshape(6, 1))
        ys = [ms.position(x, j, 1.0) + rng.normal(0.0, np.sqrt(r[k]), 3) for k, j in enumerate((0, 1))]
        seen = [k for k in (0, 1) if not (t % 7 == 3 and k == 0) and t % 11 != 5]  # tracker 0 drops some, both drop others
        mine.update([ys[k] if k in seen else None for k in (0, 1)])
        if seen:
            tracked = [(0, 1)[k] for k in seen]
            ref.update(
                np.concatenate([ys[k] for k in seen]).reshape(-1, 1),
                lambda s, tr=tracked: measurement_jacobian(s.reshape(2, 3), tr),
                lambda s, tr=tracked: measurement(s.reshape(2, 3), tr).reshape(-1, 1),
                R=np.diag(np.repeat(r[seen], 3)),
            )
        np.testing.assert_allclose(mine.x.reshape(6), ref.x.reshape(6), rtol=0, atol=1e-13)
        np.testing.assert_allclose(mine.P, ref.P, rtol=1e-9, atol=1e-20)


def test_observability_is_full_with_a_tracker_per_segment_end_and_never_with_fewer():
    from cc_rl.multi_segment.ekf import observability_rank

    rng = np.random.default_rng(8)
    for S in (1, 2, 3):
        for q in _arms(rng, S):
            assert observability_rank(q) == 3 * S  # the straight arm included (Proposition 1 is the parametrisation's)
            for m in range(1, S):  # trackers at fewer segment ends than S: rank 3m < 3S at every configuration
                assert observability_rank(q, trackers=tuple(range(S - m, S))) == 3 * m


def test_a_filter_continued_from_its_state_with_p0_updates_as_the_original():
    from cc_rl.multi_segment.ekf import MultiSegmentEKF

    rng = np.random.default_rng(4)
    box = (0.15, 0.25)
    f = MultiSegmentEKF(rng.uniform(0.18, 0.22, (2, 3)), compiled=True, bounds=box)
    f.predict(rng.normal(0.0, 0.005, (2, 3)))
    f.update([rng.normal(0.0, 0.1, 3), None])
    g = MultiSegmentEKF(f.x, compiled=True, bounds=box, P0=f.P)
    np.testing.assert_array_equal(g.P, f.P)
    for h in (f, g):
        h.update([np.array([0.01, 0.0, 0.2]), np.array([0.02, 0.01, 0.38])])
    np.testing.assert_array_equal(g.x, f.x)
    np.testing.assert_array_equal(g.P, f.P)
    for bad in (np.eye(5), np.full((6, 6), np.nan), np.triu(np.ones((6, 6)))):
        with pytest.raises(ValueError, match="P0 must be a finite symmetric covariance of shape \\(6, 6\\)"):
            MultiSegmentEKF(f.x, P0=bad)


@pytest.mark.slow
def test_with_a_tracker_at_every_segment_end_the_ekf_is_consistent_by_nees():
    from scipy.stats import chi2

    from cc_rl.config import EKFConfig
    from cc_rl.multi_segment.ekf import MultiSegmentEKF

    cfg, runs, rng = EKFConfig(p0_m2=1e-6, q_m2=1e-10, r_m2=1e-6), 30, np.random.default_rng(11)
    nees = []
    for _ in range(runs):
        x = rng.uniform(0.18, 0.22, (2, 3))
        f = MultiSegmentEKF(x + rng.normal(0.0, np.sqrt(cfg.p0_m2), (2, 3)), trackers=(0, 1), ekf=cfg)
        x = _simulate(f, x, rng, 100, 0.01, cfg.q_m2, cfg.r_m2)
        e = (x - f.x).reshape(6)
        nees.append(e @ np.linalg.solve(f.P, e))
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs  # the mean of `runs` independent chi2(6)
    assert lo < np.mean(nees) < hi, (np.mean(nees), lo, hi)


@pytest.mark.slow
def test_with_the_tip_tracked_only_the_middle_is_known_only_through_motion():
    """Two segments, one tracker at the tip: at rest three directions of the state gain no information
    (the covariance keeps its prior there: the linearised rank is 3 of 6); moving the arm turns the
    unobserved directions, and the nonlinear measurement then shrinks them too."""
    from cc_rl.config import EKFConfig
    from cc_rl.multi_segment.ekf import MultiSegmentEKF

    cfg = EKFConfig(p0_m2=1e-6, q_m2=1e-10, r_m2=1e-6)
    spread = {}
    for umax in (0.0, 0.02):
        rng, eig = np.random.default_rng(12), []
        for _ in range(6):
            x = rng.uniform(0.18, 0.22, (2, 3))
            f = MultiSegmentEKF(x + rng.normal(0.0, 1e-3, (2, 3)), trackers=(1,), ekf=cfg)
            _simulate(f, x, rng, 200, umax, cfg.q_m2, cfg.r_m2)
            eig.append(np.sort(np.linalg.eigvalsh(f.P)) / cfg.p0_m2)
        spread[umax] = np.median(eig, axis=0)
    assert np.all(spread[0.0][:3] < 0.02) and np.all(spread[0.0][3:] > 0.99)  # three directions learnt, three not at all
    assert spread[0.02][3] < 0.5 * spread[0.0][3] and spread[0.02][3:].sum() < 0.8 * spread[0.0][3:].sum()


# --------------------------------------------------------------------------------------------------
# The whole-body potential field on S segments


def _field_inputs(rng, n, S):
    q = rng.uniform(0.18, 0.22, (n, S, 3))
    goal = ms.tip_position(q) + rng.normal(0.0, 0.03, (n, 3))
    obs = ms.position(q[:, None], 0, rng.uniform(0.3, 1.0, n)[:, None])[:, 0, None, :] + rng.normal(0.0, 0.02, (n, 2, 3))
    return q, goal, obs, rng.random((n, 2)) < 0.8


def test_the_field_on_one_segment_is_the_one_segment_planner_bit_for_bit():
    from cc_rl.config import PlannerConfig
    from cc_rl.multi_segment.planner import planner_action
    from cc_rl.reference.planner import planner_action as one_segment

    q, goal, obs, present = _field_inputs(np.random.default_rng(20), 300, 1)
    for planner in (PlannerConfig(), PlannerConfig(repulsion_gain=2e-6), PlannerConfig(repulsion_gain=2e-6, whole_body=False)):
        assert np.array_equal(planner_action(q, goal, obs, present, planner)[:, 0], one_segment(q[:, 0], goal, obs, present, planner))


def test_psps_run_along_every_segment_from_the_tip_down():
    from cc_rl.config import PlannerConfig
    from cc_rl.multi_segment.planner import psp_points

    assert psp_points(2, PlannerConfig(n_psp=3)) == [(1, 1.0), (1, 2 / 3), (1, 1 / 3), (0, 1.0), (0, 2 / 3), (0, 1 / 3)]
    assert psp_points(3, PlannerConfig(whole_body=False)) == [(2, 1.0)]


def test_on_two_segments_the_tip_moves_with_the_attraction_by_the_smallest_tendon_speeds():
    from cc_rl.config import ArmConfig, PlannerConfig
    from cc_rl.multi_segment.planner import planner_action

    rng, planner = np.random.default_rng(21), PlannerConfig(damping=0.0, attraction_gain_1_s=0.05)
    q, goal, obs, _ = _field_inputs(rng, 50, 2)
    u = planner_action(q, goal, obs, np.zeros((50, 2), bool), planner, ArmConfig(max_tendon_speed_m_s=10.0))  # no saturation
    J = ms.jacobian(q, 1, 1.0)  # (50, 3, 6)
    v_att = -planner.attraction_gain_1_s * (ms.tip_position(q) - goal)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, u.reshape(50, 6)), v_att, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        u.reshape(50, 6), np.einsum("nij,ni->nj", J, np.linalg.solve(J @ J.transpose(0, 2, 1), v_att[..., None])[..., 0]), atol=1e-14
    )


def test_on_two_segments_a_sphere_near_the_first_segment_pushes_its_nearest_psp_away_through_all_six_tendons():
    from cc_rl.config import ArmConfig, PlannerConfig
    from cc_rl.multi_segment.planner import planner_action

    q = np.array([[0.19, 0.205, 0.21], [0.2, 0.195, 0.2]])
    p_mid = ms.position(q, 0, 2 / 3)
    sphere = p_mid + np.array([0.01, 0.0, 0.0])
    planner = PlannerConfig(damping=0.0, repulsion_gain=1e-7)  # the goal at the tip: no attraction, repulsion alone
    u = planner_action(q, ms.tip_position(q), sphere[None], np.array([True]), planner, ArmConfig(max_tendon_speed_m_s=10.0)).reshape(6)
    J = ms.jacobian(q, 0, 2 / 3)
    away = (p_mid - sphere) / np.linalg.norm(p_mid - sphere)
    v = J @ u
    np.testing.assert_allclose(v / np.linalg.norm(v), away, atol=1e-12)  # the PSP moves straight away from the centre
    assert np.all(
        u.reshape(2, 3)[1] == 0.0
    )  # a point on segment 0 moves with segment 0's tendons only: the minimum norm leaves the rest still


def test_the_field_saturates_all_tendons_together_and_refuses_bad_input():
    from cc_rl.config import PlannerConfig
    from cc_rl.multi_segment.planner import planner_action

    q, goal, obs, present = _field_inputs(np.random.default_rng(22), 40, 3)
    far = goal + 1.0  # a far goal: every command saturates
    u = planner_action(q, far, obs, present, PlannerConfig())
    assert u.shape == (40, 3, 3) and np.allclose(np.abs(u).reshape(40, 9).max(axis=1), 0.02)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., S, 3\)"):
        planner_action(q[:, 0, :1], goal, obs, present)
    with pytest.raises(ValueError, match="obstacle_present"):
        planner_action(q, goal, obs, present.astype(int))
    with pytest.raises(ValueError, match="goal contains non-finite"):
        planner_action(q, np.full((40, 3), np.nan), obs, present)
