"""DAgger: the student recovers a known teacher, the aggregated data are the states the rollout visits
labelled by the teacher, only a privileged teacher reads the hidden truth, and a run resumes."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from cc_rl import ENV_ID, policies, rollout
from cc_rl.cli import UserError
from cc_rl.experiments import dagger
from cc_rl.experiments.dagger import DAggerConfig, collect, fit


class LinearTeacher:
    """a = clip(W obs[:k] + b): depends on the state (the first observation entries, the tendon estimate)."""

    def __init__(self, k=6, scale=2.0):
        rng = np.random.default_rng(3)
        self.W, self.b, self.k = rng.uniform(-scale, scale, (3, k)), rng.uniform(-0.3, 0.3, 3), k

    def predict(self, obs, deterministic=True):
        o = np.asarray(obs, dtype=np.float64).reshape(-1, np.shape(obs)[-1])
        return np.clip(o[:, : self.k] @ self.W.T + self.b, -1, 1).astype(np.float32), None


class ConstantStudent:
    def predict(self, obs, deterministic=True):
        return np.tile(np.array([0.3, -0.2, 0.1], dtype=np.float32), (np.shape(obs)[0], 1)), None


def _envs(n, scenario="paper-body"):
    return [gym.make(ENV_ID, scenario=scenario) for _ in range(n)]


def _evaluate_briefly(model_zip, out):
    """evaluate.py on 2 paper-body test episodes of one model: its exit code."""
    from cc_rl.experiments import evaluate

    args = ["--policy", str(model_zip), "--scenario", "paper-body", "--episodes", "2", "--no-plots", "--bootstrap", "20"]
    return evaluate.main([*args, "--out", str(out), "--compare", "none"])


def _rollout(envs, policy, seeds):
    """The observations a policy alone visits (reference for collect)."""
    out = []
    for i, s in enumerate(seeds):
        env = envs[i % len(envs)]
        o, _ = env.reset(seed=s)
        while True:
            out.append(o)
            a, _ = policy.predict(o[None])
            o, _, term, trunc, _ = env.step(a[0])
            if term or trunc:
                break
    return np.array(out, dtype=np.float32)


@pytest.mark.parametrize("beta,who", [(0.0, "student"), (1.0, "teacher")])
def test_aggregation_labels_exactly_the_states_the_executed_policy_visits(beta, who):
    teacher, student, seeds = LinearTeacher(), ConstantStudent(), [11, 12, 13]
    envs = _envs(2)
    obs, labels, episode, stats = collect(envs, student, teacher, seeds, beta, np.random.default_rng(0))
    # the states are those of the executed policy's own rollout, episode after episode in the lockstep order
    want = _rollout(_envs(1), student if who == "student" else teacher, seeds)
    assert len(obs) == len(want) == stats["labels"]
    assert {o.tobytes() for o in obs} == {o.tobytes() for o in want}
    # every state carries the teacher's label there (the teacher depends on the state: labels vary)
    np.testing.assert_array_equal(labels, teacher.predict(obs)[0])
    assert np.unique(labels, axis=0).shape[0] > len(labels) // 2
    assert stats["teacher_steps"] == (len(obs) if beta == 1.0 else 0)
    # each label names its episode (the index of its seed), and an episode's labels are its states in time order
    for k in range(len(seeds)):
        np.testing.assert_array_equal(obs[episode == k], _rollout(_envs(1), student if who == "student" else teacher, [seeds[k]]))


def test_a_student_distilled_from_a_linear_teacher_recovers_it():
    th.set_num_threads(1)
    teacher = LinearTeacher(k=3, scale=0.3)
    envs = _envs(4, "random")
    th.manual_seed(0)
    model = PPO("MlpPolicy", envs[0], policy_kwargs=dict(net_arch=[64, 64]), seed=0, device="cpu")
    rng = np.random.default_rng(0)
    obs, labels, _, _ = collect(envs, model, teacher, list(range(16)), 1.0, rng)
    assert np.mean(np.abs(labels) >= 1.0) < 0.05  # the teacher acts in its linear range
    idx = rng.permutation(len(obs))
    train, held_out = idx[: int(0.8 * len(obs))], idx[int(0.8 * len(obs)) :]
    before = np.abs(model.predict(obs[held_out], deterministic=True)[0] - labels[held_out]).mean()
    fit(model.policy, obs[train], labels[train], epochs=40, batch_size=128, lr=1e-3, rng=rng)
    got, _ = model.predict(obs[held_out], deterministic=True)
    err = np.abs(got - labels[held_out]).mean()
    assert err < 0.01 and before > 0.1, (before, err)  # states it did not train on (labels of size ~0.3)


def test_only_a_privileged_teacher_reads_the_hidden_truth_and_only_through_the_documented_path(monkeypatch):
    calls = {"reads": 0}
    real = rollout.privileged_state

    def spy(env):
        calls["reads"] += 1
        return real(env)

    monkeypatch.setattr(rollout, "privileged_state", spy)
    envs = _envs(2)
    for name, reads in (
        ("tuned", False),
        ("oracle", True),
        ("mpc:horizon_steps=8:blocks=4", False),
        ("mpc-oracle:horizon_steps=8:blocks=4", True),
    ):
        calls.update(reads=0)
        teacher = dagger.make_teacher(name, envs)
        assert bool(getattr(teacher, "privileged", False)) == reads
        collect(envs, ConstantStudent(), teacher, [5, 6], 0.5, np.random.default_rng(0))
        assert (calls["reads"] > 0) == reads, (name, calls)


def test_config_refuses_bad_settings_by_name():
    for kw, msg in (
        (dict(iterations=0), "iterations"),
        (dict(beta0=1.5), "beta0"),
        (dict(learning_rate=float("nan")), "learning_rate"),
        (dict(net_arch=(0,)), "net_arch"),
        (dict(seed=-1), "seed"),
    ):
        with pytest.raises(ValueError, match=msg):
            DAggerConfig(**kw)
    assert DAggerConfig(beta0=1.0, beta_decay=0.5).beta(2) == 0.25


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    for args, msg in (
        (["--teacher", "nope"], "--teacher: unknown policy 'nope'"),
        (["--teacher", "mpc:bogus=1"], "--teacher"),
        (["--scenario", "moon"], "--scenario: unknown scenario 'moon'"),
        (["--iterations", "0"], "iterations must be an int >= 1"),
        (["--history", "0"], "history must be an int >= 1"),
    ):
        assert dagger.main([*args, "-f", str(tmp_path / "logs")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and msg in err and "\n" not in err
    assert not (tmp_path / "logs").exists()


def test_a_short_run_writes_an_sb3_student_that_evaluate_loads_and_resumes(tmp_path, capsys):
    from cc_rl.experiments import evaluate

    common = ["--teacher", "tuned", "--scenario", "paper-body", "--episodes", "3", "--n-envs", "3", "--epochs", "2"]
    common += ["--validation-episodes", "2", "--net-arch", "16", "-f", str(tmp_path)]
    assert dagger.main([*common, "--iterations", "1"]) == 0
    run = tmp_path / "dagger" / "paper-body_direct_seed0"
    assert {p.name for p in run.iterdir()} >= {
        "config.json",
        "dataset.npz",
        "state.json",
        "student.zip",
        "best_model.zip",
        "final_model.zip",
    }
    n1 = len(np.load(run / "dataset.npz")["obs"])
    assert dagger.main([*common, "--iterations", "2", "--resume"]) == 0
    assert "resuming" in capsys.readouterr().out
    state = json.loads((run / "state.json").read_text())
    assert state["iterations_done"] == 2 and [h["iteration"] for h in state["history"]] == [0, 1]
    assert len(np.load(run / "dataset.npz")["obs"]) == state["history"][1]["labels"] > n1  # aggregated, not replaced
    assert state["history"][1]["beta"] == 0.5 and state["history"][1]["epochs"] == 2
    assert json.loads((run / "config.json").read_text())["resumed"][0].endswith("--iterations 2 --resume")
    # a changed setting on resume is refused by name; a fresh start on a used folder too
    assert dagger.main([*common, "--iterations", "3", "--resume", "--beta0", "0.5"]) == 2
    assert "beta0 was 1.0" in capsys.readouterr().err
    assert dagger.main([*common, "--iterations", "1"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    meta = json.loads((run / "config.json").read_text())
    del meta["dagger"]["history"]  # a run from before the history option: it saw one frame
    (run / "config.json").write_text(json.dumps(meta))
    cfg = DAggerConfig(teacher="tuned", scenario="paper-body", episodes=3, n_envs=3, net_arch=(16,), history=2, iterations=3)
    with pytest.raises(UserError, match="history was 1"):  # (the CLI puts another history in another folder)
        dagger.train(cfg, run, resume=True)
    spec = evaluate.model_spec(str(run / "best_model.zip"))
    assert spec.name == "dagger" and spec.env_id == ENV_ID
    assert _evaluate_briefly(run / "best_model.zip", tmp_path / "ev") == 0


def test_train_py_hands_algo_dagger_to_the_dagger_cli(tmp_path, capsys):
    from cc_rl.experiments import train

    assert train.main(["--algo", "dagger", "--teacher", "nope", "-f", str(tmp_path)]) == 2
    assert "--teacher: unknown policy 'nope'" in capsys.readouterr().err
    assert train.main(["--algo=dagger", "--scenario", "moon", "-f", str(tmp_path)]) == 2
    assert "unknown scenario 'moon'" in capsys.readouterr().err


def test_a_student_with_history_sees_k_frames_the_teacher_the_newest_and_evaluate_rebuilds_them(tmp_path):
    from cc_rl.experiments.history import ObservationHistory

    envs = [ObservationHistory(gym.make(ENV_ID, scenario="paper-body"), 3) for _ in range(2)]
    teacher = dagger.make_teacher("tuned", envs)
    raw = policies.make_policy("tuned", gym.make(ENV_ID, scenario="paper-body"))
    obs, labels, _, _ = collect(envs, ConstantStudent(), teacher, [1, 2], 0.0, np.random.default_rng(0))
    assert obs.shape[1] == 3 * 64
    np.testing.assert_array_equal(labels, raw.predict(obs[:, -64:])[0])  # the teacher's input: the newest frame

    common = ["--teacher", "tuned", "--scenario", "paper-body", "--episodes", "2", "--n-envs", "2", "--epochs", "1"]
    assert (
        dagger.main([*common, "--validation-episodes", "2", "--net-arch", "8", "--history", "3", "-f", str(tmp_path), "--iterations", "1"])
        == 0
    )
    run = tmp_path / "dagger" / "paper-body_direct_history3_seed0"
    assert json.loads((run / "config.json").read_text())["history"] == 3
    assert PPO.load(str(run / "best_model.zip"), device="cpu").observation_space.shape == (192,)
    assert _evaluate_briefly(run / "best_model.zip", tmp_path / "ev") == 0


def _ppo_model_for(tmp_path, *params):
    """train.py's model for direct PPO with ``-params`` (built, not trained)."""
    from cc_rl.experiments import train
    from cc_rl.experiments.run import TrainRun

    run = TrainRun.from_flags(["--algo", "ppo", "--no-residual", "--scenario", "paper-body", "-f", str(tmp_path), "-params", *params])
    cfg = train.resolve(run)
    return train.build_model(cfg, gym.make(ENV_ID, scenario="paper-body"), tmp_path / "tb", verbose=0)


