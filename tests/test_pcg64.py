"""cc_rl._pcg64 reproduces numpy's PCG64 normals and uniforms bit for bit, and leaves the generator
where numpy would, whether it stores the values or only counts them."""

from __future__ import annotations

import numpy as np
import pytest

from cc_rl import _pcg64, scenarios
from cc_rl.config import ArmConfig


def test_native_path_is_active_for_this_numpy():
    assert _pcg64.native_next64_address() != 0  # else the sampler silently falls back (same numbers, slower)


@pytest.mark.parametrize("n_normal, n_uniform", [(0, 0), (1, 0), (0, 1), (2, 3), (3, 0), (8418, 400), (100_001, 7)])
def test_fill_equals_numpy_and_counting_leaves_the_same_state(n_normal, n_uniform):
    for seed in (0, 1, 12345, 2**63 + 5):
        ref = np.random.default_rng(seed)
        want = np.concatenate([ref.standard_normal(n_normal), ref.random(n_uniform)])
        drawn, counted = np.random.default_rng(seed), np.random.default_rng(seed)
        out = np.full(n_normal + n_uniform, np.nan)
        _pcg64._fill_rng(drawn, out, n_normal, n_uniform, False)
        _pcg64._fill_rng(counted, np.empty(0), n_normal, n_uniform, True)
        assert np.array_equal(out, want)
        assert drawn.bit_generator.state == ref.bit_generator.state == counted.bit_generator.state
        # and numpy carries on from there with the same stream
        assert drawn.standard_normal() == ref.standard_normal()


def test_the_rare_ziggurat_branches_are_exercised():
    # 1e6 normals hit the wedge (~1 %) and the tail (idx 0, a few hundred); their values are numpy's
    ref = np.random.default_rng(7).standard_normal(1_000_000)
    out = np.empty(ref.size)
    _pcg64._fill_rng(np.random.default_rng(7), out, ref.size, 0, False)
    assert np.array_equal(out, ref)
    assert np.abs(ref).max() > 3.6541528853610088  # beyond ziggurat_nor_r: drawn by the tail


@pytest.mark.parametrize("bitgen", [np.random.MT19937, np.random.Philox, np.random.PCG64DXSM])
def test_other_bit_generators_use_numbas_path_and_give_the_reference_episode(bitgen):
    sc = scenarios.load_scenario("random")
    arm = ArmConfig()
    sensor = scenarios.resolve_sensor(sc)
    sampler = scenarios.EpisodeSampler(sc, arm, sensor, 60, 3)
    a, b = np.random.Generator(bitgen(3)), np.random.Generator(bitgen(3))
    got = sampler.sample(a)
    want, _ = scenarios._reference_sample(b, sc, arm, sensor, 60, 3)
    assert np.array_equal(got.tip_noise, want.tip_noise) and np.array_equal(got.obstacle_pos_noise, want.obstacle_pos_noise)
    assert np.array_equal(a.bit_generator.random_raw(16), b.bit_generator.random_raw(16))  # the same state
