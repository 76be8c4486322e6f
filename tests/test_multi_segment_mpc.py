"""The MPC over 3S tendon speeds (cc_rl.multi_segment.mpc): its costs, its search, its one-segment case."""

import numpy as np
import pytest

from cc_rl.config import ArmConfig
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment import mpc as msm
from cc_rl.policies.mpc import MPCConfig, MPCPolicy, reference_plan
from cc_rl.policies.mpc import rollout_costs as compiled_rollout_costs

ARM = ArmConfig()
SMALL = MPCConfig(horizon_steps=16, blocks=4, samples=24, iterations=2, elites=6)


def _random_q(rng, S):
    return rng.uniform(ARM.tendon_min_m + 0.002, ARM.tendon_max_m - 0.002, size=(S, 3))


def _spheres_near(rng, q, H, K=2):
    """K spheres that start near the body of ``q`` and drift (H, K, 3), with radii (K,)."""
    pts = msm.body_points(q, 11, ARM.tendon_distance_m)
    start = pts[rng.integers(len(pts), size=K)] + rng.normal(0, 0.03, size=(K, 3))
    vel = rng.normal(0, 0.002, size=(K, 3))
    return start[None] + np.arange(1, H + 1)[:, None, None] * vel[None], rng.uniform(0.005, 0.02, size=K)


def test_the_clearance_of_a_straight_arm_to_a_sphere_beside_it_is_closed_form():
    q = np.full((2, 3), 0.1)  # straight: both segments along z, 0.2 m in all
    for z0, x0, r in [(0.05, 0.04, 0.01), (0.1, 0.03, 0.005), (0.17, 0.06, 0.02)]:
        clr = msm.polyline_clearance(
            msm.body_points(q, 11, ARM.tendon_distance_m), np.array([[x0, 0.0, z0]]), np.array([r]), np.array([True]), 0.015
        )
        assert clr == pytest.approx(x0 - r - 0.015, abs=1e-12)
    above = msm.polyline_clearance(
        msm.body_points(q, 11, ARM.tendon_distance_m), np.array([[0.0, 0.0, 0.3]]), np.array([0.01]), np.array([True]), 0.0
    )
    assert above == pytest.approx(0.1 - 0.01, abs=1e-12)  # nearest point: the tip


def test_the_clearance_is_the_distance_to_the_densely_sampled_body():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = _random_q(rng, 2)
        pts = msm.body_points(q, 11, ARM.tendon_distance_m)
        c = rng.normal(0, 0.08, size=(3, 3)) + np.array([0, 0, 0.1])
        r, present = rng.uniform(0, 0.02, 3), np.array([True, False, True])
        t = np.linspace(0, 1, 2001)[:, None, None]
        dense = (pts[:-1][None] + t * (pts[1:] - pts[:-1])[None]).reshape(-1, 3)
        brute = min(np.min(np.linalg.norm(dense - c[k], axis=1)) - r[k] for k in (0, 2)) - 0.01
        got = msm.polyline_clearance(pts, c, r, present, 0.01)
        assert brute - 1e-4 <= got <= brute + 1e-12  # the dense samples can only be farther
    none = msm.polyline_clearance(pts, c, r, np.zeros(3, dtype=bool), 0.01)
    assert none == msm.CLEARANCE_NO_OBSTACLE