def test_ppo_fine_tuning_starts_as_the_student_and_refuses_one_that_does_not_fit(tmp_path):
    th.manual_seed(1)
    student = PPO("MlpPolicy", gym.make(ENV_ID), policy_kwargs=dict(net_arch=dict(pi=[256, 256], vf=[256, 256])), device="cpu")
    student.save(tmp_path / "student.zip")
    model = _ppo_model_for(tmp_path, f"init_policy:{tmp_path / 'student.zip'}")
    obs, _ = _observations_of("paper-body")
    want, _ = student.predict(obs, deterministic=True)
    got, _ = model.predict(obs, deterministic=True)  # (direct PPO explores with gSDE; its mean is the student's)
    np.testing.assert_array_equal(got, want)
    assert np.abs(want).mean() > 1e-3  # the student is not the zero policy a fresh PPO might resemble

    small = PPO("MlpPolicy", gym.make(ENV_ID), policy_kwargs=dict(net_arch=[8]), device="cpu")
    small.save(tmp_path / "small.zip")
    with pytest.raises(UserError, match="use the same net_arch"):
        _ppo_model_for(tmp_path, f"init_policy:{tmp_path / 'small.zip'}")
    with pytest.raises(UserError, match="no such file"):
        _ppo_model_for(tmp_path, f"init_policy:{tmp_path / 'missing.zip'}")


