"""cc_rl.experiments.sweep: a grid of train.py runs and their evaluation as Ray tasks, on an embedded Ray and on a
two-node cluster; interrupted runs resume; Optuna's search writes a file train.py reads; bad specs fail
before anything starts."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("optuna")

from cc_rl.experiments.sweep.command import main as sweep_main  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
TINY = {
    "algo": "ppo",
    "scenario": "random",
    "steps": 512,
    "n_envs": 4,
    "eval_freq": 256,
    "eval_episodes": 2,
    "hyperparams": {"n_steps": 64, "batch_size": 128, "n_epochs": 1},
}


def write_spec(path: Path, root: Path, **sections) -> Path:
    import yaml

    path.write_text(yaml.safe_dump({"root": str(root), "defaults": TINY, **sections}, sort_keys=False))
    return path


GRID = {
    "groups": [{"name": "ppo-{base}", "grid": {"base": ["tuned", "paper"]}, "seeds": [0, 1]}],
    "evaluation": {"scenarios": ["random"], "episodes": 2, "baselines": ["tuned"], "args": ["--no-plots"]},
}
GRID_DIRS = [f"ppo-{b}/ppo/random_residual_seed{k}" for b in ("tuned", "paper") for k in (0, 1)]


def check_grid(root: Path) -> dict:
    """Every model of the 2 x 2 grid, its config, and the evaluation table over all of them."""
    for d in GRID_DIRS:
        run = root / d
        assert (run / "final_model.zip").is_file() and (run / "best_model.zip").is_file(), d
        cfg = json.loads((run / "config.json").read_text())
        assert cfg["algo"] == "ppo" and cfg["n_timesteps"] == 512 and cfg["final_num_timesteps"] >= 512
        assert cfg["env_kwargs"]["base_planner"] == d.split("/")[0].removeprefix("ppo-")
    with open(root / "evaluation-grid" / "episodes.csv", newline="") as f:
        pol = [r["policy"] for r in csv.DictReader(f)]
    assert len(pol) == 5 * 2  # tuned + 4 models, 2 episodes each, each model under its group's name
    assert sorted(set(pol)) == sorted(["tuned"] + [f"ppo-{b}[random,s{k},best]" for b in ("tuned", "paper") for k in (0, 1)])
    manifest = json.loads((root / "sweep-grid.json").read_text())
    assert {k: v["status"] for k, v in manifest["runs"].items()} == {d: "finished" for d in GRID_DIRS}
    assert manifest["evaluation"]["rc"] == 0
    return manifest


@pytest.mark.slow
def test_grid_on_embedded_ray_trains_every_run_then_evaluates_and_skips_finished_work(tmp_path, capsys):
    root = tmp_path / "grid"
    spec = write_spec(tmp_path / "grid.yaml", root, **GRID)
    assert sweep_main([str(spec), "--num-cpus", "2"]) == 0
    check_grid(root)
    out = capsys.readouterr().out
    assert len(re.findall(r"random_residual_seed\d: done in ", out)) == 4 and "evaluation: done" in out
    stamps = {d: (root / d / "final_model.zip").stat().st_mtime_ns for d in GRID_DIRS}
    csv = (root / "evaluation-grid" / "episodes.csv").read_bytes()
    assert sweep_main([str(spec), "--num-cpus", "2"]) == 0  # the same command again: nothing to do
    out = capsys.readouterr().out
    assert out.count("finished, skipped") == 4 and "evaluation: up to date, skipped" in out
    assert {d: (root / d / "final_model.zip").stat().st_mtime_ns for d in GRID_DIRS} == stamps
    assert (root / "evaluation-grid" / "episodes.csv").read_bytes() == csv

    # the spec now asks more steps of one group: its runs continue from their checkpoints, the others stay
    longer = {
        **GRID,
        "groups": [{**GRID["groups"][0], "grid": {"base": ["tuned"]}, "steps": 768}, {**GRID["groups"][0], "grid": {"base": ["paper"]}}],
    }
    spec = write_spec(tmp_path / "grid.yaml", root, **longer)
    history = {d: len(json.loads((root / d / "evaluations.json").read_text())) for d in GRID_DIRS}
    assert sweep_main([str(spec), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert re.findall(r"^(\w+)[^\n]*? ppo-(\w+)/", out, re.M) == [("extend", "tuned")] * 2 + [("finished", "paper")] * 2
    assert out.count("extend 512 -> 768 ") == 2
    assert sweep_main([str(spec), "--num-cpus", "2"]) == 0
    for d in GRID_DIRS:
        cfg = json.loads((root / d / "config.json").read_text())
        grown = len(json.loads((root / d / "evaluations.json").read_text())) - history[d]
        if d.startswith("ppo-tuned"):  # the same run, 256 steps longer: one more validation, two commands
            assert cfg["final_num_timesteps"] >= 768 and grown == 1 and cfg["commands"][-1].endswith("--resume")
        else:
            assert cfg["final_num_timesteps"] < 768 and grown == 0
            assert (root / d / "final_model.zip").stat().st_mtime_ns == stamps[d]


def test_the_state_of_a_run_folder_decides_what_the_sweep_does_with_it(tmp_path):
    from cc_rl.experiments.sweep.spec import run_state

    def run(name, config=None, final=False, saved=()):
        d = tmp_path / name
        (d / "checkpoints").mkdir(parents=True)
        if config is not None:
            (d / "config.json").write_text(config if isinstance(config, str) else json.dumps(config))
        if final:
            (d / "final_model.zip").write_bytes(b"PK")
        for n in saved:
            (d / "checkpoints" / f"rl_model_{n}_steps.zip").write_bytes(b"PK")
        return d

    trained = {"n_timesteps": 600, "final_num_timesteps": 608}
    assert run_state(tmp_path / "nothing", 600) == "new"
    assert run_state(run("empty"), 600) == "abandoned"
    assert run_state(run("cut", trained, saved=[300]), 600) == "interrupted"
    done = run("done", trained, final=True, saved=[500, 608])
    assert [run_state(done, n) for n in (600, 608, 1200)] == ["finished", "finished", "extend"]
    # a longer run that cannot be continued from its final model's length is left alone, and named so
    assert run_state(run("older", trained, final=True, saved=[300]), 1200) == "short"
    assert run_state(run("none", trained, final=True), 1200) == "short"
    for i, bad in enumerate(("[]", "null", "{not json", {"final_num_timesteps": "many"})):
        assert run_state(run(f"bad{i}", bad, final=True, saved=[600]), 1200) == "short"
    assert run_state(run("only-final", {"final_num_timesteps": 608}, final=True, saved=[608]), 1200) == "extend"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.2", 0))
        return s.getsockname()[1]


def _ray_cli() -> str:
    return str(Path(PY).with_name("ray"))


@pytest.mark.slow
def test_same_grid_on_a_two_node_cluster_runs_tasks_on_both_nodes(tmp_path):
    """A head and a second node with its own CPU, both on loopback (127.0.0.2: Ray rewrites 127.0.0.1 to
    the machine's address); the test stops both nodes itself."""
    port = _free_port()
    addr = f"127.0.0.2:{port}"
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_AUTH_TOKEN_PATH": str(tmp_path / "token"),
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    (tmp_path / "token").write_text(os.urandom(32).hex())
    # Ray's sockets live in its temp dir: a short path, since a Unix socket path has at most 107 bytes
    ray_tmp = Path(tempfile.mkdtemp(prefix="ccrl-ray-", dir="/tmp"))
    common = ["--node-ip-address=127.0.0.2", "--num-cpus=1", "--block", "--disable-usage-stats", f"--temp-dir={ray_tmp}"]
    logs = [open(tmp_path / f"node{i}.log", "w") for i in range(2)]
    nodes = [
        subprocess.Popen(
            [_ray_cli(), "start", "--head", f"--port={port}", "--include-dashboard=false", *common],
            env=env,
            start_new_session=True,
            stdout=logs[0],
            stderr=subprocess.STDOUT,
        )
    ]
    try:
        for _ in range(600):
            try:
                socket.create_connection(("127.0.0.2", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        assert nodes[0].poll() is None, (tmp_path / "node0.log").read_text()[-2000:]
        nodes.append(
            subprocess.Popen(
                [_ray_cli(), "start", f"--address={addr}", *common],
                env=env,
                start_new_session=True,
                stdout=logs[1],
                stderr=subprocess.STDOUT,
            )
        )
        root = tmp_path / "grid"
        spec = write_spec(tmp_path / "grid.yaml", root, **GRID)
        code = (
            "import ray, sys, time\n"
            f"ray.init(address='{addr}', logging_level='ERROR')\n"
            "for _ in range(600):\n"
            "    if sum(n['Alive'] for n in ray.nodes()) >= 2: sys.exit(0)\n"
            "    time.sleep(0.5)\n"
            "sys.exit(1)\n"
        )
        # a loaded machine can take minutes to bring two raylets up: wait for both, generously
        joined = subprocess.run([PY, "-c", code], env=env, timeout=420).returncode == 0
        assert joined, "the second node did not join: " + (tmp_path / "node1.log").read_text()[-2000:]
        r = subprocess.run(
            [PY, "-m", "cc_rl.experiments.sweep", str(spec), "--address", addr], env=env, capture_output=True, text=True, timeout=900
        )
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        manifest = check_grid(root)
        assert len({v["node"] for v in manifest["runs"].values()}) == 2  # the runs went to both nodes
    finally:
        for p in nodes:
            with_pg = p.poll() is None
            if with_pg:
                os.killpg(p.pid, signal.SIGTERM)
        for p in nodes:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for f in logs:
            f.close()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    with pytest.raises(OSError):  # both nodes are down
        socket.create_connection(("127.0.0.2", port), timeout=2).close()


@pytest.mark.slow
def test_a_killed_run_resumes_from_its_checkpoint_and_finished_runs_stay_untouched(tmp_path):
    root = tmp_path / "fault"
    spec = write_spec(
        tmp_path / "fault.yaml",
        root,
        groups=[
            {"name": "short", "seeds": [0]},
            {"name": "long", "seeds": [0], "steps": 40_000, "eval_freq": 1_000_000, "save_freq": 1024},
        ],
    )
    short = root / "short/ppo/random_residual_seed0"
    long_ = root / "long/ppo/random_residual_seed0"
    log = root / "long" / "train_seed0.log"
    p = subprocess.Popen(
        [PY, "-m", "cc_rl.experiments.sweep", str(spec), "--num-cpus", "2"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        pid, newest = None, 0
        deadline = time.time() + 600
        while time.time() < deadline:
            ckpts = (
                sorted(int(f.name.split("_")[2]) for f in (long_ / "checkpoints").glob("rl_model_*_steps.zip")) if long_.exists() else []
            )
            if pid is None and log.is_file():
                for line in log.read_text().splitlines():
                    if line.startswith("[sweep] train.py") and "(pid " in line:
                        pid = int(line.rsplit("(pid ", 1)[1].rstrip(")"))
            if pid and ckpts and (short / "final_model.zip").is_file():
                newest = ckpts[-1]
                os.kill(pid, signal.SIGKILL)  # the run's Ray worker: the trainer itself
                break
            time.sleep(0.05)
        assert newest > 0, "the long run never wrote a checkpoint"
        out, _ = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, out
    assert "long/ppo/random_residual_seed0: FAILED" in out and "rerun the same command" in out
    assert not (long_ / "final_model.zip").exists()
    short_stamp = (short / "final_model.zip").stat().st_mtime_ns

    r = subprocess.run([PY, "-m", "cc_rl.experiments.sweep", str(spec), "--num-cpus", "2"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "short/ppo/random_residual_seed0: finished, skipped" in r.stdout
    assert (short / "final_model.zip").stat().st_mtime_ns == short_stamp
    resumed = [ln for ln in log.read_text().splitlines() if ln.startswith("resuming ")]
    assert len(resumed) == 1
    steps = int(resumed[0].split("num_timesteps=")[1].rstrip(")"))
    assert steps >= newest  # lost at most what came after the last checkpoint: one interval
    assert json.loads((long_ / "config.json").read_text())["final_num_timesteps"] >= 40_000


@pytest.mark.slow
def test_a_three_trial_optuna_search_writes_a_yaml_that_train_py_reads(tmp_path):
    root = tmp_path / "search"
    spec = write_spec(
        tmp_path / "search.yaml",
        root,
        optimize={
            "run": {"steps": 512, "eval_freq": 256, "seed": 0},
            "n_trials": 3,
            "sampler_seed": 0,
            "pruner": {"n_startup_trials": 1},
            "params": {
                "learning_rate": {"low": 1e-5, "high": 1e-3, "log": True},
                "n_epochs": {"low": 1, "high": 3, "type": "int"},
                "gamma": {"choices": [0.98, 0.99]},
            },
        },
    )
    assert sweep_main([str(spec), "--optimize", "--num-cpus", "2"]) == 0
    best = json.loads((root / "optimize" / "best.json").read_text())
    assert best["n_complete"] + best["n_pruned"] == 3 and set(best["params"]) == {"learning_rate", "n_epochs", "gamma"}
    yml = root / "optimize" / "best_hyperparams.yml"
    from cc_rl.experiments.run import TrainRun
    from cc_rl.experiments.train import resolve

    cfg = resolve(TrainRun.from_flags(["--algo", "ppo", "--scenario", "random", "-conf", str(yml), "-f", str(tmp_path / "t")]))
    for k, v in best["params"].items():
        assert cfg["hyperparams"][k] == pytest.approx(v)
    assert cfg["hyperparams"]["n_steps"] == 64  # the trials' fixed -params are in the file too
    r = subprocess.run(
        [
            PY,
            str(ROOT / "train.py"),
            "--algo",
            "ppo",
            "--scenario",
            "random",
            "-conf",
            str(yml),
            "-n",
            "256",
            "--n-envs",
            "4",
            "-params",
            "n_steps:64",
            "--eval-freq",
            "0",
            "-f",
            str(tmp_path / "t"),
            "-v",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    "change, message",
    [
        ({"groups": [{"name": "x", "algo": "dqn"}]}, "unknown algo 'dqn'"),
        ({"groups": [{"name": "x", "scenario": "moon"}]}, "unknown scenario 'moon'"),
        ({"groups": [{"name": "x", "learning_rate": 1e-3}]}, "unknown key 'learning_rate'"),
        ({"groups": [{"name": "x", "grid": {"seeds": 3}}]}, "grid.seeds must be a non-empty list"),
        ({"groups": [{"name": "x", "hyperparams": {"n_stepz": 1}}]}, "n_stepz"),
        ({"groups": [{"name": "x"}], "evaluations": {}}, "unknown key 'evaluations'"),
        ({"groups": [{"name": "same"}, {"name": "same"}]}, "give the groups"),
        ({"groups": [{"name": "x", "grid": {"algo": ["ppo", "td3"]}}]}, "give the groups"),  # one log for two runs
        ({"groups": [{"name": "../escape"}]}, "a group name is one folder name"),
        ({"groups": [{"name": "x", "residual": "false"}]}, "residual must be true or false"),
        ({"groups": [{"name": "x"}], "evaluation": {"scenarios": ["moon"]}}, "evaluation.scenarios must be a list of"),
        ({"groups": [{"name": "x"}], "evaluation": {"baselines": "tuned"}}, "evaluation.baselines must be a list of"),
        ({"groups": [{"name": "x", "eval_freq": 10**9}], "evaluation": {}}, "has no best_model.zip"),
        # values train.py and evaluate.py refuse, found before any worker starts (not in every worker)
        ({"groups": [{"name": "x", "env_kwargs": {"tip_noise_std": 0.1}}]}, "unknown config key(s) ['tip_noise_std']"),
        ({"groups": [{"name": "x", "residual_scale": 0}]}, "residual_scale must be"),
        ({"groups": [{"name": "x", "residual_scale": "big"}]}, "residual_scale must be"),
        ({"groups": [{"name": "x", "hyperparams": {"learning_rate": "abc"}}]}, "learning_rate must be a finite number"),
        ({"groups": [{"name": "x", "hyperparams": {"n_epochs": -5}}]}, "n_epochs must be in [1, inf)"),
        ({"groups": [{"name": "x", "hyperparams": {"gamma": 5}}]}, "gamma must be in (0.0, 1.0]"),
        ({"groups": [{"name": "x", "hyperparams": {"batch_size": 0}}]}, "batch_size must be in [1, inf)"),
        ({"groups": [{"name": "x", "hyperparams": {"policy_kwargs": "dict(net_arch=["}}]}, "cannot parse policy_kwargs"),
        ({"groups": [{"name": "x"}], "evaluation": {"args": ["--frobnicate"]}}, "unrecognized arguments: --frobnicate"),
        ({"groups": [{"name": "x"}], "evaluation": {"args": ["--n-envs", "0"]}}, "--n-envs, --bootstrap and --workers must be >= 1"),
        # a DAgger group: cc_rl.experiments.dagger's own checks
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": {"teacherz": "mpc"}}]}, "dagger: unknown option 'teacherz'"),
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": {"teacher": "nope"}}]}, "--teacher: unknown policy 'nope'"),
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": {"iterations": 0}}]}, "iterations must be an int >= 1"),
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": {"recurrent": "yes"}}]}, "recurrent must be true or false"),
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": [1]}]}, "dagger must be a mapping"),
        ({"groups": [{"name": "x", "dagger": {"teacher": "mpc"}}]}, "dagger options are for algo dagger, not 'ppo'"),
        ({"groups": [{"name": "x", "algo": "dagger", "steps": 100}]}, "['steps'] are train.py keys, which algo dagger does not read"),
        ({"groups": [{"name": "x", "algo": "dagger", "dagger": {"net_arch": ["wide"]}}]}, "invalid int value: 'wide'"),
        (
            {"groups": [{"name": "x", "algo": "dagger", "dagger": {"validation_episodes": 0}}], "evaluation": {}},
            "never validates (dagger validation_episodes 0)",
        ),
    ],
)
def test_a_bad_spec_is_one_line_naming_it_before_any_run(tmp_path, capsys, change, message):
    root = tmp_path / "root"
    spec = write_spec(tmp_path / "bad.yaml", root, **change)
    assert sweep_main([str(spec)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1, err
    assert not root.exists()


@pytest.mark.slow
def test_an_unreachable_address_is_one_line_before_any_run(tmp_path, capsys, monkeypatch):
    root = tmp_path / "root"
    spec = write_spec(tmp_path / "ok.yaml", root, groups=[{"name": "x"}])
    assert sweep_main([str(spec), "--address", f"127.0.0.2:{_free_port()}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no Ray cluster answers at 127.0.0.2:" in err and len(err.splitlines()) == 1
    assert sweep_main([str(spec), "--address", "nowhere"]) == 2
    assert "neither 'auto' nor HOST:PORT" in capsys.readouterr().err
    # `auto` is Ray's own discovery (the processes on the machine, then /tmp/ray's last cluster), which
    # finds any Ray another test or user has running here: show it a machine with none
    from ray._private import services

    monkeypatch.delenv("RAY_ADDRESS", raising=False)

    def no_gcs() -> list:
        return []

    no_gcs.cache_clear = lambda: None  # type: ignore[attr-defined]  # Ray clears its discovery cache so
    monkeypatch.setattr(services, "find_gcs_addresses", no_gcs)
    monkeypatch.setattr(services, "find_bootstrap_address", lambda temp_dir: None)
    assert sweep_main([str(spec), "--address", "auto"]) == 2
    assert "cannot join the Ray cluster at --address auto" in capsys.readouterr().err
    assert not root.exists()  # the address is checked before any folder is made


@pytest.mark.slow
def test_the_embedded_ray_is_our_own_even_when_another_cluster_is_named(tmp_path, monkeypatch, capsys):
    """Without --address the sweep starts its own Ray: a RAY_ADDRESS left in the environment (or a
    `ray start` cluster on the machine) is neither joined nor waited for."""
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.2:{_free_port()}")  # nobody answers there
    spec = write_spec(tmp_path / "one.yaml", tmp_path / "root", groups=[{"name": "one"}])
    assert sweep_main([str(spec), "--num-cpus", "1"]) == 0
    assert (tmp_path / "root/one/ppo/random_residual_seed0/final_model.zip").is_file()
    assert "1/1 one/ppo/random_residual_seed0: done" in capsys.readouterr().out


@pytest.mark.slow  # a training run on an embedded Ray, 40-110 s: the full suite's, not the quick loop's
def test_a_run_left_before_its_first_checkpoint_is_set_aside_and_started_afresh(tmp_path, capsys):
    """A trainer killed before its first checkpoint leaves a folder --resume cannot use: the next sweep
    moves it aside (kept, not deleted) instead of failing on it forever."""
    spec = write_spec(tmp_path / "one.yaml", tmp_path / "root", groups=[{"name": "one"}])
    run = tmp_path / "root/one/ppo/random_residual_seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text("{}")
    assert sweep_main([str(spec), "--dry-run"]) == 0
    assert "abandoned   one/ppo/random_residual_seed0" in capsys.readouterr().out
    assert sweep_main([str(spec), "--num-cpus", "1"]) == 0
    assert (run / "final_model.zip").is_file()
    assert (run.parent / "random_residual_seed0.abandoned-1" / "config.json").read_text() == "{}"


def test_optimize_dry_run_lists_the_search_and_writes_nothing(tmp_path, capsys):
    root = tmp_path / "search"
    spec = write_spec(
        tmp_path / "search.yaml",
        root,
        optimize={"run": {"steps": 512, "eval_freq": 256}, "n_trials": 2, "params": {"gamma": {"choices": [0.98, 0.99]}}},
    )
    assert sweep_main([str(spec), "--optimize", "--dry-run"]) == 0
    assert "gamma" in capsys.readouterr().out
    assert not root.exists()


def test_a_run_folder_whose_trainer_is_alive_is_never_moved_aside(tmp_path):
    """Issue: the sweep renamed a live trainer's folder (no checkpoint yet) and started a second one there."""
    from cc_rl.experiments.checkpoints import RunLock
    from cc_rl.experiments.sweep.cluster import set_aside

    run = tmp_path / "ppo" / "random_residual_seed0"
    live = RunLock(run)  # a trainer that has started and not yet checkpointed
    (run / "config.json").write_text("{}")
    why = set_aside(run)
    assert why is not None and "in use by another trainer" in why
    assert (run / "config.json").is_file() and not list(tmp_path.glob("ppo/*.abandoned-*"))
    live.release()
    assert set_aside(run) is None  # once it is gone, the folder is set aside as before
    assert (tmp_path / "ppo" / "random_residual_seed0.abandoned-1" / "config.json").read_text() == "{}"


def test_the_learnability_spec_trains_what_the_learnability_benchmark_and_its_ablations_name():
    """configs/sweeps/learnability.yaml (what baselines/publish.sh trains) expands to the very train.py
    runs of ``python -m cc_rl.experiments.learnability [--ablation NAME] --seeds ...`` (what it then evaluates)."""
    from cc_rl.experiments import learnability
    from cc_rl.experiments.sweep.spec import expand, load_spec

    root = Path("/nonexistent/root")
    runs = expand(load_spec(ROOT / "configs/sweeps/learnability.yaml"), root)
    groups = {r.group for r in runs}
    assert {f"ablation-{a}" for a in learnability.ABLATIONS} | {"residual-ppo-tuned"} == groups
    # the seeds baselines/publish.sh then evaluates (--seeds 0 1 2 for these two, 0 for the other ablations)
    three = {"residual-ppo-tuned", "ablation-small-net"}
    for g in groups:
        assert {r.seed for r in runs if r.group == g} == ({0, 1, 2} if g in three else {0}), g
    for r in runs:
        argv = ["--root", str(root)] + (["--ablation", r.group[len("ablation-") :]] if r.group.startswith("ablation-") else [])
        args = learnability.build_parser().parse_args(argv)
        learnability.apply_ablation(args)
        assert args.name == r.group
        assert r.train_run() == learnability.train_run(args, r.seed, root / args.name), r.label


def test_the_dagger_spec_is_the_published_students_settings():
    """configs/sweeps/dagger.yaml expands to cc_rl.experiments.dagger runs whose settings are those of the shipped
    students (baselines/models-dagger/<group>_random_seed<k>/config.json)."""
    import dataclasses

    from cc_rl.experiments import dagger
    from cc_rl.experiments.sweep.spec import expand, load_spec

    runs = expand(load_spec(ROOT / "configs/sweeps/dagger.yaml"), Path("/nonexistent/root"))
    shipped = 0
    for r in runs:
        assert r.is_dagger and r.train_argv(False)[:2] == ["--algo", "dagger"]
        cfg = dagger.checked_config(r.train_argv(False)[2:])
        assert r.run_dir == dagger.run_dir_for(r.run_dir.parent.parent, cfg) and r.length == cfg.iterations
        ship = ROOT / "baselines/models-dagger" / f"{r.group}_random_seed{r.seed}" / "config.json"
        if ship.is_file():
            shipped += 1
            want = json.loads(ship.read_text())["dagger"]
            got = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items() if k in want}
            assert got == want, r.label
    assert shipped >= 9


@pytest.mark.slow
def test_a_dagger_group_trains_on_ray_is_continued_to_more_iterations_and_evaluated(tmp_path, capsys):
    from cc_rl.experiments import dagger

    opts = {"teacher": "tuned", "iterations": 1, "episodes": 2, "n_envs": 2, "epochs": 1, "validation_episodes": 2, "net_arch": [8]}
    groups = [{"name": "student", "algo": "dagger", "scenario": "paper-body", "seeds": [0], "dagger": opts}]
    evaluation = {"scenarios": ["paper-body"], "episodes": 2, "baselines": ["tuned"], "args": ["--no-plots"]}
    root = tmp_path / "root"
    spec = write_spec(tmp_path / "d.yaml", root, groups=groups, evaluation=evaluation)
    assert sweep_main([str(spec), "--num-cpus", "1"]) == 0
    run = root / "student" / "dagger" / "paper-body_direct_seed0"
    assert dagger.run_state(run, 1) == "finished" and (run / "best_model.zip").is_file()
    with open(root / "evaluation-d" / "episodes.csv", newline="") as f:
        assert sorted({r["policy"] for r in csv.DictReader(f)}) == ["student[paper-body,s0,best]", "tuned"]
    capsys.readouterr()
    groups[0]["dagger"] = {**opts, "iterations": 2}  # more iterations: the same run continues
    spec = write_spec(tmp_path / "d.yaml", root, groups=groups, evaluation=evaluation)
    assert sweep_main([str(spec), "--dry-run"]) == 0
    assert "extend 1 -> 2 " in capsys.readouterr().out
    assert sweep_main([str(spec), "--num-cpus", "1", "--no-evaluation"]) == 0
    state = json.loads((run / "state.json").read_text())
    assert state["iterations_done"] == 2 and state["history"][1]["labels"] > state["history"][0]["labels"]
    assert dagger.run_state(run, 2) == "finished"
    (run / "final_model.zip").unlink()
    assert dagger.run_state(run, 2) == "interrupted"
    (run / "state.json").unlink()
    assert dagger.run_state(run, 2) == "abandoned" and dagger.run_state(tmp_path / "none", 2) == "new"
