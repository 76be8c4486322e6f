"""A training run is typed once (cc_rl.experiments.run): its flags, its argv, its defaults and its config.json."""

import dataclasses
import json
import random
from pathlib import Path

import pytest

from cc_rl.cli import UserError
from cc_rl.experiments.run import BENCHMARK, SavedRun, TrainRun, build_parser, parse_kv, yaml_flow

ROOT = Path(__file__).resolve().parent.parent


def _random_run(rng: random.Random) -> TrainRun:
    hp_values = [3e-4, 64, True, None, "true", "3", "1e-3", "dict(net_arch=[64, 64])", [256, 256], {"pi": [64], "vf": [64]}, "a b"]
    return TrainRun(
        algo=rng.choice(["ppo", "sac", "td3", "ppo-lag", "ppo-pid", "ppo-lstm"]),
        scenario=rng.choice(["random", "paper-body", "transient"]),
        residual=rng.random() < 0.5,
        n_timesteps=rng.choice([None, 1, 3_000_000]),
        seed=rng.randrange(1_000_000),
        log_folder=rng.choice(["logs", "runs/a b/c"]),
        conf_file=rng.choice([None, "configs/hyperparams/ppo.yml"]),
        hyperparams={f"k{i}": rng.choice(hp_values) for i in range(rng.randrange(4))},
        env_kwargs=rng.choice([{}, {"base_planner": "mpc:horizon_steps=40", "residual_scale": 2.0}, {"base_planner": "runs/x/model.zip"}]),
        n_envs=rng.choice([None, 1, 64]),
        cost_limit=rng.choice([None, 1.0, 2.5]),
        resume=rng.random() < 0.5,
        eval_freq=rng.choice([10_000, 0, -1, 500_000]),
        eval_episodes=rng.choice([20, 100]),
        save_freq=rng.choice([50_000, 0]),
        keep_checkpoints=rng.choice([3, 0]),
        progress=rng.random() < 0.5,
        num_threads=rng.choice([1, 2]),
        device="cpu",
        log_interval=rng.choice([-1, 5]),
        verbose=rng.choice([0, 1]),
    )


def test_to_flags_is_read_back_as_the_same_run():
    rng = random.Random(0)
    for _ in range(300):
        run = _random_run(rng)
        assert TrainRun.from_flags(run.to_flags()) == run, run.to_flags()


def test_to_flags_names_only_what_differs_from_the_defaults():
    assert TrainRun(algo="ppo").to_flags() == ["--algo", "ppo"]
    assert TrainRun(algo="sac", residual=False, seed=4).to_flags() == ["--algo", "sac", "--no-residual", "--seed", "4"]


def test_the_parser_and_the_fields_share_their_defaults():
    parsed = TrainRun.from_flags(["--algo", "ppo"])
    assert parsed == TrainRun(algo="ppo")
    ns = vars(build_parser().parse_args(["--algo", "ppo"]))
    assert set(ns) == {f.name for f in dataclasses.fields(TrainRun)}


def test_yaml_flow_quotes_only_what_yaml_would_read_otherwise():
    import yaml

    for v in ["mpc", "true", "3", "null", "", "a: b", "[1]", 1.5, [1, "x"], {"a": [1, 2]}, None, False]:
        assert yaml.safe_load(yaml_flow(v)) == v
    assert yaml_flow("mpc:horizon_steps=40") == "mpc:horizon_steps=40"


def test_key_value_flags_are_refused_in_one_line():
    with pytest.raises(UserError, match="expects key:value pairs"):
        parse_kv(["learning_rate"], "--hyperparams")
    with pytest.raises(UserError, match="empty key"):
        TrainRun.from_flags(["--algo", "ppo", "--env-kwargs", ":3"])


def test_a_run_names_its_algorithm():
    with pytest.raises(TypeError, match="algo"):
        TrainRun()  # type: ignore[call-arg]
    with pytest.raises(UserError, match="algo must be one of"):
        TrainRun(algo=None)  # type: ignore[arg-type]


def test_the_run_folder_is_train_py_layout():
    run = TrainRun(algo="PPO", scenario="transient", residual=False, seed=7, log_folder="out")
    assert run.run_dir == Path("out/ppo/transient_direct_seed7")


def test_the_sweep_and_learnability_default_to_the_benchmark_runs():
    from cc_rl.experiments import learnability
    from cc_rl.experiments.sweep.spec import DEFAULT_RUN

    assert (DEFAULT_RUN["steps"], DEFAULT_RUN["n_envs"], DEFAULT_RUN["eval_freq"], DEFAULT_RUN["eval_episodes"]) == (
        BENCHMARK.n_timesteps,
        BENCHMARK.n_envs,
        BENCHMARK.eval_freq,
        BENCHMARK.eval_episodes,
    )
    a = learnability.build_parser().parse_args([])
    assert (a.steps, a.n_envs, a.eval_freq, a.eval_episodes) == (
        BENCHMARK.n_timesteps,
        BENCHMARK.n_envs,
        BENCHMARK.eval_freq,
        BENCHMARK.eval_episodes,
    )