def _loop_costs(q0, blocks, goal, opath, radius, present, margin, c, arm):
    """The cost written per candidate and per step, every body point by multi_segment.position."""
    H, B = c.horizon_steps, c.blocks
    out = []
    for seq in blocks:
        q, total, e = q0.copy(), 0.0, 0.0
        for h in range(H):
            a = seq[h // (H // B)]
            q = np.clip(q + arm.max_tendon_speed_m_s * arm.dt_s * a, arm.tendon_min_m, arm.tendon_max_m)
            pts = [ms.position(q, 0, 0.0)] + [ms.position(q, j, i / (c.n_body - 1)) for j in range(len(q)) for i in range(1, c.n_body)]
            clr = np.inf
            for k in range(len(radius)):
                if not present[k]:
                    continue
                for p0, p1 in zip(pts[:-1], pts[1:]):
                    t = np.clip(np.dot(opath[h, k] - p0, p1 - p0) / np.dot(p1 - p0, p1 - p0), 0.0, 1.0)
                    clr = min(clr, np.linalg.norm(p0 + t * (p1 - p0) - opath[h, k]) - radius[k] - arm.body_radius_m)
            clr = (clr if np.isfinite(clr) else msm.CLEARANCE_NO_OBSTACLE) - margin
            e = np.linalg.norm(ms.tip_position(q) - goal)
            total += c.goal_weight * e / 0.1 + c.effort_weight * np.mean(a**2)
            if clr < 0:
                total += c.collision_weight * (1 - clr / 0.01)
            elif clr < c.near_distance_m:
                total += c.near_weight * (1 - clr / c.near_distance_m) ** 2
        out.append(total + c.terminal_weight * e / 0.1)
    return np.array(out)


@pytest.mark.parametrize("S", [1, 2, 3])
def test_the_vectorised_costs_are_the_plain_loops(S):
    rng = np.random.default_rng(S)
    c = SMALL
    for _ in range(3):
        q = _random_q(rng, S)
        opath, radius = _spheres_near(rng, q, c.horizon_steps)
        blocks = rng.uniform(-1, 1, size=(5, c.blocks, S, 3))
        goal = ms.tip_position(_random_q(rng, S))
        got = msm.rollout_costs(q, blocks, goal, opath, radius, np.array([True, True]), 0.004, c, ARM)
        want = _loop_costs(q, blocks, goal, opath, radius, [True, True], 0.004, c, ARM)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("S", [1, 2, 3])
def test_the_compiled_costs_are_the_numpy_costs(S):
    rng = np.random.default_rng(10 + S)
    c = MPCConfig()
    touched = []
    for trial in range(8):
        q = np.full((S, 3), ARM.rest_length_m) if trial == 0 else _random_q(rng, S)  # trial 0: straight
        opath, radius = _spheres_near(rng, q, c.horizon_steps, K=3)
        if trial in (0, 4):
            opath = opath + rng.uniform(0.03, 0.1, 3)  # farther away
        present = np.array([trial != 1, trial % 2 == 0, False])  # trial 1: no sphere at all
        blocks = rng.uniform(-1, 1, size=(30, c.blocks, S, 3))
        goal = ms.tip_position(_random_q(rng, S))
        want = msm.rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, ARM)
        got = msm.compiled_rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, ARM)
        np.testing.assert_allclose(got, want, rtol=1e-12)
        free = msm.rollout_costs(q, blocks, goal, opath, radius, np.zeros(3, dtype=bool), 0.004, c, ARM)
        touched += list(want > free)  # the spheres cost this candidate something
    assert any(touched) and not all(touched)
    # closed form: a straight arm standing still beside a sphere whose clearance beyond the margin is
    # 5 mm (the near term, every step) or -3 mm (a collision, every step)
    q, radius = np.full((S, 3), ARM.rest_length_m), np.array([0.01])
    still, goal = np.zeros((1, c.blocks, S, 3)), ms.tip_position(q)
    for clr, per_step in ((0.005, c.near_weight * (1 - 0.005 / c.near_distance_m) ** 2), (-0.003, c.collision_weight * 1.3)):
        opath = np.tile([radius[0] + ARM.body_radius_m + 0.004 + clr, 0.0, 0.05], (c.horizon_steps, 1, 1))
        costs = [
            f(q, still, goal, opath, radius, np.array([p]), 0.004, c, ARM)[0]
            for f in (msm.compiled_rollout_costs, msm.rollout_costs)
            for p in (True, False)
        ]
        assert costs[0] - costs[1] == pytest.approx(c.horizon_steps * per_step, rel=1e-9)
        assert costs[0] == pytest.approx(costs[2], rel=1e-12) and costs[1] == pytest.approx(costs[3], rel=1e-12)


