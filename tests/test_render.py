"""Renderer: shape/dtype, responds to the arm and the obstacles, headless-safe human viewer."""

import warnings

import numpy as np
import pytest

from cc_rl.config import ArmConfig
from cc_rl.envs.render import HumanViewer, Renderer, render_frame
from cc_rl.reference import kinematics

ARM = ArmConfig()
Q_BENT = kinematics.config_to_tendons(7.0, 0.0, 0.1)
Q_OTHER = kinematics.config_to_tendons(7.0, np.pi, 0.1)
NO_OBS = (np.zeros((1, 3)), np.zeros(1), np.zeros(1, dtype=bool))
GOAL = np.array([0.0, 0.03, 0.09])


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(ARM, 320, 240)
    yield r
    r.close()


def test_shape_dtype():
    f = render_frame(Q_BENT, Q_BENT + 0.002, kinematics.position(Q_BENT, np.array([1, 2 / 3, 1 / 3])), *NO_OBS, GOAL, ARM, 200, 160)
    assert f.shape == (160, 200, 3) and f.dtype == np.uint8


def test_frame_changes_when_arm_moves(renderer):
    a = renderer.render(Q_BENT, None, None, *NO_OBS, GOAL)
    b = renderer.render(Q_OTHER, None, None, *NO_OBS, GOAL)
    a2 = renderer.render(Q_BENT, None, None, *NO_OBS, GOAL)
    assert np.array_equal(a, a2)  # reuse of the figure is stateless
    assert np.mean(np.any(a != b, axis=-1)) > 0.002


def test_obstacle_pixels_appear(renderer):
    # Large obstacle far from the arm, in both views: dark grey pixels appear where it is drawn.
    pos = np.array([[-0.08, 0.08, 0.10]])
    base = renderer.render(Q_BENT, None, None, *NO_OBS, GOAL)
    with_obs = renderer.render(Q_BENT, None, None, pos, np.array([0.01]), np.array([True]), GOAL)
    hidden = renderer.render(Q_BENT, None, None, pos, np.array([0.01]), np.array([False]), GOAL)
    assert np.array_equal(base, hidden)  # absent slots are not drawn
    diff = np.any(base != with_obs, axis=-1)
    assert diff.sum() > 50
    # Changed pixels are dark (obstacle colour #333333 blended on white at alpha 0.85).
    assert np.median(with_obs[diff].astype(float)) < 120
    # ...and lie in the left half (side view, x=-0.08) and the right half (top view).
    cols = np.where(diff.any(axis=0))[0]
    assert cols.min() < 160 and cols.max() >= 160


def test_goal_is_red(renderer):
    f = renderer.render(Q_BENT, None, None, *NO_OBS, GOAL)
    red = (f[..., 0] > 200) & (f[..., 1] < 60) & (f[..., 2] < 60)
    assert red.sum() > 10


def test_bad_input():
    with pytest.raises(ValueError, match="q_true"):
        render_frame(np.zeros(2), None, None, *NO_OBS, GOAL, ARM)
    with pytest.raises(ValueError, match="width"):
        Renderer(ARM, width=0)


def test_human_viewer_headless_does_not_crash():
    import matplotlib

    v = HumanViewer()
    if matplotlib.get_backend().lower() == "agg":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            v.show(np.zeros((10, 10, 3), dtype=np.uint8))
        v.show(np.zeros((10, 10, 3), dtype=np.uint8))  # disabled: silent no-op
    v.close()
