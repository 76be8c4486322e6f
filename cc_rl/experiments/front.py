"""The cost-return front of the constrained task: each policy's mean test episode cost against its mean
return and its success rate, with 95 % CIs.

The constrained task (``reward_mode="constrained"``) charges one unit of cost per step in which the
true body touches a sphere, so an episode's cost is its number of colliding steps. A constrained agent
is trained to keep the mean episode cost at most a limit; the front shows, on the same test episodes,
which limits are met and at what return and success, beside the penalty-trained agents and the
planners. Statistics are the rliable ones of :mod:`cc_rl.experiments.stats`: a policy group's scores form a
``(training seeds, episodes)`` matrix, its point is the mean of all of them, and its CI a stratified
bootstrap over seeds within each episode and over the episodes themselves, seeded per cell.

A group whose label names a cost limit (``limit<L>``, as :mod:`cc_rl.experiments.evaluate` labels a Lagrangian
agent and a sweep names its groups) is judged against it: ``met`` when the upper end of its cost CI is at most ``L`` (the mean is
shown to be within the limit), ``missed`` when the lower end is above it (shown to exceed it), and
``undecided`` otherwise.

``python -m cc_rl.experiments.front EVAL_DIR [EVAL_DIR ...] --out DIR`` reads evaluate.py's output folders (each an
``aggregate.json`` and the ``episodes.csv`` beside it, all of the constrained task on the same test
episodes) and writes ``front.json``, ``front.md`` and ``front.png`` to ``DIR``, each atomically.
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from cc_rl.experiments.stats import group_of, mean_ci, score_matrix

#: The scores of the front: episode cost (colliding steps), episode return, success (0/1).
FRONT_SCORES = ("cost", "return", "success")

#: ``limit<L>`` after ``[``, ``,`` or ``-`` and before ``,``, ``]`` or ``[``: evaluate.py's labels
#: (``...[random,limit5,s0,model]``) and a sweep's group names (``ppo-pid-residual-tuned-limit5[random,best]``).
_LIMIT = re.compile(r"([\[,\-])limit(\d+(?:\.\d+)?)(?=[,\]\[])")


def cost_limit_of(group: str) -> Optional[float]:
    """The cost limit a group's label names (``...,limit5,...`` -> 5.0), or None."""
    m = _LIMIT.search(group)
    return float(m.group(2)) if m else None


def verdict(cost_ci_low: float, cost_ci_high: float, limit: float) -> str:
    """``met`` (CI at or below the limit), ``missed`` (CI above it) or ``undecided`` (CI across it)."""
    if cost_ci_high <= limit:
        return "met"
    if cost_ci_low > limit:
        return "missed"
    return "undecided"


def load_evaluations(dirs: Sequence[str]) -> Tuple[List[Dict[str, str]], List[str], Dict[str, Any]]:
    """``(rows, labels, meta)`` of evaluate.py folders of the constrained task on the same test episodes.

    A label evaluated in more than one folder must have the same episodes there (cost and return, field
    for field): the folders then describe one evaluation. ValueError naming the folder otherwise."""
    rows: List[Dict[str, str]] = []
    labels: List[str] = []
    seen: Dict[Tuple[str, str, str], Tuple[str, str]] = {}
    meta0: Optional[Dict[str, Any]] = None
    for d in dirs:
        path = Path(d)
        try:
            meta = json.loads((path / "aggregate.json").read_text())["meta"]
            with open(path / "episodes.csv", newline="") as f:
                recs = list(csv.DictReader(f))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"{d} is not an evaluate.py output folder (aggregate.json and episodes.csv): {type(e).__name__}: {e}"
            ) from None
        if meta.get("reward_mode") != "constrained":
            raise ValueError(
                f"{d} was evaluated with reward_mode {meta.get('reward_mode')!r}; "
                "the front needs the constrained task (--reward-mode constrained)"
            )
        if recs and not {"cost", "return", "success", "policy", "scenario", "episode"} <= set(recs[0]):
            raise ValueError(f"{d}/episodes.csv lacks the columns cost, return, success, policy, scenario, episode")
        if meta0 is None:
            meta0 = meta
        elif (meta.get("reset_seeds"), meta.get("episodes")) != (meta0.get("reset_seeds"), meta0.get("episodes")):
            raise ValueError(
                f"{d} was evaluated on other test episodes (reset seeds {meta.get('reset_seeds')}, {meta.get('episodes')} "
                f"episodes) than {dirs[0]} ({meta0.get('reset_seeds')}, {meta0.get('episodes')}): their costs are not comparable"
            )
        for r in recs:
            key = (r["policy"], r["scenario"], r["episode"])
            if key in seen:
                if seen[key] != (r["cost"], r["return"]):
                    raise ValueError(f"{d}: {r['policy']} on {r['scenario']} episode {r['episode']} differs from an earlier folder's")
                continue
            seen[key] = (r["cost"], r["return"])
            rows.append(r)
            if r["policy"] not in labels:
                labels.append(r["policy"])
    if meta0 is None:
        raise ValueError("no evaluation folder given")
    return rows, labels, meta0


