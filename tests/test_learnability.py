"""cc_rl.experiments.learnability: the benchmark script end to end on a tiny budget, its verdict and its errors."""

import json
from pathlib import Path

import pytest

from cc_rl.experiments import learnability as L

ROOT = Path(__file__).resolve().parent.parent


def _stat(mean):
    return {"mean": mean, "ci_low": mean - 0.05, "ci_high": mean + 0.05, "n": 100}


def _report(base, agent):
    return {
        "base": {"success_rate": _stat(base[0]), "collision_rate": _stat(base[1])},
        "pooled_best": {"success_rate": _stat(agent[0]), "collision_rate": _stat(agent[1])},
        "agents": {"seed0_best": {}},
    }


def test_verdict_needs_a_quarter_fewer_collisions_at_equal_or_better_success():
    assert L.verdict(_report((0.2, 0.8), (0.2, 0.6)))["reached"]  # exactly a quarter, same success
    assert not L.verdict(_report((0.2, 0.8), (0.2, 0.61)))["reached"]  # just short of a quarter
    v = L.verdict(_report((0.2, 0.8), (0.19, 0.2)))
    assert not v["reached"] and not v["success_not_worse"] and v["relative_collision_cut"] == pytest.approx(0.75)
    assert not L.verdict({"base": _report((0.2, 0.8), (0, 0))["base"]})["reached"]  # no model


def test_summary_table_lists_the_default_first_then_the_ablations(tmp_path):
    for name, agent in (("ablation-gsde", (0.1, 0.7)), ("residual-ppo-tuned", (0.3, 0.4))):
        r = _report((0.2, 0.8), agent)
        r["verdict_best"] = L.verdict(r)
        (tmp_path / f"{name}.json").write_text(json.dumps(r))
    rows = L.summarize(tmp_path).splitlines()
    assert rows[2].startswith("| `residual-ppo-tuned`") and "reached" in rows[2] and "50 %" in rows[2]
    assert rows[3].startswith("| `ablation-gsde`") and "gSDE" in rows[3] and "not reached" in rows[3]


@pytest.mark.slow
def test_tiny_run_trains_evaluates_and_reports(tmp_path, cli):
    def learnability(*args):  # the tiny configuration: one seed, 8 envs, 4 test episodes
        tiny = ("--root", str(tmp_path), "--name", "tiny", "--seeds", "0", "--n-envs", "8", "--episodes", "4")
        return cli("-m", "cc_rl.experiments.learnability", *tiny, *args)

    ppo = ("-params", "n_steps:64", "batch_size:128", "n_epochs:1")
    out = learnability("--steps", "1024", "--eval-freq", "512", "--eval-episodes", "2", *ppo)
    assert out.returncode == 0, out.stderr + out.stdout
    rep = json.loads((tmp_path / "tiny" / "report.json").read_text())
    assert rep["base"]["episodes"] == 4 and {"seed0_best", "seed0_final"} <= set(rep["agents"])
    assert "verdict_best" in rep and ("NOT reached" in out.stdout or "REACHED" in out.stdout)
    assert (tmp_path / "tiny" / "ppo" / "random_residual_seed0" / "best_model.zip").is_file()
    again = learnability("--steps", "1024")
    assert again.returncode == 0 and "finished run found, not retrained" in again.stdout
    # --eval-only reports what the models were trained for, whatever --steps says
    only = learnability("--eval-only")
    trained = json.loads((tmp_path / "tiny" / "ppo" / "random_residual_seed0" / "config.json").read_text())["final_num_timesteps"]
    assert only.returncode == 0 and f", {trained:,} env steps per seed," in only.stdout, only.stdout
    assert json.loads((tmp_path / "tiny" / "report.json").read_text())["env_steps"] == {"seed0": trained}


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--base", "lqr"], "unknown base planner 'lqr'"),
        (["--ablation", "nope"], "unknown ablation 'nope'"),
        (["--residual-scale", "0"], "--residual-scale must be"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--scenario", "moon"], "unknown scenario 'moon'"),
    ],
)
def test_bad_input_is_one_line_and_nothing_runs(tmp_path, args, msg, capsys):
    from cc_rl.experiments.learnability import main

    assert main(["--root", str(tmp_path), *args]) == 2  # in process: python -m cc_rl.experiments.learnability's entry
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("algo, history", [("ppo", 4), ("ppo-lstm", 1)])
def test_memory_runs_are_tested_as_they_were_trained(tmp_path, algo, history):
    """A run trained with history:K sees its last K observations at test time too (before, its
    best model was refused for its observation shape), and a recurrent run carries its state."""
    import gymnasium as gym
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    import cc_rl
    from cc_rl.experiments.history import ObservationHistory

    env = gym.make(cc_rl.RESIDUAL_ENV_ID, scenario="random")
    if history > 1:
        env = ObservationHistory(env, history)
    cls, policy = (PPO, "MlpPolicy") if algo == "ppo" else (RecurrentPPO, "MlpLstmPolicy")
    model = cls(policy, env, n_steps=16, batch_size=16, seed=0, device="cpu")
    run_dir = tmp_path / algo / "random_residual_seed0"
    run_dir.mkdir(parents=True)
    model.save(run_dir / "best_model.zip")
    (run_dir / "config.json").write_text(json.dumps({"history": history, "hyperparams": {}}))
    args = L.build_parser().parse_args(["--algo", algo, "--seeds", "0", "--episodes", "3"])
    report = L.evaluate_all(args, [L.Run(0, run_dir, tmp_path / "log")])
    assert report["agents"]["seed0_best"]["episodes"] == 3 and report["base"]["episodes"] == 3
