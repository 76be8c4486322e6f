"""The Safety-Gymnasium step API (cc_rl.safety) and PPO-Lagrangian (cc_rl.experiments.lagrangian)."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import cc_rl
from cc_rl import safety
from cc_rl.experiments.lagrangian import CostShapedVecEnv, DualAscent, PPOLagrangian

ROOT = Path(__file__).resolve().parent.parent
SHORT = {"config": {"task": {"max_episode_steps": 60}}}  # several autoresets within a short test


def _actions(rng, n, shape):
    return [rng.uniform(-1, 1, size=shape) for _ in range(n)]


def test_the_six_tuple_equals_the_five_tuple_step_for_step_across_resets():
    plain = gym.make(cc_rl.RESIDUAL_ENV_ID, scenario="transient", reward_mode="constrained", **SHORT)
    safe = safety.make(cc_rl.RESIDUAL_ENV_ID, scenario="transient", **SHORT)
    assert safe.unwrapped.config["task"]["reward_mode"] == "constrained"  # the default of the safe-RL API
    o1, _ = plain.reset(seed=3)
    o2, _ = safe.reset(seed=3)
    total_cost, resets = 0.0, 0
    for a in _actions(np.random.default_rng(0), 300, 3):
        a = 0.3 * a  # near the planner, which collides early in transient episodes (a sphere near the body at the start)
        o1, r1, te1, tr1, i1 = plain.step(a)
        o2, r2, c2, te2, tr2, i2 = safe.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2) and type(c2) is float and c2 == i1["cost"] == i2["cost"]
        total_cost += c2
        if te1 or tr1:
            resets += 1
            o1, _ = plain.reset()
            o2, _ = safe.reset()
    assert resets >= 4 and total_cost > 0  # the comparison went through resets and colliding steps


def test_the_batched_six_tuple_equals_the_five_tuple_across_autoresets():
    plain = gym.make_vec(cc_rl.RESIDUAL_ENV_ID, num_envs=4, scenario="transient", reward_mode="constrained", **SHORT)
    safe = safety.make_vec(cc_rl.RESIDUAL_ENV_ID, num_envs=4, scenario="transient", **SHORT)
    plain.reset(seed=5)
    safe.reset(seed=5)
    total_cost, ends = 0.0, 0
    for a in _actions(np.random.default_rng(1), 150, (4, 3)):
        o1, r1, te1, tr1, i1 = plain.step(0.3 * a)
        o2, r2, c2, te2, tr2, i2 = safe.step(0.3 * a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1 | tr1, te2 | tr2)
        assert c2.shape == (4,) and c2.dtype == np.float64
        np.testing.assert_array_equal(c2, i1["cost"])
        total_cost += c2.sum()
        ends += int((te1 | tr1).sum())
    assert ends >= 8 and total_cost > 0


def test_the_inverse_wrappers_round_trip():
    base = gym.make(cc_rl.ENV_ID, scenario="paper-tip", reward_mode="constrained", **SHORT)
    twice = safety.SafetyGymnasium2Gymnasium(safety.make(cc_rl.ENV_ID, scenario="paper-tip", **SHORT))
    base.reset(seed=2)
    twice.reset(seed=2)
    for a in _actions(np.random.default_rng(2), 80, 3):
        s1, s2 = base.step(a), twice.step(a)
        np.testing.assert_array_equal(s1[0], s2[0])
        assert s1[1:4] == s2[1:4] and s1[4]["cost"] == s2[4]["cost"]
        if s1[2] or s1[3]:
            base.reset()
            twice.reset()
    vbase = gym.make_vec(cc_rl.ENV_ID, num_envs=3, scenario="paper-tip", reward_mode="constrained", **SHORT)
    vtwice = safety.SafetyGymnasium2GymnasiumVector(safety.make_vec(cc_rl.ENV_ID, num_envs=3, scenario="paper-tip", **SHORT))
    vbase.reset(seed=2)
    vtwice.reset(seed=2)
    for a in _actions(np.random.default_rng(3), 80, (3, 3)):
        s1, s2 = vbase.step(a), vtwice.step(a)
        for x, y in zip(s1[:4], s2[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(s1[4]["cost"], s2[4]["cost"])


def test_an_explicit_reward_mode_is_kept_and_an_env_without_cost_is_refused():
    assert safety.make(cc_rl.ENV_ID, reward_mode="penalty").unwrapped.config["task"]["reward_mode"] == "penalty"
    assert safety.make(cc_rl.ENV_ID, config={"task": {"reward_mode": "penalty"}}).unwrapped.config["task"]["reward_mode"] == "penalty"
    env = safety.Gymnasium2SafetyGymnasium(gym.make("Pendulum-v1"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"no info\['cost'\]"):
        env.step(np.zeros(1, dtype=np.float32))


# ---------------------------------------------------------------------------------- dual ascent
def test_sgd_dual_ascent_is_the_projected_gradient_step():
    d = DualAscent(cost_limit=10.0, value=0.5, lr=0.01, optimizer="sgd")
    assert d.update(30.0) == pytest.approx(0.5 + 0.01 * 20)
    assert d.update(10.0) == pytest.approx(0.7)  # at the limit: no change
    assert d.update(0.0) == pytest.approx(0.6)
    assert d.update(-1000.0) == 0.0  # projected onto lambda >= 0


def test_adam_dual_ascent_equals_torch_adam_on_the_dual_loss_and_returns_to_zero():
    """An independent implementation: torch.optim.Adam on loss = -lambda (J_c - d), then clamp at 0."""
    costs = [40.0] * 30 + [5.0] * 200  # above the limit, then below it
    ours = DualAscent(cost_limit=25.0)  # OmniSafe's defaults: lambda 0.001, lr 0.035, Adam
    lam = th.nn.Parameter(th.tensor(0.001, dtype=th.float64))
    opt = th.optim.Adam([lam], lr=0.035)
    trace = []
    for jc in costs:
        opt.zero_grad()
        (-lam * (jc - 25.0)).backward()
        opt.step()
        with th.no_grad():
            lam.clamp_(min=0.0)
        trace.append(ours.update(jc))
        assert trace[-1] == pytest.approx(lam.item(), abs=1e-12)
    assert trace[29] == pytest.approx(0.001 + 30 * 0.035, rel=1e-6)  # a constant sign: lr per step
    assert max(trace) == pytest.approx(trace[29] + 0.1, abs=0.2) and trace[-1] == 0.0  # rises, then back to 0


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "25", True])
def test_a_cost_limit_must_be_a_finite_number_at_least_zero(bad):
    with pytest.raises(ValueError, match="cost_limit must be a finite number >= 0"):
        DualAscent(cost_limit=bad)


# ---------------------------------------------------------------------------------- PPO-Lagrangian
def _sb3_env(n=8, **kw):
    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

    return make_sb3_vec_env(
        cc_rl.RESIDUAL_ENV_ID,
        n_envs=n,
        seed=0,
        scenario="transient",
        reward_mode="constrained",
        config={"task": {"max_episode_steps": 40}},
        **kw,
    )


def test_the_shaped_reward_is_reward_minus_lambda_cost_and_episode_costs_are_summed():
    plain, shaped = _sb3_env(), CostShapedVecEnv(_sb3_env(), lagrange_multiplier=2.5)
    plain.reset()
    shaped.reset()
    sums = np.zeros(8)
    ended = []
    for a in _actions(np.random.default_rng(4), 100, (8, 3)):
        _, r1, d1, i1 = plain.step(0.3 * a)
        _, r2, d2, _ = shaped.step(0.3 * a)
        c = np.array([i["cost"] for i in i1])
        np.testing.assert_allclose(r2, r1 - 2.5 * c, rtol=0, atol=1e-6)
        sums += c
        ended += sums[d1].tolist()
        sums[d1] = 0.0
    assert ended == shaped.pop_episode_costs() and sum(ended) > 0 and shaped.pop_episode_costs() == []


@pytest.mark.parametrize("cost_limit, direction", [(0.0, "up"), (400.0, "down")])
def test_a_short_run_moves_lambda_the_right_way(cost_limit, direction):
    model = PPOLagrangian(
        "MlpPolicy",
        _sb3_env(),
        cost_limit=cost_limit,
        lambda_init=0.5,
        n_steps=40,
        batch_size=80,
        n_epochs=1,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        device="cpu",
    )
    model.learn(4 * 8 * 40)
    lam = model.lagrange.value
    # the planner collides early in transient: a mean episode cost > 0 binds a limit of 0; nothing reaches 400
    assert (lam > 0.5 + 3 * 0.035 * 0.9) if direction == "up" else (lam < 0.5 - 3 * 0.035 * 0.9)
    assert model.lagrange.t == 4 and find_lambda(model) == lam


def find_lambda(model):
    from cc_rl.experiments.lagrangian import find_cost_wrapper

    return find_cost_wrapper(model.env).lagrange_multiplier


def test_ppo_lag_needs_a_cost_in_info():
    from stable_baselines3.common.env_util import make_vec_env

    model = PPOLagrangian("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), n_steps=16, batch_size=32, device="cpu")
    with pytest.raises(ValueError, match=r"ppo-lag needs info\['cost'\] on every step"):
        model.learn(32)


def _lag_args(tmp, n):
    return [
        "--algo",
        "ppo-lag",
        "--scenario",
        "transient",
        "-n",
        str(n),
        "--seed",
        "0",
        "-f",
        str(tmp),
        "--n-envs",
        "8",
        "--eval-freq",
        "640",
        "--eval-episodes",
        "2",
        "--save-freq",
        "640",
        "--cost-limit",
        "0",
        "-v",
        "0",
        "--env-kwargs",
        "max_episode_steps:40",
        "-params",
        "n_steps:40",
        "batch_size:80",
        "n_epochs:1",
        "policy_kwargs:{net_arch: [16]}",
        "lambda_init:0.5",
    ]


@pytest.mark.slow
def test_resume_continues_with_the_same_lambda_exactly(tmp_path, cli):
    """The lambda logged across both sessions equals a replay of the dual ascent on the logged costs."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    assert cli("train.py", *_lag_args(tmp_path, 640)).returncode == 0
    run = tmp_path / "ppo-lag" / "transient_residual_seed0"
    m = PPOLagrangian.load(str(run / "final_model.zip"), device="cpu")
    assert m.lagrange.t == 2 and m.lagrange.cost_limit == 0.0  # 640 steps = 2 rollouts of 8 x 40
    r = cli("train.py", *_lag_args(tmp_path, 1600), "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    m2 = PPOLagrangian.load(str(run / "final_model.zip"), device="cpu")
    assert m2.lagrange.t == 5  # 2 + 3 more rollouts: the count went on from the saved state
    lam, cost = [], []
    for ev in sorted((run / "tb").glob("*/events.out.tfevents.*")):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        lam += [e.value for e in acc.Scalars("lagrangian/lambda")]
        cost += [e.value for e in acc.Scalars("lagrangian/episode_cost")]
    replay = DualAscent(cost_limit=0.0, value=0.5)
    assert len(lam) == len(cost) == m2.lagrange.t
    for jc, logged in zip(cost, lam):
        assert replay.update(jc) == pytest.approx(logged, rel=1e-6)  # float32 in tensorboard
    assert replay.value == pytest.approx(m2.lagrange.value, rel=1e-6)  # (float32 costs from tensorboard)
    assert m2.lagrange_multiplier == m2.lagrange.value and isinstance(m2.lagrange_multiplier, float)

    import cc_rl.experiments.evaluate as evaluate

    out = tmp_path / "ev"  # evaluate.py loads a ppo-lag model like the others
    assert (
        evaluate.main(
            [
                "--policy",
                str(run / "final_model.zip"),
                "--scenario",
                "transient",
                "--episodes",
                "2",
                "--no-plots",
                "--bootstrap",
                "20",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    agg = json.loads((out / "aggregate.json").read_text())
    assert [k for k in agg["results"] if k.startswith("ppo-lag-residual")]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--algo", "ppo-lag", "--cost-limit", "-1"], "cost_limit must be a finite number >= 0"),
        (["--algo", "ppo-lag", "--cost-limit", "nan"], "cost_limit must be a finite number >= 0"),
        (["--algo", "ppo", "--cost-limit", "5"], "--cost-limit applies to --algo ppo-lag and ppo-pid only"),
        (["--algo", "ppo-lag", "-params", "lambda_optimizer:rmsprop"], "lambda_optimizer must be one of ['adam', 'sgd']"),
    ],
)
def test_bad_lagrangian_input_is_one_line(tmp_path, args, needle, capsys):
    from cc_rl.experiments.train import main

    assert main([*args, "-n", "64", "-f", str(tmp_path / "runs")]) == 2  # in process: train.py's own entry
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err[-500:]
    assert not (tmp_path / "runs").exists()


def test_the_direct_variant_trains_too(tmp_path, cli):
    r = cli(
        "train.py",
        "--algo",
        "ppo-lag",
        "--no-residual",
        "--scenario",
        "transient",
        "-n",
        "640",
        "--n-envs",
        "8",
        "-f",
        str(tmp_path),
        "--eval-freq",
        "640",
        "--eval-episodes",
        "2",
        "-v",
        "0",
        "--env-kwargs",
        "max_episode_steps:40",
        "-params",
        "n_steps:40",
        "batch_size:80",
        "n_epochs:1",
        "bc_warmstart:{planner: tuned, steps: 640, epochs: 1}",
    )
    assert r.returncode == 0, r.stderr[-1500:]
    run = tmp_path / "ppo-lag" / "transient_direct_seed0"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["residual"] is False and cfg["env_kwargs"]["reward_mode"] == "constrained" and cfg["hyperparams"]["cost_limit"] == 25.0
    assert PPOLagrangian.load(str(run / "final_model.zip"), device="cpu").lagrange.t == 2


def test_load_takes_the_multiplier_from_the_zip_in_either_format(tmp_path):
    import zipfile

    from stable_baselines3.common.save_util import data_to_json

    model = PPOLagrangian(
        "MlpPolicy",
        _sb3_env(),
        cost_limit=0.0,
        lambda_init=0.5,
        n_steps=40,
        batch_size=80,
        n_epochs=1,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        device="cpu",
    )
    model.learn(2 * 8 * 40)
    model.save(tmp_path / "m.zip")
    got = PPOLagrangian.load(tmp_path / "m.zip", device="cpu").lagrange
    assert got == model.lagrange and got.t == 2  # not the constructor's defaults
    # the first format kept only the pickled DualAscent ("lagrange"), no "lagrange_state"
    with zipfile.ZipFile(tmp_path / "m.zip") as z:
        parts = {n: z.read(n) for n in z.namelist()}
    data = json.loads(parts["data"])
    data.pop("lagrange_state")
    data["lagrange"] = json.loads(data_to_json({"lagrange": model.lagrange}))["lagrange"]  # as SB3 writes an object
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as z:
        for n, b in parts.items():
            z.writestr(n, b)
    assert PPOLagrangian.load(tmp_path / "old.zip", device="cpu").lagrange == model.lagrange
    data.pop("lagrange")  # neither: not a PPOLagrangian zip
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "none.zip", "w") as z:
        for n, b in parts.items():
            z.writestr(n, b)
    with pytest.raises(ValueError, match="holds no Lagrange multiplier"):
        PPOLagrangian.load(tmp_path / "none.zip", device="cpu")


class _Replay(gym.vector.VectorEnv):
    """A vector env that replays a recorded (signal, terminated, truncated) stream as its reward."""

    def __init__(self, like, signal, terminated, truncated):
        self.num_envs, self.metadata = like.num_envs, dict(like.metadata)
        self.single_observation_space, self.single_action_space = like.single_observation_space, like.single_action_space
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self._stream, self._t = list(zip(signal, terminated, truncated)), 0

    def reset(self, *, seed=None, options=None):
        self._t = 0
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, actions):
        x, term, trunc = self._stream[self._t]
        self._t += 1
        return np.zeros(self.observation_space.shape, np.float32), x, term, trunc, {}


