"""Learning curves and training cost of configurations of training runs.

    python -m cc_rl.experiments.curves runs/comparison/ppo-residual-tuned \
        runs/comparison/ppo-lag-residual-tuned-limit2 --out baselines/curves

A configuration is a folder holding ``train.py`` runs (``<folder>/<algo>/<scenario>_<variant>_seed<k>/``,
as :mod:`cc_rl.experiments.learnability` writes them), one per seed. From each run's ``evaluations.json`` (the
validation episodes, the same every evaluation) and ``config.json`` this writes into ``--out``:

* ``learning_curves.png``: validation success and collision rate against env steps, per configuration
  the mean over its seeds and, shaded, the lowest and highest seed;
* ``training_cost.md``: per configuration the seeds, env steps per seed, throughput (steps/s, from
  ``config.json``'s ``throughput_steps_per_s``), wall time per seed, and the validation rates at the
  end and at the best point of the mean curve.

``--labels``: the folders are DAgger runs; ``label_curves.png`` / ``.md`` give their validation
against the teacher labels aggregated (the learning curve in labels).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from cc_rl.cli import UserError, check_writable, run_cli, write_atomic, write_text_atomic
from cc_rl.experiments.run import SavedRun


def load_configuration(folder: Path) -> Dict[str, Any]:
    """The runs of one configuration: ``{"name", "runs": [{"seed", "steps", "success", "collision", "config"}]}``."""
    folder = Path(folder)
    runs = []
    for ev in sorted(folder.glob("*/*_seed*/evaluations.json")):
        try:
            hist = json.loads(ev.read_text())
            saved = SavedRun.read(ev.parent / "config.json")
            if saved.seed is None:
                raise KeyError("seed")
            if not hist:
                continue
            runs.append(
                {
                    "seed": saved.seed,
                    "steps": np.array([h["timesteps"] for h in hist], dtype=np.int64),
                    "success": np.array([h["success_rate"] for h in hist]),
                    "collision": np.array([h["collision_rate"] for h in hist]),
                    "config": saved.data,
                }
            )
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise UserError(
                f"cannot read the run {ev.parent} (evaluations.json / config.json of train.py): {type(e).__name__}: {e}"
            ) from None
    if not runs:
        raise UserError(f"no training runs with an evaluations.json under {folder}")
    return {"name": folder.name, "runs": runs}


def mean_curve(runs: List[Dict[str, Any]], key: str) -> Dict[str, np.ndarray]:
    """Mean, min and max over seeds of ``key`` at the evaluation steps every seed reached."""
    n = min(len(r["steps"]) for r in runs)
    vals = np.stack([r[key][:n] for r in runs])
    return {"steps": runs[0]["steps"][:n], "mean": vals.mean(axis=0), "lo": vals.min(axis=0), "hi": vals.max(axis=0)}


def cost_table(confs: Sequence[Dict[str, Any]]) -> str:
    lines = [
        "Training cost and validation curves per configuration (validation: the same held-out episodes at every "
        "evaluation; mean over seeds). One run = one process with 1 torch thread; runs were launched two at a time "
        "on a 2-core machine.",
        "",
        "| configuration | algo | seeds | env steps per seed | steps/s (mean) | wall time per seed (min) | final success / "
        "collision | best mean curve point (steps: success / collision) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in confs:
        runs = c["runs"]
        steps = [int(r["config"].get("final_num_timesteps") or r["steps"][-1]) for r in runs]
        rates = [float(x) for r in runs for x in r["config"].get("throughput_steps_per_s", []) if x]
        rate = float(np.mean(rates)) if rates else float("nan")
        s, k = mean_curve(runs, "success"), mean_curve(runs, "collision")
        best = int(np.argmax(s["mean"] - k["mean"]))
        lines.append(
            f"| {c['name']} | {runs[0]['config']['algo']} | {len(runs)} | {int(np.mean(steps)):,} | {rate:.0f} | "
            f"{np.mean(steps) / rate / 60.0:.1f} | {s['mean'][-1]:.2f} / {k['mean'][-1]:.2f} | "
            f"{int(s['steps'][best]):,}: {s['mean'][best]:.2f} / {k['mean'][best]:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(confs: Sequence[Dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    cmap = plt.get_cmap("tab10" if len(confs) <= 10 else "tab20")
    budgets = [max(int(r["steps"][-1]) for r in c["runs"]) for c in confs]
    for i, c in enumerate(confs):
        colour = cmap(i % cmap.N)
        for ax, key in zip(axes, ("success", "collision")):
            m = mean_curve(c["runs"], key)
            x = m["steps"] / 1e6
            ax.plot(x, m["mean"], color=colour, label=f"{c['name']} ({len(c['runs'])} seeds)")
            ax.fill_between(x, m["lo"], m["hi"], color=colour, alpha=0.2, lw=0)
    log_x = max(budgets) > 4 * min(budgets)  # budgets this far apart: short runs would be squeezed to the left
    for ax, what in zip(axes, ("validation success rate", "validation collision rate")):
        ax.set(xlabel="env steps (millions" + (", log scale)" if log_x else ")"), ylabel=what, ylim=(0, 1))
        if log_x:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    ncol = min(4, len(confs))
    rows = -(-len(confs) // ncol)
    fig.set_size_inches(10, 3.8 + 0.25 * rows)
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=7, frameon=False)  # below: the curves stay visible
    fig.suptitle("learning curves: mean over seeds, shaded lowest to highest seed", fontsize=9)
    fig.tight_layout(rect=(0, 0.06 * rows, 1, 1))
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


def load_dagger_run(folder: Path) -> Dict[str, Any]:
    """One DAgger run (a ``cc_rl.experiments.dagger`` run folder, or a shipped copy): its teacher, seed and per
    iteration the labels aggregated so far and the validation rates."""
    ev, cf = Path(folder) / "evaluations.json", Path(folder) / "config.json"
    try:
        hist, d = json.loads(ev.read_text()), SavedRun.read(cf).dagger
        if d is None:
            raise KeyError("dagger")
        return {
            # runs are grouped by what sets a curve's shape: the teacher, the history, the episodes per iteration
            "teacher": str(d["teacher"])
            + (f", history {d['history']}" if int(d.get("history") or 1) > 1 else "")
            + f", {int(d['episodes'])} episodes/iteration",
            "seed": int(d["seed"]),
            "labels": np.array([h["labels"] for h in hist], dtype=float),
            "success": np.array([h["success_rate"] for h in hist], dtype=float),
            "collision": np.array([h["collision_rate"] for h in hist], dtype=float),
        }
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{folder} is not a DAgger run (evaluations.json with labels, config.json with dagger): {e}") from None


def plot_label_curves(runs: Sequence[Dict[str, Any]], path: Path) -> str:
    """Validation success and collision rate against teacher labels, one line per run (colour: the
    teacher); returns a Markdown table of the same numbers per teacher (mean over its seeds per iteration; where
    some seeds ran more iterations, over those that did, the ``seeds`` column says how many)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    teachers = sorted({r["teacher"] for r in runs})
    cmap = plt.get_cmap("tab10")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    lines = ["| teacher | seeds | iteration | labels (mean) | validation success | validation collision |", "|---|---|---|---|---|---|"]
    for i, t in enumerate(teachers):
        mine = [r for r in runs if r["teacher"] == t]
        for j, r in enumerate(mine):
            for ax, key in zip(axes, ("success", "collision")):
                name = t if j == 0 and key == "success" else None  # one legend entry per teacher
                ax.plot(r["labels"] / 1e3, r[key], color=cmap(i), alpha=0.8, marker=".", label=name)
        for k in range(max(len(r["labels"]) for r in mine)):  # past the shortest run: the seeds that went on
            on = [r for r in mine if len(r["labels"]) > k]
            lab = np.mean([r["labels"][k] for r in on])
            su, co = np.mean([r["success"][k] for r in on]), np.mean([r["collision"][k] for r in on])
            lines.append(f"| {t} | {len(on)} | {k} | {lab:,.0f} | {su:.2f} | {co:.2f} |")
    for ax, what in zip(axes, ("validation success rate", "validation collision rate")):
        ax.set(xlabel="teacher labels (thousands)", ylabel=what, ylim=(0, 1))
        ax.grid(alpha=0.3)
    fig.legend(loc="lower center", ncol=max(1, len(teachers)), fontsize=8, frameon=False)
    fig.suptitle("DAgger: validation against teacher labels (one line per seed)", fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.experiments.curves", description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+", help="configuration folders (each holding one train.py run per seed)")
    ap.add_argument("--out", required=True, help="folder for learning_curves.png and training_cost.md")
    ap.add_argument(
        "--labels",
        action="store_true",
        help="the folders are DAgger runs (cc_rl.experiments.dagger): plot validation against teacher labels "
        "(label_curves.png, label_curves.md) instead",
    )
    return ap


def _run(args: argparse.Namespace, argv: List[str]) -> int:
    if args.labels:
        runs = [load_dagger_run(Path(f)) for f in args.folders]
        out = Path(args.out)
        check_writable(out)
        table = plot_label_curves(runs, out / "label_curves.png")
        write_text_atomic(out / "label_curves.md", table)
        print(table)
        print(f"wrote {out / 'label_curves.png'} and {out / 'label_curves.md'}", file=sys.stderr)
        return 0
    confs = [load_configuration(Path(f)) for f in args.folders]
    out = Path(args.out)
    check_writable(out)
    plot_curves(confs, out / "learning_curves.png")
    table = cost_table(confs)
    write_text_atomic(out / "training_cost.md", table)
    print(table)
    print(f"wrote {out / 'learning_curves.png'} and {out / 'training_cost.md'}", file=sys.stderr)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_cli(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