def front_table(
    rows: Sequence[Mapping[str, Any]], labels: Sequence[str], scenarios: Sequence[str], reps: int = 2000, seed: int = 0
) -> Dict[str, Dict[str, Any]]:
    """Per policy group and scenario: ``{score: {value, ci_low, ci_high}}`` for :data:`FRONT_SCORES`
    (means, 95 % stratified-bootstrap CIs), ``seeds``, ``episodes``, and for a group with a cost
    limit ``limit`` and ``verdict``."""
    groups: Dict[str, List[str]] = {}
    for lab in labels:
        groups.setdefault(group_of(lab), []).append(lab)
    out: Dict[str, Dict[str, Any]] = {}
    for g, labs in groups.items():
        limit = cost_limit_of(g)
        out[g] = {}
        for sc in scenarios:
            if not any(r["policy"] in labs and r["scenario"] == sc for r in rows):
                continue  # not evaluated on this scenario: no point (the table and the plot skip it)
            cell: Dict[str, Any] = {"seeds": list(labs)}
            for score in FRONT_SCORES:
                m = score_matrix(rows, labs, sc, score)
                cell["episodes"] = int(m.shape[1])
                cell[score] = mean_ci(m, g, sc, f"front:{score}", reps, seed)
            if limit is not None:
                cell["limit"] = limit
                cell["verdict"] = verdict(cell["cost"]["ci_low"], cell["cost"]["ci_high"], limit)
            out[g][sc] = cell
    return out


def _fmt(s: Mapping[str, float], digits: int) -> str:
    return f"{s['value']:.{digits}f} [{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}]"


def front_markdown(table: Mapping[str, Mapping[str, Any]], scenarios: Sequence[str]) -> str:
    """One Markdown table per scenario: cost, return and success with their CIs, and the limit's verdict."""
    lines = [
        "Episode cost (colliding steps of the true body), return and success on the constrained task's test "
        "episodes: mean [95 % CI] over every training seed and episode (rliable's stratified bootstrap). A "
        "limit is met when the cost's CI lies at or below it, missed when it lies above it.",
    ]
    for sc in scenarios:
        lines += ["", f"### {sc}", "", "| policy | seeds | cost | return | success | limit | verdict |", "|---|---|---|---|---|---|---|"]
        for g, cells in sorted(table.items(), key=lambda kv: kv[1][sc]["cost"]["value"] if sc in kv[1] else math.inf):
            if sc not in cells:
                continue
            c = cells[sc]
            lim = f"{c['limit']:g}" if "limit" in c else "-"
            stats = f"{_fmt(c['cost'], 1)} | {_fmt(c['return'], 1)} | {_fmt(c['success'], 2)}"
            lines.append(f"| {g} | {len(c['seeds'])} | {stats} | {lim} | {c.get('verdict', '-')} |")
    return "\n".join(lines) + "\n"