def test_a_sweep_run_is_a_train_run(tmp_path):
    from cc_rl.experiments.sweep.spec import DEFAULT_RUN, Run

    keys = {**DEFAULT_RUN, "base": "mpc", "residual_scale": 1.0, "hyperparams": {"n_steps": 64}, "cost_limit": 1, "save_freq": None}
    run = Run("g", 2, keys, tmp_path / "ppo" / "random_residual_seed2", tmp_path / "log").train_run()
    assert run.run_dir == tmp_path / "ppo" / "random_residual_seed2"
    assert run.env_kwargs == {"base_planner": "mpc", "residual_scale": 1.0} and run.hyperparams == {"n_steps": 64}
    assert run.save_freq == keys["eval_freq"] and run.cost_limit == 1.0 and isinstance(run.cost_limit, float)


def test_every_shipped_config_json_is_read_with_its_fields():
    paths = sorted(ROOT.glob("baselines/models*/*/config.json"))
    assert len(paths) > 20
    for p in paths:
        raw = json.loads(p.read_text())
        saved = SavedRun.read(p, require=("algo", "residual", "seed"))
        want = (raw["algo"].lower(), raw["residual"], raw["seed"], raw["scenario"])
        assert (saved.algo, saved.residual, saved.seed, saved.scenario) == want
        assert saved.history == raw.get("history", 1) and saved.is_dagger == ("dagger" in raw)
        assert saved.trained_steps == raw.get("final_num_timesteps", raw.get("n_timesteps"))
        assert saved.observation_shape == (None if "observation_shape" not in raw else tuple(raw["observation_shape"]))


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "is corrupt or lacks algo/residual"),
        ("[1, 2]", "is corrupt or lacks algo/residual"),
        ('{"algo": "ppo"}', "is corrupt or lacks algo/residual"),
        ('{"algo": "ppo", "residual": true, "dagger": 3}', "dagger must be a mapping"),
        ('{"algo": "ppo", "residual": true, "env_kwargs": [1]}', "env_kwargs must be a mapping"),
        ('{"algo": "ppo", "residual": true, "history": 0}', "history must be an int >= 1"),
        ('{"algo": "ppo", "residual": true, "final_num_timesteps": "many"}', "final_num_timesteps must be an integer"),
        ('{"algo": "ppo", "residual": true, "observation_shape": ["a"]}', "observation_shape must be a list of integers"),
    ],
)
def test_a_broken_config_json_is_named_in_one_line(tmp_path, content, message):
    p = tmp_path / "config.json"
    p.write_text(content)
    with pytest.raises(UserError, match=message) as e:
        SavedRun.read(p, require=("algo", "residual"))
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_train_writes_what_saved_run_reads(tmp_path):
    from cc_rl.experiments.train import resolve

    cfg = resolve(TrainRun(algo="ppo", scenario="paper-body", seed=5, n_timesteps=64, hyperparams={"history": 2}))
    p = tmp_path / "config.json"
    p.write_text(json.dumps(cfg))
    saved = SavedRun.read(p, require=("algo", "residual"))
    assert (saved.algo, saved.scenario, saved.seed, saved.history, saved.n_timesteps) == ("ppo", "paper-body", 5, 2, 64)
    assert saved.env_id == cfg["env_id"] and saved.hyperparams == cfg["hyperparams"]


def test_a_reader_asks_only_for_what_it_uses(tmp_path):
    p = tmp_path / "config.json"
    p.write_text('{"seed": 3, "final_num_timesteps": 600}')
    saved = SavedRun.read(p)
    assert (saved.algo, saved.residual, saved.seed, saved.trained_steps) == (None, None, 3, 600)


def test_a_run_trains_from_python_and_records_its_flags(tmp_path):
    from cc_rl.experiments.train import train

    run = TrainRun(
        algo="ppo",
        scenario="paper-body",
        n_timesteps=64,
        n_envs=1,
        eval_freq=0,
        save_freq=0,
        log_folder=str(tmp_path),
        verbose=0,
        hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1},
    )
    assert train(run) == 0
    saved = SavedRun.read(run.run_dir / "config.json", require=("algo", "residual"))
    assert saved.final_num_timesteps == 64 and saved.data["commands"] == ["python train.py " + " ".join(run.to_flags())]
    assert TrainRun.from_flags(saved.data["commands"][0].split()[2:]) == run
    with pytest.raises(UserError, match="already exists"):
        train(run)  # the same run again: refused, its folder untouched
    assert train(run.replace(resume=True, n_timesteps=96)) == 0
    assert SavedRun.read(run.run_dir / "config.json").final_num_timesteps == 96