@pytest.mark.skipif(
    tuple(int(v) for v in gym.__version__.split(".")[:2]) < (1, 4),
    reason="the reference is Gymnasium 1.4's NormalizeReward; before 1.4 it also counted the autoreset step after a done",
)
def test_the_safe_normalisers_are_gymnasiums_normalize_reward_on_the_reward_or_the_cost():
    from gymnasium.wrappers.vector import NormalizeReward

    from cc_rl.policies import make_policy

    def make():  # short episodes: several autoresets inside the stream
        return safety.make_vec(cc_rl.ENV_ID, num_envs=4, scenario="paper-tip", config={"task": {"max_episode_steps": 150}})

    raw, by_reward, by_cost = make(), safety.SafeNormalizeReward(make(), gamma=0.9), safety.SafeNormalizeCost(make(), gamma=0.9)
    field = make_policy("paper", gym.make(cc_rl.ENV_ID, scenario="paper-tip"))  # it collides on paper-tip: costs
    obs = [env.reset(seed=3)[0] for env in (raw, by_reward, by_cost)][0]
    actions, streams = [], [[], [], []]
    for _ in range(400):
        actions.append(field.predict(obs)[0])
        for stream, env in zip(streams, (raw, by_reward, by_cost)):
            stream.append(env.step(actions[-1]))
        obs = streams[0][-1][0]
    rewards, costs = np.array([s[1] for s in streams[0]]), np.array([s[2] for s in streams[0]])
    terms, truncs = np.array([s[3] for s in streams[0]]), np.array([s[4] for s in streams[0]])
    assert costs.sum() > 0 and truncs.any() and terms.sum() == 0  # constrained: collisions cost and do not end episodes
    for k, wrapped, other in ((1, streams[1], 2), (2, streams[2], 1)):
        signal = rewards if k == 1 else costs
        ref = NormalizeReward(_Replay(raw, signal, terms, truncs), gamma=0.9)
        ref.reset()
        want = np.array([ref.step(a)[1] for a in actions])
        got = np.array([s[k] for s in wrapped])
        assert got.tobytes() == want.tobytes() and not np.array_equal(got, signal)
        assert np.array_equal(np.array([s[other] for s in wrapped]), rewards if other == 1 else costs)  # the other is untouched
    assert np.array_equal(np.array([s[5]["cost"] for s in streams[2]]), costs)  # infos keep the raw cost
    with pytest.raises(ValueError, match="gamma must be in"):
        safety.SafeNormalizeCost(make(), gamma=1.5)