@pytest.mark.parametrize("S", [2, 3])
def test_asking_for_the_elites_only_gives_the_elites_their_costs_and_their_order(S):
    rng = np.random.default_rng(30 + S)
    c = MPCConfig()
    stopped = 0
    for trial in range(6):
        q = _random_q(rng, S)
        opath, radius = _spheres_near(rng, q, c.horizon_steps, K=3)
        present = np.array([True, trial % 2 == 0, trial % 3 == 0])
        blocks = rng.uniform(-1, 1, size=(60, c.blocks, S, 3))
        goal = ms.tip_position(_random_q(rng, S))
        full = msm.compiled_rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, ARM)
        some = msm.compiled_rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, ARM, keep=c.elites)
        best_full, best_some = np.argsort(full, kind="stable")[: c.elites], np.argsort(some, kind="stable")[: c.elites]
        np.testing.assert_array_equal(best_some, best_full)
        np.testing.assert_array_equal(some[best_some], full[best_full])
        assert np.all(some <= full)  # a stopped rollout reports its running sum, a lower bound
        stopped += int(np.sum(some < full))
    assert stopped > 0  # the pruning happened


def test_two_segment_plans_with_the_compiled_costs_are_the_numpy_plans():
    rng = np.random.default_rng(4)
    for _ in range(3):
        q = _random_q(rng, 2)
        opath, radius = _spheres_near(rng, q, SMALL.horizon_steps)
        goal, present, field = ms.tip_position(_random_q(rng, 2)), np.array([True, True]), rng.uniform(-1, 1, size=(2, 3))
        args = (q, goal, opath, radius, present, 0.004, field, None)
        fast = msm.plan(*args, np.random.default_rng(1), SMALL, ARM)
        ref = msm.plan(*args, np.random.default_rng(1), SMALL, ARM, reference=True)
        np.testing.assert_array_equal(fast, ref)


def _one_segment_case(rng, c):
    """An arm, two spheres near it and a goal: ``(q (1, 3), opath, radius, goal)``."""
    q = _random_q(rng, 1)
    opath, radius = _spheres_near(rng, q, c.horizon_steps)
    return q, opath, radius, ms.tip_position(_random_q(rng, 1))


def test_one_segment_costs_are_the_compiled_mpcs():
    rng = np.random.default_rng(7)
    c = MPCConfig()
    policy = MPCPolicy(c, ARM, max_obstacles=2)
    for _ in range(10):
        q, opath, radius, goal = _one_segment_case(rng, c)
        present = np.array([True, rng.random() < 0.5])
        blocks = rng.uniform(-1, 1, size=(40, c.blocks, 1, 3))
        want = np.empty(len(blocks))
        rp = policy._row_params(ARM.tendon_distance_m, 1.0, 0.004)
        compiled_rollout_costs(q[0], np.ascontiguousarray(blocks[:, :, 0]), goal, opath, radius, present, rp, want)
        got = msm.rollout_costs(q, blocks, goal, opath, radius, present, 0.004, c, ARM)
        np.testing.assert_allclose(got, want, rtol=1e-10)


def test_one_segment_plans_are_the_mpcs_plans():
    rng = np.random.default_rng(11)
    c = MPCConfig()
    policy = MPCPolicy(c, ARM, max_obstacles=2)
    for _ in range(4):
        q, opath, radius, goal = _one_segment_case(rng, c)
        present = np.array([True, True])
        field = rng.uniform(-1, 1, size=3)
        warm = rng.uniform(-1, 1, size=(c.blocks, 3)) if rng.random() < 0.5 else None
        want = reference_plan(
            policy, q[0], goal, opath, radius, present, ARM.tendon_distance_m, 1.0, 0.004, field, warm, np.random.default_rng(5)
        )
        got = msm.plan(
            q, goal, opath, radius, present, 0.004, field[None], None if warm is None else warm[:, None], np.random.default_rng(5), c, ARM
        )
        np.testing.assert_allclose(got[:, 0], want, atol=1e-9)