def _observations_of(scenario, n=64):
    env = gym.make(ENV_ID, scenario=scenario)
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return np.array(out), env


def _recurrent_student(env, hidden=16):
    from sb3_contrib import RecurrentPPO

    th.manual_seed(0)
    kw = dict(net_arch=dict(pi=[16], vf=[16]), lstm_hidden_size=hidden, log_std_init=-1.0)
    return RecurrentPPO("MlpLstmPolicy", env, policy_kwargs=kw, seed=0, device="cpu")


def test_the_recurrent_fit_reads_an_episode_as_sb3s_predict_steps_through_it():
    from cc_rl.experiments.dagger import recurrent_student_means

    envs = _envs(2)
    model = _recurrent_student(envs[0])
    obs, _, episode, _ = collect(envs, ConstantStudent(), LinearTeacher(), [3, 4], 1.0, np.random.default_rng(0))
    seqs = [obs[episode == k] for k in (0, 1)]
    T = max(len(x) for x in seqs)
    batch = np.zeros((T, 2, obs.shape[1]), dtype=np.float32)
    for j, x in enumerate(seqs):
        batch[: len(x), j] = x
    with th.no_grad():
        means = recurrent_student_means(model.policy, th.as_tensor(batch)).numpy()
    for j, x in enumerate(seqs):  # SB3's predict, one step at a time with its state carried, from an episode start
        state, got = None, []
        for t, o in enumerate(x):
            a, state = model.predict(o[None], state=state, episode_start=np.array([t == 0]), deterministic=True)
            got.append(a[0])
        np.testing.assert_allclose(np.clip(means[: len(x), j], -1, 1), np.array(got), atol=1e-5)
        assert np.ptp(np.array(got), axis=0).max() > 1e-3  # the actions vary along the episode


