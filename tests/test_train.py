"""train.py: smoke training of each algo, checkpoint/tensorboard files, resume, reload determinism, CLI errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cc_rl.experiments.train as train
from cc_rl.experiments.run import TrainRun

ROOT = Path(__file__).resolve().parent.parent

FAST = {
    "sac": ["learning_starts:64", "batch_size:32", "buffer_size:2000", "policy_kwargs:{net_arch: [32, 32]}"],
    "td3": ["learning_starts:64", "batch_size:32", "buffer_size:2000", "policy_kwargs:{net_arch: [32, 32]}"],
    "ppo": ["n_steps:64", "batch_size:64", "n_epochs:2", "policy_kwargs:{net_arch: [32, 32], log_std_init: -1.6}"],
}
FAST["ppo-lag"] = FAST["ppo"]
FAST["ppo-lstm"] = ["n_steps:64", "batch_size:64", "n_epochs:2", "policy_kwargs:{net_arch: [32], lstm_hidden_size: 16, log_std_init: -1.6}"]


def _train(tmp: Path, algo: str, n: int, *extra: str, resume: bool = False, params: tuple = ()) -> int:
    argv = [
        "--algo",
        algo,
        "--scenario",
        "paper-tip",
        "-n",
        str(n),
        "--seed",
        "1",
        "-f",
        str(tmp),
        "--eval-freq",
        "128",
        "--eval-episodes",
        "2",
        "--save-freq",
        "128",
        "--env-kwargs",
        "max_episode_steps:100",
        "-v",
        "0",
        *extra,
    ]
    if algo in ("ppo", "ppo-lag", "ppo-lstm"):
        argv += ["--n-envs", "2"]
    argv += ["-params", *FAST[algo], *params]
    if resume:
        argv.append("--resume")
    return train.main(argv)


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo", "ppo-lag", "ppo-lstm"])
def test_smoke_train_writes_artifacts(tmp_path, algo):
    assert _train(tmp_path, algo, 256) == 0
    run = tmp_path / algo / "paper-tip_residual_seed1"
    for f in ("final_model.zip", "best_model.zip", "config.json", "evaluations.json"):
        assert (run / f).is_file(), f
    assert any(run.glob("checkpoints/rl_model_*_steps.zip"))
    if algo in ("sac", "td3"):
        assert any(run.glob("checkpoints/rl_model_replay_buffer_*_steps.pkl"))
    assert list(run.glob("tb/*/events.out.tfevents.*"))
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["residual"] is True and cfg["env_id"] == train.ENV_RESIDUAL
    assert cfg["final_num_timesteps"] >= 256 and cfg["commands"][0].startswith("python train.py")
    ev = json.loads((run / "evaluations.json").read_text())
    assert {"success_rate", "collision_rate", "mean_min_clearance_m", "timesteps"} <= set(ev[0])


def test_tensorboard_has_benchmark_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    assert _train(tmp_path, "sac", 256) == 0
    ev = next((tmp_path / "sac" / "paper-tip_residual_seed1" / "tb").glob("*"))
    acc = EventAccumulator(str(ev))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"eval/success_rate", "eval/collision_rate", "eval/mean_min_clearance_m"} <= tags


def test_resume_continues_step_count_and_buffer(tmp_path):
    from stable_baselines3 import SAC

    assert _train(tmp_path, "sac", 256) == 0
    run = tmp_path / "sac" / "paper-tip_residual_seed1"
    assert _train(tmp_path, "sac", 384, resume=True) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["final_num_timesteps"] == 384 and len(cfg["commands"]) == 2
    m = SAC.load(str(run / "final_model.zip"), device="cpu")
    assert m.num_timesteps == 384
    m.load_replay_buffer(str(run / "checkpoints" / "rl_model_replay_buffer_384_steps.pkl"))
    assert m.replay_buffer.size() == 384  # 256 from the first session + 128 new: the buffer was resumed
    # without --resume the existing run is refused
    assert _train(tmp_path, "sac", 384) == 2


def test_reloaded_model_gives_identical_actions(tmp_path):
    from stable_baselines3 import TD3

    assert _train(tmp_path, "td3", 192) == 0
    run = tmp_path / "td3" / "paper-tip_residual_seed1"
    a = TD3.load(str(run / "final_model.zip"), device="cpu")
    b = TD3.load(str(run / "checkpoints" / "rl_model_192_steps.zip"), device="cpu")
    obs = np.random.default_rng(0).uniform(-0.1, 0.1, size=(16, a.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(a.predict(obs, deterministic=True)[0], b.predict(obs, deterministic=True)[0])
    a.save(str(tmp_path / "again.zip"))
    c = TD3.load(str(tmp_path / "again.zip"), device="cpu")
    np.testing.assert_array_equal(a.predict(obs, deterministic=True)[0], c.predict(obs, deterministic=True)[0])


def test_residual_traps_zero_init_and_policy_warmup():
    """Untrained residual agent = planner (zero residual); warm-up actions are small, not uniform."""
    from stable_baselines3.common.env_util import make_vec_env

    cfg = train.resolve(TrainRun(algo="sac", scenario="paper-tip"))
    cfg["hyperparams"].update(buffer_size=1000)
    vec = make_vec_env(train.make_env_fn(cfg["env_id"], "paper-tip", {}), n_envs=1, seed=0)
    model = train.build_model(cfg, vec, Path("/tmp/unused_tb"), 0)
    obs = vec.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], np.zeros((1, 3), dtype=np.float32))
    model._last_obs = obs
    assert model.num_timesteps < model.learning_starts
    acts = np.array([model._sample_action(model.learning_starts, None, 1)[0][0] for _ in range(200)])
    assert np.abs(acts).mean() < 0.3  # uniform on [-1, 1] would give 0.5
    vec.close()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--algo", "dqn"], "unknown algo"),
        (["--algo", "sac", "--scenario", "moon"], "unknown scenario"),
        (["--algo", "sac", "--seed", "20000000"], "training seed"),
        (["--algo", "sac", "-conf", "/nonexistent.yml"], "not found"),
        (["--algo", "sac", "-params", "learning_startz"], "key:value"),
        (["--algo", "sac", "--resume", "-f", "no_such_run"], "no run to resume"),
        (["--algo", "ppo", "-n", "0"], "-n/--n-timesteps must be >= 1, got 0"),  # not silently the YAML's 3M
        (["--algo", "ppo", "-n", "-5"], "-n/--n-timesteps must be >= 1, got -5"),
        (["--algo", "ppo", "--n-envs", "0"], "--n-envs must be >= 1, got 0"),
        (["--algo", "ppo", "-params", "obs_ablation:nope"], "obs_ablation must be one of ['raw']"),
        (["--algo", "ppo", "-params", "learning_rate:abc"], "hyperparameter learning_rate must be a finite number, got 'abc'"),
        (["--algo", "ppo", "-params", "n_epochs:-5"], "hyperparameter n_epochs must be in [1, inf), got -5"),
        (["--algo", "ppo", "-params", "gamma:5"], "hyperparameter gamma must be in (0.0, 1.0], got 5"),
        (["--algo", "ppo", "-params", "n_steps:2.5"], "hyperparameter n_steps must be an integer, got 2.5"),
        (["--algo", "ppo", "-params", "ent_coef:auto"], "ent_coef must be a number >= 0, got 'auto'"),
        (["--algo", "sac", "-params", "gradient_steps:0"], "gradient_steps must be an integer >= 1, or -1"),
        (["--algo", "ppo", "--device", "tpu9"], "--device 'tpu9' is not a torch device"),
        (["--algo", "ppo", "--env-kwargs", "residual_scale:0"], "residual_scale must be None or a finite number > 0, got 0"),
        (["--algo", "ppo", "--env-kwargs", "tip_noise_std:0.1"], "unknown config key(s) ['tip_noise_std']"),
        (["--algo", "ppo", "-params", "policy_kwargs:dict(net_arch=["], "cannot parse policy_kwargs"),
        (["--algo", "ppo", "-params", "learnin_rate:0.1"], "unknown hyperparameter(s) ['learnin_rate'] for ppo"),
        (["--algo", "ppo", "--no-residual", "-params", "bc_warmstart:{planner: tuned, stepz: 3}"], "unknown bc_warmstart key(s) ['stepz']"),
    ],
)
def test_cli_bad_input_one_line(args, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # (the default -f logs is relative: under the test's own folder)
    assert train.main(args) != 0  # in this process: train.py's main, as the entry point runs it (below)
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []  # a start that fails leaves no folder behind


def test_the_train_py_entry_point_reports_bad_input_in_one_line(tmp_path, cli):
    r = cli("train.py", "--algo", "ppo", "-params", "learning_rate:abc", cwd=tmp_path)
    assert r.returncode == 2 and "hyperparameter learning_rate must be a finite number" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and list(tmp_path.iterdir()) == []


def test_a_failed_start_inside_an_existing_log_folder_removes_only_its_own_run(tmp_path):
    other = tmp_path / "ppo" / "random_residual_seed7"
    other.mkdir(parents=True)
    assert _train(tmp_path, "ppo", 128, params=("learning_rate:abc",)) == 2  # refused after the lock was taken
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == ["ppo", "ppo/random_residual_seed7"]


def test_a_finished_run_leaves_no_lock(tmp_path):
    assert _train(tmp_path, "ppo", 128) == 0
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    assert (run / "final_model.zip").is_file() and not (run / ".lock").exists()


def test_training_envs_use_the_batched_adapter_for_several_envs():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cc_rl.experiments.sb3_vec_env import CCRLVecEnv

    cfg = {"env_id": train.ENV_RESIDUAL, "scenario": "paper-tip", "env_kwargs": {}, "seed": 3}
    fn = train.make_env_fn(cfg["env_id"], cfg["scenario"], {})
    many = train.make_training_vec_env({**cfg, "n_envs": 4}, fn)
    one = train.make_training_vec_env({**cfg, "n_envs": 1}, fn)
    assert isinstance(many, CCRLVecEnv) and many.num_envs == 4
    assert isinstance(one, DummyVecEnv) and one.num_envs == 1
    # the first env of the batch sees the same episode as the single training env (both seeded 3)
    np.testing.assert_allclose(many.reset()[0], one.reset()[0], rtol=0, atol=0)


def test_behaviour_cloning_warm_start_makes_the_direct_agent_imitate_the_planner():
    """bc_warmstart: the untrained direct PPO actor is far from the tuned planner, the cloned one close
    to it on fresh observations (not those it was fitted on)."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    from cc_rl import ENV_ID
    from cc_rl.experiments.sb3 import behaviour_clone
    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env
    from cc_rl.policies import make_policy

    make = lambda seed: make_sb3_vec_env(ENV_ID, n_envs=8, seed=seed, scenario="random")  # noqa: E731
    model = PPO("MlpPolicy", make(0), seed=0, policy_kwargs={"net_arch": [64, 64]}, device="cpu")
    env = gym.make(ENV_ID, scenario="random")
    planner = make_policy("tuned", env)
    obs = []
    o, _ = env.reset(seed=777)
    for t in range(300):
        obs.append(o)
        o, _, te, tr, _ = env.step(planner.predict(o)[0])
        if te or tr:
            o, _ = env.reset(seed=778 + t)
    obs = np.array(obs)
    target = planner.predict(obs)[0]

    def gap():
        return float(np.mean((model.predict(obs, deterministic=True)[0] - target) ** 2))

    before = gap()
    res = behaviour_clone(model, lambda: make(1), planner="tuned", n_steps=16000, epochs=20, seed=0)
    assert res["mse_after"] < 0.2 * res["mse_before"]
    assert gap() < 0.5 * before and gap() < 0.04
    with pytest.raises(ValueError, match="DIRECT"):
        behaviour_clone(model, lambda: make_sb3_vec_env("cc_rl/TendonArmAvoidResidual-v1", n_envs=2, seed=0), n_steps=10)