def test_the_search_keeps_the_best_sequence_it_costed():
    rng = np.random.default_rng(2)
    q = _random_q(rng, 2)
    opath, radius = _spheres_near(rng, q, SMALL.horizon_steps)
    goal, present = ms.tip_position(_random_q(rng, 2)), np.array([True, True])
    field = rng.uniform(-1, 1, size=(2, 3))
    best = msm.plan(q, goal, opath, radius, present, 0.004, field, None, np.random.default_rng(0), SMALL, ARM)
    assert best.shape == (SMALL.blocks, 2, 3) and np.all(np.abs(best) <= 1)
    fixed = np.stack([np.broadcast_to(field, best.shape), np.zeros(best.shape), *msm.directions(2, SMALL.blocks)])
    costs = msm.rollout_costs(q, np.concatenate([best[None], fixed]), goal, opath, radius, present, 0.004, SMALL, ARM)
    assert costs[0] <= costs[1:].min()
    again = msm.plan(q, goal, opath, radius, present, 0.004, field, None, np.random.default_rng(0), SMALL, ARM)
    np.testing.assert_array_equal(best, again)  # the sampler alone decides


def test_two_segments_bend_away_from_a_sphere_that_would_hit_the_joint():
    """A straight two-segment arm, a sphere coming at its joint (z = 0.1 m) from the side at 4 cm/s:
    standing still collides within the 2 s horizon; the plan's rollout stays clear of it."""
    c, q = MPCConfig(), np.full((2, 3), ARM.rest_length_m)
    H = c.horizon_steps
    t = np.arange(1, H + 1) * ARM.dt_s
    opath = (np.array([0.09, 0.0, 0.1]) + t[:, None] * np.array([-0.04, 0.0, 0.0]))[:, None, :]
    radius, present = np.array([0.01]), np.array([True])
    goal = ms.tip_position(q)
    best = msm.plan(q, goal, opath, radius, present, 0.004, np.zeros((2, 3)), None, np.random.default_rng(0), c, ARM)

    def min_clearance(seq):
        qq, worst = q.copy(), np.inf
        for h in range(H):
            qq = np.clip(qq + ARM.max_tendon_speed_m_s * ARM.dt_s * seq[h // (H // c.blocks)], ARM.tendon_min_m, ARM.tendon_max_m)
            worst = min(
                worst,
                msm.polyline_clearance(msm.body_points(qq, c.n_body, ARM.tendon_distance_m), opath[h], radius, present, ARM.body_radius_m),
            )
        return worst

    assert min_clearance(np.zeros_like(best)) < 0
    assert min_clearance(best) > 0


def test_the_full_speed_candidates_per_segment_and_together():
    assert msm.directions(1, 8).shape == (26, 8, 1, 3)
    d2 = msm.directions(2, 4)
    assert d2.shape == (26 * 2 + 26, 4, 2, 3)
    assert len({tuple(x.ravel()) for x in d2[:, 0]}) == len(d2)  # no candidate twice
    assert np.all(np.abs(d2).max(axis=(1, 2, 3)) == 1)


@pytest.mark.parametrize(
    "q, blocks, message",
    [
        (np.full((4, 3), 0.1), np.zeros((1, 4, 4, 3)), "1 to 3 segments"),
        (np.full((2, 3), np.nan), np.zeros((1, 4, 2, 3)), "non-finite"),
        (np.full((2, 2), 0.1), np.zeros((1, 4, 2, 3)), "shape"),
        (np.full((2, 3), 0.1), np.zeros((1, 4, 3)), "blocks must have shape"),
    ],
)
def test_bad_input_is_one_line(q, blocks, message):
    opath = np.zeros((SMALL.horizon_steps, 1, 3))
    for costs in (msm.rollout_costs, msm.compiled_rollout_costs):
        with pytest.raises(ValueError, match=message):
            costs(q, blocks, np.zeros(3), opath, np.array([0.01]), np.array([True]), 0.0, SMALL, ARM)
    with pytest.raises(ValueError, match="opath must have shape"):
        msm.compiled_rollout_costs(
            np.full((2, 3), 0.1), np.zeros((1, 4, 2, 3)), np.zeros(3), opath[:3], np.array([0.01]), np.array([True]), 0.0, SMALL, ARM
        )
    args = (np.full((2, 3), 0.1), np.zeros((1, 4, 2, 3)), np.zeros(3), opath, np.array([0.01]), np.array([True]), 0.0, SMALL, ARM)
    for keep in (-1, True, 2.5):
        with pytest.raises(ValueError, match="keep must be an int >= 0"):
            msm.compiled_rollout_costs(*args, keep=keep)