def test_a_recurrent_student_rolls_out_with_its_state_carried_and_fits_a_teacher_on_whole_episodes():
    from cc_rl.experiments.dagger import fit_sequences

    th.set_num_threads(1)
    envs = _envs(2, "random")
    model = _recurrent_student(envs[0], hidden=32)
    # beta 0: the states visited are the recurrent student's own, its state carried through each episode
    obs, _, episode, _ = collect(envs, model, LinearTeacher(k=3, scale=0.3), [21, 22], 0.0, np.random.default_rng(0))

    def alone(seed, carry):
        env, out, state = envs[0], [], None
        o, _ = env.reset(seed=seed)
        while True:
            out.append(o)
            a, state = model.predict(o[None], state=state if carry else None, episode_start=np.array([len(out) == 1]), deterministic=True)
            o, _, term, trunc, _ = env.step(a[0])
            if term or trunc:
                return np.array(out, dtype=np.float32)

    for k, s in enumerate((21, 22)):  # (a batch of 2 rounds the LSTM's products unlike a batch of 1: 1e-7)
        np.testing.assert_allclose(obs[episode == k], alone(s, carry=True), rtol=0, atol=1e-5)
    forgetful = alone(21, carry=False)  # the check can fail: without its state the student goes elsewhere
    assert len(forgetful) != (episode == 0).sum() or np.abs(forgetful - obs[episode == 0]).max() > 1e-3
    teacher = LinearTeacher(k=3, scale=1.0)
    obs, labels, episode, _ = collect(envs, model, teacher, list(range(8)), 1.0, np.random.default_rng(0))

    def stepped_error():  # the student stepped through SB3's predict along the episodes it is fitted on
        got = []
        for k in range(8):
            state = None
            for t, o in enumerate(obs[episode == k]):
                a, state = model.predict(o[None], state=state, episode_start=np.array([t == 0]), deterministic=True)
                got.append(a[0])
        return np.abs(np.array(got) - np.concatenate([labels[episode == k] for k in range(8)])).mean()

    before = stepped_error()
    first = fit_sequences(model.policy, obs, labels, episode, 1, 4, 3e-3, np.random.default_rng(0))
    last = fit_sequences(model.policy, obs, labels, episode, 30, 4, 3e-3, np.random.default_rng(1))
    err = stepped_error()
    assert last < first / 10 and err < before / 5, (first, last, before, err)
    with pytest.raises(ValueError, match="episode of every label"):
        fit_sequences(model.policy, obs, labels, np.full(len(obs), -1), 1, 4, 1e-3, np.random.default_rng(0))


