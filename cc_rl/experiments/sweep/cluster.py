"""The sweep on Ray: joining or starting a cluster, the training and evaluation tasks, ``sweep-<spec>.json``."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from cc_rl.cli import UserError, first_line
from cc_rl.experiments.sweep.spec import Run, run_state


def _parse_address(address: str) -> Tuple[str, int]:
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--address {address!r} is neither 'auto' nor HOST:PORT (port 1-65535)")
    return host, int(port)


def check_address(address: Optional[str], num_cpus: Optional[int]) -> None:
    """UserError unless ``address`` is None, ``auto`` or a HOST:PORT where something answers (before any
    folder is made or Ray is started)."""
    if address is None:
        return
    if num_cpus is not None:
        raise UserError("--num-cpus sizes the embedded Ray only; a cluster's CPUs are set by `ray start --num-cpus`")
    if address == "auto":
        return
    host, port = _parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=3.0):
            pass
    except OSError as e:
        raise UserError(f"no Ray cluster answers at {address}: {e.strerror or type(e).__name__}") from None


def check_cpus(ray: Any, cpus: int) -> None:
    """UserError when a run asks for more CPUs than the whole cluster has (its task would wait forever)."""
    have = int(ray.cluster_resources().get("CPU", 0))
    if cpus > have:
        raise UserError(f"a run asks for cpus: {cpus}, but the Ray cluster has {have} CPU(s) in all")


def connect(address: Optional[str], num_cpus: Optional[int]) -> Any:
    """Start an embedded local Ray (``address`` None) or join a running cluster; UserError when none answers."""
    import ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None:
        # "local": a new instance of our own, even where RAY_ADDRESS or a `ray start` cluster exists (ray.init()
        # without an address would join those, with their CPUs, not --num-cpus)
        cpus = num_cpus or os.cpu_count() or 1
        level: Any = "WARNING"  # ray takes level names too (its annotation says int)
        ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False, logging_level=level)
        return ray
    check_address(address, num_cpus)
    try:
        ray.init(address=address, log_to_driver=False, logging_level="WARNING")  # type: ignore[arg-type]  # ray takes level names too
    except (ConnectionError, RuntimeError) as e:
        raise UserError(f"cannot join the Ray cluster at --address {address}: {first_line(e)}") from None
    return ray


def set_aside(run: Path) -> Optional[str]:
    """Move a run folder left before its first checkpoint to ``<run>.abandoned-<n>`` (kept, not
    deleted) and return None; or, when a trainer holds the folder's lock (it is running there, before
    its first checkpoint), leave it alone and return why."""
    from cc_rl.experiments.checkpoints import RunLock

    try:
        lock = RunLock(run)
    except RuntimeError as e:
        return f"no checkpoint yet, and {e}: left alone"
    n = 1
    while run.with_name(f"{run.name}.abandoned-{n}").exists():
        n += 1
    run.rename(run.with_name(f"{run.name}.abandoned-{n}"))  # moved while locked: no trainer starts there meanwhile
    lock.release(remove=False)
    print(f"[sweep] {run} had no checkpoint: set aside as {run.name}.abandoned-{n}, starting afresh", flush=True)
    return None


def _train_task(argv: List[str], run_dir: str, log: str, steps: int, algo: str = "ppo") -> Dict[str, Any]:
    """Ray task: one train.py run of ``steps`` env steps in this worker process, its output appended to
    ``log``. Whether to resume is decided here, when the task starts (so a Ray retry of a run that died
    resumes it too): from the newest checkpoint if there is one (a finished run of fewer steps is
    continued to ``steps``); a folder a run left before its first checkpoint is set aside
    (``<run>.abandoned-<n>``) and the run starts afresh."""
    import ray

    import cc_rl.experiments.train

    t0 = time.time()
    out: Dict[str, Any] = {"node": ray.get_runtime_context().get_node_id(), "pid": os.getpid()}
    run = Path(run_dir)
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        state = run_state(run, steps, algo)
        if state in ("finished", "short"):
            return {**out, "rc": 0, "seconds": 0.0}
        if state in ("interrupted", "extend"):
            argv = [*argv, "--resume"]
        elif run.exists():
            why = set_aside(run)
            if why is not None:
                print(f"[sweep] {run}: {why}", flush=True)
                return {**out, "rc": 3, "seconds": round(time.time() - t0, 1)}
        print(f"[sweep] train.py {' '.join(argv)}  (pid {os.getpid()})", flush=True)
        rc = cc_rl.experiments.train.main(argv)
    return {**out, "rc": int(rc), "seconds": round(time.time() - t0, 1)}


def _evaluate_task(argv: List[str], log: str) -> Dict[str, Any]:
    """Ray task: one evaluate.py run in this worker process, its output written to ``log``."""
    import ray

    from cc_rl.experiments import evaluate

    t0 = time.time()
    with open(log, "w", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        rc = evaluate.main(argv)
    return {"rc": int(rc), "node": ray.get_runtime_context().get_node_id(), "seconds": round(time.time() - t0, 1)}


def outputs(root: Path, spec_path: Path) -> Dict[str, Path]:
    """The sweep's own files in ``root``, named after the spec (``sweep-<spec>.json``,
    ``evaluation-<spec>/``, its stamp and log), so that specs sharing a root keep their own."""
    stem = Path(spec_path).stem
    return {
        "manifest": root / f"sweep-{stem}.json",
        "evaluation": root / f"evaluation-{stem}",
        "stamp": root / f"evaluation-{stem}.json",
        "log": root / f"evaluation-{stem}.log",
    }


class Manifest:
    """``<root>/sweep-<spec>.json``: what the sweep did to each run, rewritten atomically after each event."""

    def __init__(self, root: Path, spec_path: Path) -> None:
        self.path = outputs(root, spec_path)["manifest"]
        self.data: Dict[str, Any] = {"spec": str(spec_path), "runs": {}, "evaluation": None}
        if self.path.is_file():
            with contextlib.suppress(ValueError, OSError):
                old = json.loads(self.path.read_text())
                self.data["runs"] = dict(old.get("runs", {}))
                self.data["evaluation"] = old.get("evaluation")

    def record(self, key: str, **fields: Any) -> None:
        self.data["runs"][key] = fields  # this event's fields only: no stale error beside a later success
        self.save()

    def save(self) -> None:
        from cc_rl.experiments.sb3 import write_json_atomic

        write_json_atomic(self.path, self.data)


def train_runs(ray: Any, runs: List[Run], manifest: Manifest, max_retries: int) -> List[Run]:
    """Submit every unfinished run as a Ray task, wait for all, print a line per run; the failed runs."""
    task = ray.remote(num_cpus=1, max_calls=1, max_retries=max_retries)(_train_task)
    pending: Dict[Any, Run] = {}
    for r in runs:
        st = r.state()
        if st == "finished":
            print(f"[sweep] {r.label}: finished, skipped", flush=True)
            manifest.record(r.label, status="finished", run_dir=str(r.run_dir))
            continue
        if st == "short":  # a final model shorter than the spec asks, with nothing to continue it from
            print(
                f"[sweep] {r.label}: {r.describe()} env steps, but no checkpoint at its final model's length to continue "
                "from: left as it is (move the folder aside to train it afresh)",
                flush=True,
            )
            manifest.record(r.label, status="short", run_dir=str(r.run_dir))
            continue
        ref = task.options(num_cpus=r.keys["cpus"], scheduling_strategy="SPREAD").remote(
            r.train_argv(resume=False), str(r.run_dir), str(r.log), r.length, str(r.keys["algo"])
        )
        pending[ref] = r
        status = {"interrupted": "resuming", "extend": "extending"}.get(st, "submitted")
        manifest.record(r.label, status=status, run_dir=str(r.run_dir), log=str(r.log))
    todo = list(pending.values())
    print(f"[sweep] {len(todo)} run(s) submitted, {len(runs) - len(todo)} finished before", flush=True)
    failed: List[Run] = []
    done = 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        r = pending.pop(ready[0])
        done += 1
        try:
            out = ray.get(ready[0])
        except Exception as e:  # the worker died (killed, out of memory) or the task raised
            first = first_line(e)
            failed.append(r)
            manifest.record(r.label, status="failed", error=first[:300])
            print(f"[sweep] {done}/{len(todo)} {r.label}: FAILED ({type(e).__name__}); log {r.log}", flush=True)
            continue
        ok = out["rc"] == 0
        manifest.record(
            r.label, status="finished" if ok else "failed", node=out["node"], pid=out["pid"], seconds=out["seconds"], rc=out["rc"]
        )
        if not ok:
            failed.append(r)
        verdict = "done" if ok else f"FAILED (exit {out['rc']})"
        print(f"[sweep] {done}/{len(todo)} {r.label}: {verdict} in {out['seconds']:.0f} s on node {out['node'][:8]}", flush=True)
    return failed


def evaluation_argv(spec: Dict[str, Any], runs: List[Run], out: Path) -> List[str]:
    """evaluate.py's arguments for the spec's evaluation section over the runs' models."""
    from cc_rl.policies import BASELINES
    from cc_rl.scenarios import SCENARIOS

    ev = {
        "scenarios": ["random"],
        "episodes": 100,
        "baselines": ["tuned"],
        "model": "best",
        "args": [],
        "cpus": 1,
        **(spec.get("evaluation") or {}),
    }
    if ev["model"] not in ("best", "final"):
        raise UserError(f"evaluation.model must be 'best' or 'final', got {ev['model']!r}")
    for key, known in (("scenarios", SCENARIOS), ("baselines", BASELINES)):
        if not isinstance(ev[key], list) or any(x not in known for x in ev[key]):
            raise UserError(f"evaluation.{key} must be a list of {list(known)}, got {ev[key]!r}")
    if not ev["scenarios"]:
        raise UserError("evaluation.scenarios is empty")
    for key in ("episodes", "cpus"):
        if not isinstance(ev[key], int) or isinstance(ev[key], bool) or ev[key] < 1:
            raise UserError(f"evaluation.{key} must be an integer >= 1, got {ev[key]!r}")
    if not isinstance(ev["args"], list):
        raise UserError(f"evaluation.args must be a list of evaluate.py arguments, got {ev['args']!r}")
    for r in runs:
        if r.is_dagger:
            if ev["model"] == "best" and r.keys["dagger"].get("validation_episodes", 1) == 0:
                raise UserError(f"evaluation.model best: {r.label} never validates (dagger validation_episodes 0); use model: final")
        elif ev["model"] == "best" and not 0 < r.keys["eval_freq"] <= r.keys["steps"]:
            raise UserError(
                f"evaluation.model best: {r.label} never validates (eval_freq {r.keys['eval_freq']}, steps "
                f"{r.keys['steps']}), so it has no best_model.zip; use model: final"
            )
    # each model under its group's name (seeds grouped as evaluate.py groups them: ",s<k>"), so that two
    # groups differing only in a setting evaluate.py does not spell out (an ablation) keep distinct labels
    models = [f"{r.group}[{r.keys['scenario']},s{r.seed},{ev['model']}]=" + str(r.run_dir / f"{ev['model']}_model.zip") for r in runs]
    policy_args = ["--policy", ",".join(map(str, ev["baselines"]))] if ev["baselines"] else []
    for m in models:
        policy_args += ["--policy", m]
    argv = [
        *policy_args,
        "--scenario",
        ",".join(map(str, ev["scenarios"])),
        "--episodes",
        str(ev["episodes"]),
        "--out",
        str(out),
        "--compare",
        "none",
        "--workers",
        str(ev["cpus"]),
        *map(str, ev["args"]),
    ]
    # evaluate.py's own parser and checks, now rather than after the training
    from cc_rl.cli import parse_args_or_error
    from cc_rl.experiments.evaluate import build_parser, check_args

    parsed = parse_args_or_error(build_parser(), argv, f"evaluation.args {ev['args']!r}", "evaluate.py refuses them")
    try:
        check_args(parsed)
    except UserError as e:
        raise UserError(f"evaluation: {e}") from None
    return argv


