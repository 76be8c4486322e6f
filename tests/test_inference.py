"""The fixed-order float64 pass gives SB3's deterministic actions (within float32 rounding), for every
algorithm train.py saves, and refuses what it cannot run by name."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO, SAC, TD3

from cc_rl.experiments.lagrangian import PPOLagrangian
from cc_rl.policies.inference import FixedOrderPolicy, mlp_forward, supports

SHIPPED = sorted((Path(__file__).resolve().parent.parent / "baselines" / "models").glob("*/model.zip"))
ENV_ID = "cc_rl:cc_rl/TendonArmAvoidResidual-v1"


def _observations(n=256, seed=0):
    """Observations the policies meet: a rollout of the env under random residuals, many episodes."""
    env = gym.make(ENV_ID, scenario="random")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(rng.uniform(-0.5, 0.5, 3).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    return np.array(out, dtype=np.float32), env


def test_the_kernel_is_a_plain_mlp_on_a_hand_computed_case():
    # two inputs -> tanh layer of two -> relu layer of one
    w1, b1 = np.array([[1.0, -2.0], [0.5, 0.25]]), np.array([0.1, -0.3])
    w2, b2 = np.array([[2.0, -1.0]]), np.array([0.05])
    weights = np.concatenate([w1.T.ravel(), b1, w2.T.ravel(), b2])  # column-major blocks
    table = np.array([[2, 2, 1, 0, 4], [2, 1, 2, 6, 8]], dtype=np.int64)
    x = np.array([[0.3, -0.7], [-1.0, 2.0]])
    out = np.zeros((2, 1))
    mlp_forward(x, weights, table, 2, out)
    h = np.tanh(x @ w1.T + b1)
    np.testing.assert_allclose(out, np.maximum(h @ w2.T + b2, 0.0), rtol=1e-15, atol=1e-15)
    assert out[1, 0] == 0.0  # the ReLU clipped this one


def _sequential_reference(policy, x):
    """The fixed order by its definition, in Python floats (IEEE doubles, one rounding per operation):
    each output ``((0 + w[o,0] x[0]) + w[o,1] x[1]) + ... + b[o]``, then the activation."""
    import math

    a = [float(v) for v in np.float32(x)]
    for din, dout, act, wo, bo in policy.table.tolist():
        w = policy.weights
        nxt = []
        for o in range(dout):
            s = 0.0
            for k in range(din):
                s += float(w[wo + k * dout + o]) * a[k]
            s += float(w[bo + o])
            nxt.append(math.tanh(s) if act == 1 else max(s, 0.0) if act == 2 else s)
        a = nxt
    return np.array(a)


def test_the_pass_sums_every_output_in_input_order_bit_for_bit():
    """Whatever the compiler does with the loops (SIMD across outputs), no sum is reordered."""
    obs, env = _observations(4, seed=2)
    model = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[256, 256]), device="cpu", seed=0)
    pol = FixedOrderPolicy(model)
    x = np.ascontiguousarray(obs.astype(np.float32), dtype=np.float64)
    out = np.zeros((len(x), 3))
    mlp_forward(x, pol.weights, pol.table, pol.width, out)
    for i in range(len(x)):
        assert np.array_equal(out[i], _sequential_reference(pol, obs[i]))


def test_weights_are_kept_as_float32_only_where_that_is_exact():
    obs, env = _observations(8, seed=3)
    model = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    assert FixedOrderPolicy(model).weights.dtype == np.float32  # SB3's weights are float32: exact
    model.policy.double()
    with th.no_grad():
        model.policy.action_net.weight[0, 0] = 0.1  # no float32 is 0.1
    pol = FixedOrderPolicy(model)
    assert pol.weights.dtype == np.float64 and 0.1 in pol.weights
    x = np.ascontiguousarray(obs.astype(np.float32), dtype=np.float64)
    out = np.zeros((len(x), 3))
    mlp_forward(x, pol.weights, pol.table, pol.width, out)
    for i in range(len(x)):
        assert np.array_equal(out[i], _sequential_reference(pol, obs[i]))


@pytest.mark.skipif(not SHIPPED, reason="no shipped models")
def test_a_shipped_ppo_model_gives_sb3s_actions_within_float32_rounding():
    model = PPO.load(str(SHIPPED[0]), device="cpu")
    obs, _ = _observations()
    want, _ = model.predict(obs, deterministic=True)
    got, _ = FixedOrderPolicy(model).predict(obs)
    assert got.dtype == want.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
    one, _ = FixedOrderPolicy(model).predict(obs[3])
    assert one.shape == (3,) and np.array_equal(one, got[3])


@pytest.mark.parametrize("cls", [PPO, PPOLagrangian, SAC, TD3])
def test_every_algorithm_train_py_saves_is_reproduced(cls, tmp_path):
    obs, env = _observations(128, seed=1)
    th.manual_seed(0)
    kw = dict(policy_kwargs=dict(net_arch=[32, 16]), device="cpu", seed=0)
    model = cls("MlpPolicy", env, **kw)
    with th.no_grad():  # weights large enough that the tanh squash and the action clip both act
        for p in model.policy.parameters():
            p.mul_(4.0)
        if hasattr(model.policy, "action_net"):  # PPO's is initialised at gain 0.01
            model.policy.action_net.weight.mul_(300.0)
    model.save(tmp_path / "m.zip")
    model = cls.load(tmp_path / "m.zip", device="cpu")
    assert supports(model) is None
    want, _ = model.predict(obs, deterministic=True)
    pol = FixedOrderPolicy(model)
    got, _ = pol.predict(obs)
    # scaled-up weights magnify float32's rounding in torch: pre-activations of ~1e2 round at ~1e-5
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5)
    assert np.abs(want).max() > 0.99  # the clip / squash was exercised
    for i in range(0, len(obs), 9):  # one observation (one compiled call, the head in it) = its row of the batch
        one, _ = pol.predict(obs[i])
        assert one.dtype == np.float32 and one.shape == (3,) and np.array_equal(one, got[i])
        assert np.array_equal(pol.predict(obs[i].astype(np.float64))[0], one)  # rounded to float32 first, as SB3 does


def test_what_it_cannot_run_is_refused_with_the_reason():
    env = gym.make(ENV_ID, scenario="random")
    model = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[8], activation_fn=th.nn.ELU), device="cpu")
    assert "ELU" in supports(model)
    with pytest.raises(ValueError, match="ELU"):
        FixedOrderPolicy(model)
    model = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[8]), device="cpu")
    pol = FixedOrderPolicy(model)
    with pytest.raises(ValueError, match="deterministic"):
        pol.predict(np.zeros(pol.obs_dim, dtype=np.float32), deterministic=False)
    with pytest.raises(ValueError, match=r"shape \(67,\)"):
        pol.predict(np.zeros(5, dtype=np.float32))