def test_a_short_recurrent_run_writes_a_recurrent_sb3_student_that_evaluate_loads(tmp_path):
    from sb3_contrib import RecurrentPPO

    from cc_rl.experiments import evaluate

    common = ["--teacher", "tuned", "--scenario", "paper-body", "--episodes", "2", "--n-envs", "2", "--epochs", "1"]
    common += ["--validation-episodes", "2", "--net-arch", "8", "--recurrent", "--lstm-hidden-size", "8", "-f", str(tmp_path)]
    assert dagger.main([*common, "--iterations", "1"]) == 0
    run = tmp_path / "dagger" / "paper-body_direct_lstm_seed0"
    data = np.load(run / "dataset.npz")
    assert set(np.unique(data["episode"]).tolist()) == set(DAggerConfig(episodes=2).train_seeds(0))
    assert json.loads((run / "config.json").read_text())["algo"] == "dagger-lstm"
    assert RecurrentPPO.load(str(run / "best_model.zip"), device="cpu").policy.lstm_actor.hidden_size == 8
    assert dagger.main([*common, "--iterations", "2", "--resume"]) == 0
    assert json.loads((run / "state.json").read_text())["iterations_done"] == 2
    assert dagger.main([*[a for a in common if a != "--recurrent"], "--iterations", "3", "--resume"]) == 2  # another folder: no run there
    spec = evaluate.model_spec(str(run / "best_model.zip"))
    assert spec.name == "dagger-lstm" and "teacher-tuned" in spec.label
    assert _evaluate_briefly(run / "best_model.zip", tmp_path / "ev") == 0
    # the fit's weighting is part of the run: a resume that changes it is refused by name
    assert dagger.main([*common, "--iterations", "3", "--resume", "--near-weight", "5"]) == 2
    # a recurrent student cannot seed a feed-forward PPO actor (its layers read the LSTM's outputs)
    with pytest.raises(UserError, match="recurrent"):
        _ppo_model_for(tmp_path / "ft", f"init_policy:{run / 'best_model.zip'}")


def test_one_process_per_run_folder_and_a_failed_start_leaves_no_folder(tmp_path, capsys, monkeypatch):
    from cc_rl.experiments.checkpoints import RunLock

    run = tmp_path / "logs" / "dagger" / "paper-body_direct_seed0"
    lock = RunLock(run)  # another trainer holds the run
    args = ["--teacher", "tuned", "--scenario", "paper-body", "--episodes", "1", "--n-envs", "1", "-f", str(tmp_path / "logs")]
    assert dagger.main(args) == 2
    assert "in use by another trainer" in capsys.readouterr().err
    lock.release()
    assert not any(p.name != ".lock" for p in run.iterdir())  # it wrote nothing there

    def refuse(name, envs):
        raise ValueError("cannot teach these envs")

    monkeypatch.setattr(dagger, "make_teacher", refuse)  # a start that fails inside the run, after its lock
    fresh = tmp_path / "other"
    with pytest.raises(UserError, match="teacher 'tuned': cannot teach these envs"):
        dagger.train(DAggerConfig(teacher="tuned", scenario="paper-body", episodes=1, n_envs=1), fresh / "run")
    assert not fresh.exists()