def run_evaluation(ray: Any, spec: Dict[str, Any], runs: List[Run], root: Path, manifest: Manifest, spec_path: Path) -> int:
    """The evaluation task, skipped when ``<root>/evaluation-<spec>/`` already holds this very evaluation."""
    files = outputs(root, spec_path)
    out = files["evaluation"]
    argv = evaluation_argv(spec, runs, out)
    paths = [a.split("=", 1)[1] for a in argv if "=" in a and a.endswith(".zip")]
    missing = [m for m in paths if not Path(m).is_file()]
    if missing:
        raise UserError(f"evaluation: model {missing[0]} is missing")
    stamp = {"argv": argv, "models": {m: os.stat(m).st_mtime_ns for m in paths}}
    stamp_path = files["stamp"]
    if (out / "episodes.csv").is_file() and stamp_path.is_file():
        with contextlib.suppress(ValueError, OSError):
            if json.loads(stamp_path.read_text()).get("stamp") == stamp:
                print(f"[sweep] evaluation: up to date, skipped ({out})", flush=True)
                return 0
    cpus = int((spec.get("evaluation") or {}).get("cpus", 1))
    check_cpus(ray, cpus)
    print(f"[sweep] evaluation of {len(runs)} model(s): submitted -> {out}", flush=True)
    task = ray.remote(num_cpus=cpus, max_calls=1)(_evaluate_task)
    try:
        res = ray.get(task.remote(argv, str(files["log"])))
    except Exception as e:  # the worker died
        print(f"[sweep] evaluation: FAILED ({type(e).__name__}); log {files['log']}", flush=True)
        return 1
    from cc_rl.experiments.sb3 import write_json_atomic

    if res["rc"] == 0:
        write_json_atomic(stamp_path, {"stamp": stamp, "node": res["node"], "seconds": res["seconds"]})
    manifest.data["evaluation"] = {"out": str(out), **res}
    manifest.save()
    verdict = "done" if res["rc"] == 0 else f"FAILED (exit {res['rc']})"
    print(f"[sweep] evaluation: {verdict} in {res['seconds']:.0f} s -> {out}", flush=True)
    return int(res["rc"])
