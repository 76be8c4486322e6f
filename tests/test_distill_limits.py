"""What limits a DAgger student: the teacher-noise estimate is a variance estimate (it finds a noise of
known size and none where there is none), the mean-of-teachers policy is the mean, and the held-out
fit tells a learnable teacher from labels no student can predict."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from cc_rl import ENV_ID
from cc_rl.experiments import distill_limits
from cc_rl.experiments.distill_limits import MeanOfPolicies, held_out_fit, label_consistency, seeded_variants


class Linear:
    """a = clip(W obs[:3] + b) plus, with ``noise``, independent Gaussian draws of std ``noise``."""

    def __init__(self, noise=0.0, seed=0):
        g = np.random.default_rng(3)
        self.W, self.b = g.uniform(-0.3, 0.3, (3, 3)), g.uniform(-0.2, 0.2, 3)
        self.noise, self.rng = noise, np.random.default_rng(seed)

    def predict(self, obs, deterministic=True):
        o = np.asarray(obs, dtype=np.float64).reshape(-1, np.shape(obs)[-1])
        a = o[:, :3] @ self.W.T + self.b
        if self.noise:
            a = a + self.noise * self.rng.standard_normal(a.shape)
        return a.astype(np.float32), None


class Constant:
    def predict(self, obs, deterministic=True):
        return np.tile(np.float32([0.3, -0.2, 0.1]), (np.shape(obs)[0], 1)), None


def _envs(n=2):
    return [gym.make(ENV_ID, scenario="paper-body") for _ in range(n)]


def test_seeded_variants_are_the_same_teacher_with_other_draws():
    assert seeded_variants("mpc", 3) == ["mpc", "mpc:seed=1", "mpc:seed=2"]
    assert seeded_variants("mpc-oracle:horizon_steps=8:blocks=4", 2)[1] == "mpc-oracle:horizon_steps=8:blocks=4:seed=1"
    for bad, msg in (("tuned", "does not sample"), ("mpc:seed=3", "sets its seed")):
        with pytest.raises(ValueError, match=msg):
            seeded_variants(bad, 2)


def test_teacher_noise_of_known_size_is_found_and_none_where_there_is_none():
    envs, seeds = _envs(), [1, 2]
    exact = label_consistency(Linear(), [Linear(), Linear()], envs, seeds, np.random.default_rng(0))
    assert exact["all"]["teacher_variance"] == 0.0 and exact["all"]["student_mse_vs_mean_label"] < 1e-12
    assert sum(b["labels"] for b in exact["bands"]) == exact["all"]["labels"] > 100
    sigma = 0.1
    noisy = label_consistency(Constant(), [Linear(sigma, seed=s) for s in range(4)], envs, seeds, np.random.default_rng(0))
    n = noisy["all"]["labels"]
    # the unbiased variance over 4 searches, averaged over 3 n entries: sigma^2 within ~4 standard errors
    assert noisy["all"]["teacher_variance"] == pytest.approx(sigma**2, rel=4 * np.sqrt(2 / (3 * 3 * n)))
    assert noisy["all"]["mean_label_noise"] == pytest.approx(noisy["all"]["teacher_variance"] / 4)
    # the constant student's error against the mean label: its distance to the linear teacher, plus the mean's noise
    obs = np.concatenate([_rollout_states(Constant(), s) for s in seeds])
    want = ((Constant().predict(obs)[0] - Linear().predict(obs)[0]) ** 2).mean() + sigma**2 / 4
    assert noisy["all"]["student_mse_vs_mean_label"] == pytest.approx(want, rel=0.1)


def _rollout_states(policy, seed):
    env, out = _envs(1)[0], []
    o, _ = env.reset(seed=seed)
    while True:
        out.append(o)
        o, _, term, trunc, _ = env.step(policy.predict(o[None])[0][0])
        if term or trunc:
            return np.array(out, dtype=np.float32)


def test_the_mean_of_policies_is_their_mean():
    class Fixed:
        def __init__(self, a):
            self.a = np.float32(a)

        def predict(self, obs, deterministic=True):
            return np.tile(self.a, (len(obs), 1)), None

    got, _ = MeanOfPolicies([Fixed([0.2, 0.4, -1.0]), Fixed([0.6, 0.0, 1.0])]).predict(np.zeros((2, 64)))
    np.testing.assert_allclose(got, [[0.4, 0.2, 0.0]] * 2, atol=1e-7)


def _dataset(tmp_path, labeller, name):
    from cc_rl.experiments.dagger import collect

    envs = [gym.make(ENV_ID, scenario="random") for _ in range(4)]
    obs, _, episode, _ = collect(envs, Constant(), Linear(), list(range(40)), 1.0, np.random.default_rng(0))
    labels = labeller(obs)
    path = tmp_path / f"{name}.npz"
    np.savez(path, obs=obs, labels=labels.astype(np.float32), episode=episode)
    return path


def test_the_held_out_fit_tells_a_learnable_teacher_from_unpredictable_labels(tmp_path):
    import torch as th

    th.set_num_threads(1)
    learnable = held_out_fit(_dataset(tmp_path, lambda o: Linear().predict(o)[0], "lin"), [32, 32], 8)
    assert learnable["curve"][-1]["held_out"] < 0.3 * learnable["held_out_label_variance"], learnable
    noise = np.random.default_rng(5)
    random = held_out_fit(_dataset(tmp_path, lambda o: noise.uniform(-0.5, 0.5, (len(o), 3)), "rnd"), [32, 32], 8)
    # uniform(-0.5, 0.5) labels have variance 1/12: no student predicts them on episodes it has not seen
    assert min(r["held_out"] for r in random["curve"]) > 0.9 / 12 and random["held_out_label_variance"] == pytest.approx(1 / 12, rel=0.1)
    assert learnable["held_out_episodes"] == round(0.2 * learnable["episodes"])


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    for args, msg in (
        (["--teacher", "tuned"], "does not sample"),
        (["--student", str(tmp_path / "none.zip")], "none.zip"),
        (["--dataset", str(tmp_path / "none.npz"), "--validation-episodes", "0"], "no such file"),
        (["--validation-episodes", "0"], "nothing to measure"),
        (["--scenario", "moon"], "unknown scenario 'moon'"),
    ):
        assert distill_limits.main([*args, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and msg in err and "\n" not in err, err
    assert not (tmp_path / "out").exists()
    old = tmp_path / "old.npz"
    np.savez(old, obs=np.zeros((10, 64), np.float32), labels=np.zeros((10, 3), np.float32), episode=np.full(10, -1))
    with pytest.raises(distill_limits.UserError, match="without an episode id"):
        held_out_fit(old, [8], 1)