def test_ppo_resume_restores_the_reward_normaliser(tmp_path, capsys):
    """normalize_reward (the PPO default): its statistics are saved with every checkpoint and a resume
    continues from them instead of starting afresh."""
    import pickle

    assert _train(tmp_path, "ppo", 256) == 0
    ckpt = tmp_path / "ppo" / "paper-tip_residual_seed1" / "checkpoints"
    first = sorted(ckpt.glob("rl_model_vecnormalize_*_steps.pkl"))
    assert first, list(ckpt.iterdir())
    n_first = pickle.loads(first[-1].read_bytes()).ret_rms.count
    capsys.readouterr()
    assert _train(tmp_path, "ppo", 512, resume=True) == 0
    assert "start afresh" not in capsys.readouterr().err
    last = max(ckpt.glob("rl_model_vecnormalize_*_steps.pkl"), key=lambda p: int(p.name.split("_")[3]))
    assert pickle.loads(last.read_bytes()).ret_rms.count > n_first + 200  # continued, not restarted


def test_a_misspelt_hyperparameter_section_is_an_error_naming_it(tmp_path, capsys):
    conf = tmp_path / "ppo.yml"
    conf.write_text(
        (train.DEFAULT_CONF_DIR / "ppo.yml").read_text().replace("cc_rl/TendonArmAvoidResidual-v1:", "cc_rl/TendonArmAvoidResidual-v2:")
    )
    assert train.main(["--algo", "ppo", "-conf", str(conf), "-f", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err
    assert "unknown section(s) ['cc_rl/TendonArmAvoidResidual-v2']" in err and len(err.strip().splitlines()) == 1


def test_resume_keeps_the_validation_history_and_the_best_score(tmp_path):
    """Issue: a resume erased evaluations.json and could replace best_model.zip with a worse model."""
    from cc_rl.experiments.sb3 import BenchmarkEvalCallback

    assert _train(tmp_path, "ppo", 256) == 0
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    before = json.loads((run / "evaluations.json").read_text())
    assert [h["timesteps"] for h in before] == [128, 256]
    assert _train(tmp_path, "ppo", 512, resume=True) == 0
    after = json.loads((run / "evaluations.json").read_text())
    assert after[: len(before)] == before  # the history is kept as it was
    assert [h["timesteps"] for h in after] == [128, 256, 384, 512]  # the schedule continues: no evaluation at once

    # the best score of the earlier history survives: a worse evaluation after the resume saves nothing
    class Model:
        num_timesteps = 256

    cb = BenchmarkEvalCallback(lambda: [], [0], eval_freq=128, best_model_save_path=str(tmp_path / "b"), log_path=str(run))
    cb.model = Model()
    cb._init_callback()
    best = max((h["success_rate"] - h["collision_rate"], h["mean_reward"]) for h in before)
    assert cb.best_score == best and cb.last_eval_step == 256 and len(cb.history) == 2


def test_a_validation_lost_to_a_kill_is_run_again_on_resume(tmp_path):
    """Issue: a kill during the validation at a checkpoint step left that step unvalidated for good
    (the checkpoint callback runs first, and the resumed step counted as validated)."""
    assert _train(tmp_path, "ppo", 256) == 0
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    hist = json.loads((run / "evaluations.json").read_text())
    (run / "evaluations.json").write_text(json.dumps(hist[:1]))  # as after a kill during the validation at 256
    assert _train(tmp_path, "ppo", 512, resume=True) == 0
    steps = [h["timesteps"] for h in json.loads((run / "evaluations.json").read_text())]
    assert steps[0] == 128 and 256 <= steps[1] < 384 and steps[2:] == [384, 512]


@pytest.mark.parametrize("damage", ["{}", '[{"timesteps": 1', "[1, 2]"])
def test_a_damaged_validation_history_is_kept_aside_and_said_not_overwritten(tmp_path, capsys, damage):
    assert _train(tmp_path, "ppo", 256) == 0
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    (run / "evaluations.json").write_text(damage)
    assert _train(tmp_path, "ppo", 384, resume=True) == 0
    assert (run / "evaluations.json.damaged-1").read_text() == damage
    assert "evaluations.json is damaged" in capsys.readouterr().err
    assert [h["timesteps"] for h in json.loads((run / "evaluations.json").read_text())][-1] == 384


# A trainer that is killed (SIGKILL) half-way through writing the replay buffer of its k-th checkpoint:
# the first half of the file is on disk, then the process dies, as on a crash or an OOM kill.
_KILLED_MID_CHECKPOINT = """
import os, signal, sys
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from cc_rl.experiments.train import main

k, calls, save = int(sys.argv[1]), [], OffPolicyAlgorithm.save_replay_buffer
def dying_save(self, path):
    calls.append(path)
    save(self, path)
    if len(calls) == k:
        os.truncate(path, os.path.getsize(path) // 2)
        os.kill(os.getpid(), signal.SIGKILL)
OffPolicyAlgorithm.save_replay_buffer = dying_save
sys.exit(main(sys.argv[2:]))
"""


def test_a_kill_during_a_checkpoint_write_resumes_from_the_previous_complete_one(tmp_path, cli):
    """Issue: a truncated replay buffer broke every --resume (UnpicklingError), and nothing was pruned."""
    import hashlib

    argv = [
        "--algo",
        "sac",
        "--scenario",
        "paper-tip",
        "-n",
        "640",
        "--seed",
        "1",
        "-f",
        str(tmp_path),
        "--eval-freq",
        "128",
        "--eval-episodes",
        "2",
        "--save-freq",
        "128",
        "--keep-checkpoints",
        "2",
        "--env-kwargs",
        "max_episode_steps:100",
        "-v",
        "0",
        "-params",
        *FAST["sac"],
    ]
    killed = subprocess.run(
        [sys.executable, "-c", _KILLED_MID_CHECKPOINT, "3", *argv], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert killed.returncode == -9, killed.stderr[-2000:]
    ckpt = tmp_path / "sac" / "paper-tip_residual_seed1" / "checkpoints"
    run = ckpt.parent
    assert sorted(p.name for p in ckpt.glob("rl_model_*_steps.zip")) == ["rl_model_128_steps.zip", "rl_model_256_steps.zip"]
    assert list(ckpt.glob(".tmp*")), "the interrupted write left its temporary file (and nothing under the final name)"
    history = json.loads((run / "evaluations.json").read_text())
    best = hashlib.sha256((run / "best_model.zip").read_bytes()).hexdigest()
    best_score = json.loads((run / "best_model_score.json").read_text())
    assert [h["timesteps"] for h in history] == [128, 256]

    r = cli("train.py", *argv, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "from rl_model_256_steps.zip (the newest complete checkpoint" in r.stdout  # says which
    assert "removed .tmp" in r.stderr and not list(ckpt.glob(".tmp*"))
    assert json.loads((run / "config.json").read_text())["final_num_timesteps"] == 640  # 384 - 256 = one interval redone
    after = json.loads((run / "evaluations.json").read_text())
    assert after[:2] == history and [h["timesteps"] for h in after] == [128, 256, 384, 512, 640]
    new_score = json.loads((run / "best_model_score.json").read_text())
    if new_score == best_score:  # not beaten after the resume: the very same file
        assert hashlib.sha256((run / "best_model.zip").read_bytes()).hexdigest() == best
    else:  # replaced only by a better validation score
        s = lambda h: (h["success_rate"] - h["collision_rate"], h["mean_reward"])  # noqa: E731
        assert s(new_score) > s(best_score) and {k: v for k, v in new_score.items() if k != "best_model_sha256"} in after[2:]
        assert new_score["best_model_sha256"] == hashlib.sha256((run / "best_model.zip").read_bytes()).hexdigest()
    # the newest K=2 complete checkpoints are kept, companions included
    assert sorted(p.name for p in ckpt.iterdir()) == [
        "rl_model_512_steps.zip",
        "rl_model_640_steps.zip",
        "rl_model_replay_buffer_512_steps.pkl",
        "rl_model_replay_buffer_640_steps.pkl",
    ]


def test_resume_skips_a_damaged_checkpoint_and_says_why(tmp_path):
    from stable_baselines3 import SAC

    from cc_rl.experiments.checkpoints import load_newest

    assert _train(tmp_path, "sac", 256) == 0
    ckpt = tmp_path / "sac" / "paper-tip_residual_seed1" / "checkpoints"
    rb = ckpt / "rl_model_replay_buffer_256_steps.pkl"
    rb.write_bytes(rb.read_bytes()[:1000])  # cut short some other way than a kill (e.g. a full disk)
    model, _, steps, skipped = load_newest(SAC, ckpt, None, off_policy=True, device="cpu")
    assert steps == 128 and model.num_timesteps == 128
    assert len(skipped) == 1 and skipped[0].startswith("rl_model_256_steps.zip: ")


@pytest.mark.parametrize("folder", ["file", "readonly"])
def test_an_unwritable_log_folder_is_refused_before_training(tmp_path, folder, cli):
    import os

    if folder == "file":
        (tmp_path / "f").write_text("")
        target = tmp_path / "f" / "logs"  # cannot be created: its parent is a file
    else:
        target = tmp_path / "ro"
        target.mkdir()
        os.chmod(target, 0o555)
        if os.access(target, os.W_OK):
            pytest.skip("running as a user who can write anywhere (root)")
    r = cli("train.py", "--algo", "ppo", "-f", str(target), "-n", "64")
    assert r.returncode == 2 and r.stderr.startswith(f"error: output folder {target} is not writable") and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "content, needle",
    [
        (bytes(range(128, 256)) * 8, "is not a text file (not UTF-8); expected YAML"),
        (b"default: [1, 2\n", "is not valid YAML: while parsing a flow sequence"),
    ],
)
def test_a_hyperparameter_file_that_is_not_yaml_is_one_line(tmp_path, content, needle, capsys):
    conf = tmp_path / "ppo.yml"
    conf.write_bytes(content)
    assert train.main(["--algo", "ppo", "-conf", str(conf), "-f", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "logs" / "ppo").exists()


def test_a_scenario_file_that_is_not_yaml_is_a_value_error_naming_it(tmp_path):
    from cc_rl.scenarios import load_scenario

    f = tmp_path / "s.yaml"
    f.write_bytes(bytes(range(128, 256)))
    with pytest.raises(ValueError, match=r"scenario file .*s\.yaml is not a text file"):
        load_scenario(f)


def test_a_second_trainer_on_the_same_run_is_refused_while_the_first_holds_it(tmp_path, cli):
    from cc_rl.experiments.checkpoints import RunLock

    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    held = RunLock(run)  # this process plays the first trainer
    r = cli("train.py", "--algo", "ppo", "--scenario", "paper-tip", "--seed", "1", "-n", "64", "-f", str(tmp_path))
    assert r.returncode == 2 and f"run folder {run} is in use by another trainer (pid " in r.stderr and "Traceback" not in r.stderr
    del held


def test_a_resume_sets_aside_the_checkpoints_it_passed_over_and_prunes_orphans(tmp_path):
    from cc_rl.experiments.checkpoints import prune

    assert _train(tmp_path, "sac", 384) == 0
    ckpt = tmp_path / "sac" / "paper-tip_residual_seed1" / "checkpoints"
    (ckpt / "rl_model_384_steps.zip").write_bytes(b"not a zip")  # damaged newest set
    (ckpt / "rl_model_replay_buffer_100_steps.pkl").write_bytes(b"orphan")  # a companion whose zip never came
    assert _train(tmp_path, "sac", 512, resume=True) == 0
    assert (ckpt / "skipped" / "rl_model_384_steps.zip").read_bytes() == b"not a zip"
    # resumed from 256, wrote a good 384 and 512; the newest 3 kept
    assert sorted(p.name for p in ckpt.glob("rl_model_*_steps.zip")) == [
        "rl_model_256_steps.zip",
        "rl_model_384_steps.zip",
        "rl_model_512_steps.zip",
    ]
    assert (ckpt / "rl_model_384_steps.zip").read_bytes() != b"not a zip"
    prune(ckpt, 2)
    names = sorted(p.name for p in ckpt.glob("rl_model_*"))
    assert "rl_model_replay_buffer_100_steps.pkl" not in names and len([n for n in names if n.endswith(".zip")]) == 2


def test_a_recurrent_agent_is_evaluated_with_its_hidden_state_carried_and_reset_per_episode(tmp_path):
    """run_episodes hands RecurrentPPO its state back each step and restarts it at each episode: the
    records equal a hand loop doing so, and differ from one that forgets the state every step."""
    import gymnasium as gym
    from sb3_contrib import RecurrentPPO

    from cc_rl import RESIDUAL_ENV_ID
    from cc_rl.metrics import EpisodeAccumulator
    from cc_rl.rollout import run_episodes

    assert _train(tmp_path, "ppo-lstm", 128) == 0
    model = RecurrentPPO.load(str(tmp_path / "ppo-lstm" / "paper-tip_residual_seed1" / "final_model.zip"), device="cpu")
    kw = dict(scenario="paper-body", max_episode_steps=60)
    envs = [gym.make(RESIDUAL_ENV_ID, **kw) for _ in range(2)]
    seeds = [10, 11, 12]
    recs = run_episodes(envs, model, seeds)

    def by_hand(seed, keep_state):
        env = gym.make(RESIDUAL_ENV_ID, **kw)
        o, _ = env.reset(seed=seed)
        acc, state, start = EpisodeAccumulator(env.unwrapped.arm.dt_s, env.unwrapped.task.goal_tolerance_m), None, True
        while True:
            a, new = model.predict(o[None], state=state, episode_start=np.array([start]), deterministic=True)
            state, start = (new if keep_state else None), not keep_state
            o, r, term, trunc, info = env.step(a[0])
            acc.add(info, float(r))
            if term or trunc:
                return acc.record()

    # (torch runs a batch of 2 and a batch of 1 in other float orders: equal to float32 rounding)
    for rec, seed in zip(recs, seeds):
        want = by_hand(seed, keep_state=True)
        assert rec["return"] == pytest.approx(want["return"], rel=1e-6)
        assert rec["min_clearance_m"] == pytest.approx(want["min_clearance_m"], rel=1e-6, abs=1e-9)
    forgetful = [by_hand(s, keep_state=False)["return"] for s in seeds]
    # the state matters (far beyond that rounding), so carrying it is tested
    assert max(abs(f - r["return"]) for f, r in zip(forgetful, recs)) > 1e-3


def test_the_history_hyperparameter_trains_on_stacked_observations_and_evaluates(tmp_path):
    from cc_rl.experiments import evaluate

    assert _train(tmp_path, "ppo", 128, params=("history:3",)) == 0
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["history"] == 3 and cfg["observation_shape"] == [3 * 67]
    args = ["--policy", str(run / "final_model.zip"), "--scenario", "paper-body", "--episodes", "2", "--no-plots", "--bootstrap", "20"]
    assert evaluate.main([*args, "--out", str(tmp_path / "ev"), "--compare", "none"]) == 0


@pytest.mark.parametrize("value", ["0", "2.5", "true"])
def test_a_history_below_one_or_not_an_int_is_refused_before_training(tmp_path, value):
    assert _train(tmp_path, "ppo", 128, params=(f"history:{value}",)) == 2
    assert not (tmp_path / "ppo").exists()


def test_help_shows_the_defaults(cli):
    out = cli("train.py", "--help").stdout
    for want in ("(default: random)", "(default: logs)", "(default: 0)", "(default: cpu)"):
        assert want in " ".join(out.split()), want


def test_a_step_count_that_is_not_whole_rollouts_is_said_to_be_rounded(tmp_path, capsys):
    assert _train(tmp_path, "ppo", 100) == 0  # 2 envs x 64 steps per rollout
    err = " ".join(capsys.readouterr().err.split())
    assert "n_envs x n_steps = 128 env steps, so the 100 steps asked for become 128" in err
    cfg = json.loads((tmp_path / "ppo" / "paper-tip_residual_seed1" / "config.json").read_text())
    assert cfg["final_num_timesteps"] == 128


def test_zoo_style_policy_kwargs_strings_are_read_as_data():
    import torch as th

    got = train._policy_kwargs("dict(net_arch=dict(pi=[64, 64], vf=[32]), activation_fn=nn.ReLU, log_std_init=-1.5, ortho_init=False)")
    assert got == {"net_arch": {"pi": [64, 64], "vf": [32]}, "activation_fn": th.nn.ReLU, "log_std_init": -1.5, "ortho_init": False}
    assert train._policy_kwargs({"activation_fn": "Tanh"})["activation_fn"] is th.nn.Tanh


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os').system('touch {marker}')",
        "dict(a=().__class__.__base__.__subclasses__())",
        "dict(net_arch=[64] * 2)",
        "dict(activation_fn=nn.functional.relu)",
        "dict(x=open('{marker}', 'w'))",
    ],
)
def test_a_policy_kwargs_string_that_is_code_is_refused_and_never_run(text, tmp_path):
    marker = tmp_path / "ran"
    with pytest.raises(train.UserError, match="policy_kwargs"):
        train._policy_kwargs(text.format(marker=marker))
    assert not marker.exists()


@pytest.mark.parametrize("content", ["{}", "[1, 2]", '{"algo": "ppo"}'])
def test_resume_of_a_config_that_is_not_a_run_is_one_line(tmp_path, content, capsys):
    run = tmp_path / "ppo" / "paper-tip_residual_seed1"
    run.mkdir(parents=True)
    (run / "config.json").write_text(content)
    assert _train(tmp_path, "ppo", 128, resume=True) == 2
    assert "is not a train.py run configuration" in capsys.readouterr().err
    assert (run / "config.json").read_text() == content  # nothing rewritten