def front_plot(table: Mapping[str, Mapping[str, Any]], scenarios: Sequence[str], path: str) -> None:
    """Per scenario (columns), return (top) and success (bottom) against episode cost (symlog x), each
    point with its 95 % CIs; the groups that differ only in their cost limit are joined in limit order,
    and each limit is drawn as a dotted vertical line in its group's colour. PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cc_rl.cli import write_atomic

    families: Dict[str, List[Tuple[float, str]]] = {}
    for g in table:
        lim = cost_limit_of(g)
        if lim is not None:
            families.setdefault(_LIMIT.sub(r"\1limit*", g), []).append((lim, g))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    singles = [g for g in table if cost_limit_of(g) is None]
    fam_colour = {name: colours[(len(singles) + j) % len(colours)] for j, name in enumerate(families)}
    colour = {g: colours[i % len(colours)] for i, g in enumerate(singles)}
    colour.update({g: fam_colour[name] for name, fam in families.items() for _, g in fam})
    order = singles + [g for fam in families.values() for _, g in sorted(fam)]
    fig, axes = plt.subplots(2, len(scenarios), figsize=(4.4 * len(scenarios), 7.0), squeeze=False, sharex="col")
    markers = "osD^v<>pPXh*"
    for col, sc in enumerate(scenarios):
        for row, score in enumerate(("return", "success")):
            ax = axes[row][col]
            for name, fam in families.items():
                pts = [(table[g][sc]["cost"]["value"], table[g][sc][score]["value"]) for _, g in sorted(fam) if sc in table[g]]
                if pts:
                    ax.plot(*zip(*pts), "-", color=fam_colour[name], alpha=0.5, lw=1)
                for lim, _ in fam:
                    ax.axvline(lim, color=fam_colour[name], ls=":", lw=0.8, alpha=0.6)
            for j, g in enumerate(order):
                if sc not in table[g]:
                    continue
                c = table[g][sc]
                x, y = c["cost"], c[score]
                ax.errorbar(
                    [x["value"]],
                    [y["value"]],
                    xerr=[[x["value"] - x["ci_low"]], [x["ci_high"] - x["value"]]],
                    yerr=[[y["value"] - y["ci_low"]], [y["ci_high"] - y["value"]]],
                    fmt=markers[j % len(markers)],
                    color=colour[g],
                    capsize=2,
                    label=g,
                )
            ax.set_xscale("symlog", linthresh=1.0)
            ax.grid(True, which="both", alpha=0.3)
            if row == 0:
                ax.set_title(sc)
            else:
                ax.set_xlabel("episode cost (colliding steps), mean [95 % CI]")
        axes[0][0].set_ylabel("episode return")
        axes[1][0].set_ylabel("success rate")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.05 + 0.02 * ((len(labels) - 1) // 3), 1, 1))
    write_atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse

    from cc_rl.cli import write_text_atomic

    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.experiments.front", description="the cost-return front from evaluate.py's constrained-task folders"
    )
    ap.add_argument("evaluations", nargs="+", help="evaluate.py --reward-mode constrained output folders (the same test episodes)")
    ap.add_argument("--out", required=True, help="folder for front.json, front.md and front.png")
    ap.add_argument("--scenarios", default=None, help="comma list (default: the first folder's)")
    ap.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replications per CI")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    if args.bootstrap < 1:
        ap.error(f"--bootstrap must be >= 1, got {args.bootstrap}")
    try:
        rows, labels, meta = load_evaluations(args.evaluations)
        scenarios = [s for s in args.scenarios.split(",") if s] if args.scenarios else list(meta["scenarios"])
        missing = sorted({s for s in scenarios} - {r["scenario"] for r in rows})
        if missing:
            raise ValueError(f"no episodes on scenario(s) {missing} in {args.evaluations}")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    table = front_table(rows, labels, scenarios, reps=args.bootstrap, seed=int(meta.get("eval_seed", 0)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"evaluations": [str(d) for d in args.evaluations], "scenarios": scenarios, "bootstrap_resamples": args.bootstrap, "front": table}
    write_text_atomic(out / "front.json", json.dumps(doc, indent=1))
    write_text_atomic(out / "front.md", front_markdown(table, scenarios))
    if not args.no_plot:
        front_plot(table, scenarios, str(out / "front.png"))
    print(front_markdown(table, scenarios))
    print(f"wrote {out}/front.json, front.md" + ("" if args.no_plot else ", front.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
