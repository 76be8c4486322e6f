"""Obstacle paths against closed forms and an independent event-driven simulation."""

import numpy as np
import pytest

from cc_rl.config import ArmConfig
from cc_rl.reference.obstacles import BouncePath, LinearPath, WaypointPath, path_from_dict, polyline_distance, trajectory

DT = ArmConfig().dt_s


def test_linear_closed_form():
    p0, v = np.array([0.1, -0.02, 0.05]), np.array([-0.04, 0.0, 0.001])
    pos, vel = trajectory(LinearPath(p0, v), 0.005, 200, DT)
    assert pos.shape == (201, 3) and vel.shape == (201, 3)
    k = np.arange(201)[:, None]
    np.testing.assert_allclose(pos, p0 + k * DT * v, atol=1e-15)
    np.testing.assert_allclose(vel, np.tile(v, (201, 1)))
    np.testing.assert_allclose(np.diff(pos, axis=0) / DT, vel[:-1], atol=1e-12)


def _event_bounce(p0, v, lo, hi, T, dt, sub=200):
    """Independent check: explicit Euler sub-steps, flipping a velocity component at a wall."""
    p, v = p0.astype(float).copy(), v.astype(float).copy()
    out = [p.copy()]
    h = dt / sub
    for _ in range(T):
        for _ in range(sub):
            p = p + h * v
            for ax in range(3):
                if p[ax] > hi[ax]:
                    p[ax] = 2 * hi[ax] - p[ax]
                    v[ax] = -v[ax]
                elif p[ax] < lo[ax]:
                    p[ax] = 2 * lo[ax] - p[ax]
                    v[ax] = -v[ax]
        out.append(p.copy())
    return np.array(out)


def test_bounce_inside_shrunk_box_speed_and_reflection():
    r = 0.005
    bmin, bmax = np.array([-0.1, -0.08, 0.0]), np.array([0.1, 0.08, 0.15])
    p0, v = np.array([0.03, -0.01, 0.07]), np.array([0.07, -0.05, 0.03])
    T = 400
    pos, vel = trajectory(BouncePath(p0, v, bmin, bmax), r, T, DT)
    lo, hi = bmin + r, bmax - r
    assert np.all(pos >= lo - 1e-12) and np.all(pos <= hi + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), np.linalg.norm(v), rtol=1e-12)
    # Reflection law: each component keeps its magnitude, only the normal one flips at a wall.
    np.testing.assert_allclose(np.abs(vel), np.tile(np.abs(v), (T + 1, 1)))
    flips = np.sign(vel[1:]) != np.sign(vel[:-1])
    assert flips.sum() >= 5  # the test actually exercises reflections
    ref = _event_bounce(p0, v, lo, hi, T, DT)
    np.testing.assert_allclose(pos, ref, atol=1e-9)
    # Away from reflections the velocity is the finite difference of the positions.
    fd = np.diff(pos, axis=0) / DT
    clean = ~flips  # per axis: no reflection inside the step
    np.testing.assert_allclose(fd[clean], vel[:-1][clean], atol=1e-9)


def test_bounce_rejects_start_outside_shrunk_box():
    with pytest.raises(ValueError, match="shrunk"):
        trajectory(BouncePath([0.098, 0, 0.05], [0.01, 0, 0], [-0.1, -0.1, 0], [0.1, 0.1, 0.2]), 0.005, 10, DT)


@pytest.mark.parametrize("loop", [False, True])
def test_waypoints_timing(loop):
    # Segment lengths 0.04, 0.03, (closing 0.05) at 0.04 m/s -> 1.0 s, 0.75 s, 1.25 s = 40, 30, 50 steps.
    W = np.array([[0.0, 0.0, 0.05], [0.04, 0.0, 0.05], [0.04, 0.03, 0.05]])
    pos, vel = trajectory(WaypointPath(W, 0.04, loop=loop), 0.005, 200, DT)
    np.testing.assert_allclose(pos[0], W[0], atol=1e-12)
    np.testing.assert_allclose(pos[40], W[1], atol=1e-12)
    np.testing.assert_allclose(pos[70], W[2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(W, axis=0), axis=1), [0.04, 0.03])
    if loop:
        np.testing.assert_allclose(pos[120], W[0], atol=1e-12)
        np.testing.assert_allclose(pos[160], W[1], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(vel, axis=1), 0.04)
    else:
        np.testing.assert_allclose(pos[70:], np.tile(W[2], (131, 1)), atol=1e-12)
        np.testing.assert_allclose(vel[70:], 0.0)
        np.testing.assert_allclose(np.linalg.norm(vel[:70], axis=1), 0.04)
    corners = {40, 70, 120, 160, 190} if loop else {40, 70}
    fd = np.diff(pos, axis=0) / DT
    ok = np.array([k not in corners and (k + 1) not in corners for k in range(200)])
    # Steps straddling a corner are excluded; elsewhere forward differences equal the velocity.
    np.testing.assert_allclose(fd[ok], vel[:-1][ok], atol=1e-9)


def test_path_from_dict_and_errors():
    p = path_from_dict({"type": "linear", "start_m": [0, 0, 0.05], "velocity_m_s": [0.04, 0, 0]})
    assert isinstance(p, LinearPath)
    with pytest.raises(ValueError, match="linear"):
        path_from_dict({"type": "spiral"})
    with pytest.raises(ValueError, match="speed"):
        path_from_dict({"type": "linear", "start_m": [0, 0, 0], "speed": 1})
    with pytest.raises(ValueError, match="start_m"):
        LinearPath([0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="duplicate"):
        WaypointPath([[0, 0, 0], [0, 0, 0]], 0.1)


def test_polyline_distance_against_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(4, 6, 3)) * 0.02
    c = rng.normal(size=(7, 3)) * 0.03
    d = polyline_distance(pts, c)
    # Independent check: dense sampling of every segment.
    s = np.linspace(0, 1, 20001)
    dense = (pts[:, :-1, None] + s[None, None, :, None] * (pts[:, 1:] - pts[:, :-1])[:, :, None]).reshape(4, -1, 3)
    brute = np.linalg.norm(dense[:, :, None] - c[None, None], axis=-1).min(axis=1)
    np.testing.assert_allclose(d, brute, atol=1e-6)
    assert np.all(d <= brute + 1e-15)


def test_first_clear_polyline_matches_the_numpy_reference():
    """The compiled early-exit search picks exactly the first polyline the dense reference clears."""
    from cc_rl.reference.obstacles import first_clear_polyline

    rng = np.random.default_rng(7)
    for _trial in range(200):
        C, M, N = rng.integers(1, 12), rng.integers(2, 9), rng.integers(1, 15)
        points = np.cumsum(rng.normal(0, 0.01, (C, M, 3)), axis=1)
        centres = rng.normal(0, 0.03, (N, 3))
        thresholds = rng.uniform(0.0, 0.04, N)
        ok = (polyline_distance(points, centres) >= thresholds).all(axis=1)
        expected = int(np.flatnonzero(ok)[0]) if ok.any() else -1
        assert first_clear_polyline(points, centres, thresholds) == expected


def test_first_clear_polyline_rejects_bad_shapes():
    from cc_rl.reference.obstacles import first_clear_polyline

    with pytest.raises(ValueError, match="thresholds"):
        first_clear_polyline(np.zeros((2, 3, 3)), np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="points"):
        first_clear_polyline(np.zeros((2, 1, 3)), np.zeros((4, 3)), np.zeros(4))