def test_weighted_labels_pull_the_fit_to_their_weighted_mean():
    """Conflicting labels on one state: +0.5 with weight 9, -0.5 with weight 1. The weighted least
    squares optimum is 0.4 (0.5 without weights: 0.0), for the MLP fit and for the episode fit."""
    from cc_rl.experiments.dagger import fit_sequences

    th.set_num_threads(1)
    env = gym.make(ENV_ID)
    x0 = env.reset(seed=0)[0]
    obs = np.tile(x0, (200, 1)).astype(np.float32)
    labels = np.where(np.arange(200)[:, None] < 100, 0.5, -0.5).astype(np.float32).repeat(3, axis=1)
    weights = np.where(np.arange(200) < 100, 9.0, 1.0).astype(np.float32)
    th.manual_seed(0)
    mlp = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")
    fit(mlp.policy, obs, labels, 300, 200, 3e-3, np.random.default_rng(0), weights)  # (full batches: no last-batch bias)
    np.testing.assert_allclose(mlp.predict(x0[None], deterministic=True)[0][0], 0.4, atol=0.02)
    fit(mlp.policy, obs, labels, 300, 200, 3e-3, np.random.default_rng(0))
    np.testing.assert_allclose(mlp.predict(x0[None], deterministic=True)[0][0], 0.0, atol=0.02)
    lstm = _recurrent_student(env)
    episode = np.arange(200) // 20  # ten episodes of 20 steps, each all +0.5 or all -0.5
    fit_sequences(lstm.policy, obs, labels, episode, 400, 10, 3e-3, np.random.default_rng(0), weights)  # (full batches)
    a, _ = lstm.predict(x0[None], state=None, episode_start=np.array([True]), deterministic=True)
    np.testing.assert_allclose(a[0], 0.4, atol=0.03)


def test_near_labels_are_those_whose_newest_observation_has_a_sphere_within_the_threshold():
    from cc_rl.envs.layout import estimated_clearance_m
    from cc_rl.experiments.dagger import fresh_label_errors, label_weights

    obs, env = _observations_of("paper-body", 200)
    k = env.unwrapped.sim.max_obstacles
    c = estimated_clearance_m(obs, k)
    cut = float(np.median(c))
    cfg = DAggerConfig(near_weight=5.0, near_clearance_m=cut)
    w = label_weights(obs, cfg, 64, k)
    np.testing.assert_array_equal(w, np.where(c < cut, 5.0, 1.0))
    assert 0 < (w > 1).sum() < len(w)
    stacked = np.concatenate([np.zeros_like(obs), obs], axis=1)  # a history of 2: the newest frame decides
    np.testing.assert_array_equal(label_weights(stacked, cfg, 64, k), w)
    with pytest.raises(ValueError, match="near_weight"):
        DAggerConfig(near_weight=0.0)
    # the student's error on fresh labels: ConstantStudent against zero labels
    e = fresh_label_errors(ConstantStudent(), obs, np.zeros((len(obs), 3), np.float32), np.zeros(len(obs), np.int64), w > 1)
    assert e["fresh_loss"] == pytest.approx((0.09 + 0.04 + 0.01) / 3) == e["fresh_loss_near"]
    assert e["near_fraction"] == pytest.approx(np.mean(w > 1))


@pytest.mark.parametrize("teacher", ["mpc-oracle", "oracle"])
def test_a_privileged_teacher_on_envs_that_cannot_give_the_truth_is_refused_when_built(teacher):
    import gymnasium as gym

    import cc_rl

    batched = gym.make_vec(cc_rl.ENV_ID, num_envs=2)  # one object for two rows: no single env to read
    with pytest.raises(ValueError, match="single cc_rl envs"):
        dagger.make_teacher(teacher, [batched])
    with pytest.raises(ValueError, match="expected a cc_rl env"):
        dagger.make_teacher(teacher, [gym.make("Pendulum-v1")])
    assert dagger.make_teacher(teacher, [gym.make(cc_rl.ENV_ID)]).privileged  # (before any reset)
