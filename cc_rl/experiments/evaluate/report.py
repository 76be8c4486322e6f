"""What an evaluation writes as text: ``episodes.csv``, the aggregates, the comparison and summary
tables, and the match report against published results."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from cc_rl.cli import write_text_atomic
from cc_rl.config import is_filter_name
from cc_rl.experiments.evaluate.specs import display_path

#: ``episodes.csv`` columns that say what happened (and which episode): equal, or the runs differ.
OUTCOME_FIELDS = ("policy", "scenario", "episode", "seed", "success", "collided", "length", "cost")
#: The float fields' tolerance of the WITHIN TOLERANCE verdict: ``|a - b| <= ATOL + RTOL * max(|a|, |b|)``.
#: (Observed across CPUs with torch inference: at most 2.4e-4 relative, in clearances near zero.)
MATCH_RTOL, MATCH_ATOL = 1e-3, 1e-6


def _float_gap(a: str, b: str) -> Optional[Tuple[float, float]]:
    """``(absolute, relative)`` difference of two float cells, or None if either is not a number."""
    try:
        x, y = float(a), float(b)
    except ValueError:
        return None
    if x == y or (math.isnan(x) and math.isnan(y)):
        return 0.0, 0.0
    d = abs(x - y)
    return d, d / max(abs(x), abs(y))


def match_report(new_csv: Path, ref_csv: Path, new_name: Optional[Path] = None, learned: Sequence[str] = ()) -> Tuple[bool, str]:
    """Compare two ``episodes.csv`` row by row (every field, as written): ``(equal, Markdown report)``.

    The report's third line is the verdict: ``MATCH`` (every field equal), ``MATCH WITHIN TOLERANCE``
    (the same episodes with the same outcomes, :data:`OUTCOME_FIELDS`, and every float field within
    :data:`MATCH_RTOL` / :data:`MATCH_ATOL`; it names the fields, the largest difference and, when only
    the ``learned`` policies' rows differ, why: their networks; when only safety filters' (and learned
    policies') rows differ: the filters' numpy inputs), or ``DIFFERENT``."""
    import csv

    def load(p: Path) -> Dict[Tuple[str, str, str], Dict[str, str]]:
        with open(p, newline="") as f:
            return {(r["policy"], r["scenario"], r["episode"]): r for r in csv.DictReader(f)}

    new, ref = load(new_csv), load(ref_csv)
    missing, extra = sorted(set(ref) - set(new)), sorted(set(new) - set(ref))
    differ = [(k, [f for f in ref[k] if new[k].get(f) != ref[k][f]]) for k in sorted(set(new) & set(ref))]
    differ = [(k, fs) for k, fs in differ if fs]
    equal = not (missing or extra or differ)
    # within tolerance: no outcome differs and every differing float is close
    worst: Dict[str, Tuple[float, float]] = {}
    close = not (missing or extra)
    for k, fs in differ:
        for f in fs:
            gap = None if f in OUTCOME_FIELDS else _float_gap(ref[k][f], new[k].get(f, ""))
            # (written so that a NaN gap, one side NaN, is no match)
            if gap is None or not gap[0] <= MATCH_ATOL + MATCH_RTOL * max(abs(float(ref[k][f])), abs(float(new[k][f]))):
                close = False
                continue
            w = worst.get(f, (0.0, 0.0))
            worst[f] = (max(w[0], gap[0]), max(w[1], gap[1]))
    lines = [f"# Match report: `{display_path(new_name or new_csv)}` against `{display_path(ref_csv)}`", ""]
    n_shared = len(set(new) & set(ref))
    if equal:
        lines.append(f"MATCH: all {len(new)} episodes equal the reference, every field.")
    elif close:
        pols = sorted({k[0] for k, _ in differ})
        lines.append(
            f"MATCH WITHIN TOLERANCE: all {len(new)} episodes have the reference's outcomes ({', '.join(OUTCOME_FIELDS[4:])}); "
            f"{len(differ)} differ in float fields, each within {MATCH_RTOL:g} relative or {MATCH_ATOL:g} absolute "
            f"(largest: " + ", ".join(f"{f} {a:.2g} ({r:.2g} relative)" for f, (a, r) in sorted(worst.items())) + ")."
        )
        lines.append("")
        filters = [p for p in pols if is_filter_name(p)]
        if set(pols) <= set(learned):
            lines.append(
                "Only learned policies' episodes differ (" + ", ".join(pols) + "): their actions come from a network, and "
                "torch's float32 inference rounds differently on different CPUs (AVX2, AVX-512, MKL or oneDNN kernels); in "
                "closed loop those last bits reach every float of an episode. `--inference fixed` (the default) runs the "
                "networks in a fixed-order float64 pass that gives the same actions on any x86-64 CPU; a reference made "
                "with torch inference matches only within tolerance."
            )
        elif set(pols) <= set(learned) | set(filters):
            who = "safety filters' and learned policies'" if set(pols) - set(filters) else "safety filters'"
            lines.append(
                f"Only {who} episodes differ (" + ", ".join(pols) + "): a filter's barrier rows are compiled, but their "
                "inputs (the estimated body, its Jacobians, the margin's reductions) come from numpy, whose vectorised "
                "kernels numpy and OpenBLAS choose per CPU (AVX2, AVX-512), so their last bits can differ between CPUs, "
                "and in closed loop they reach every float of an episode (seen: three tuned+cbf episodes within 6e-14 "
                "relative on an AVX-512 CPU, against the reference of the same code). On the reference's CPU, compare "
                "the package versions with constraints.txt."
            )
        else:
            lines.append(
                "Episodes of policies computed by cc_rl's compiled code differ (" + ", ".join(pols) + "): not expected "
                "from the CPU alone; compare the package versions with constraints.txt."
            )
    else:
        lines.append(
            f"DIFFERENT: {len(differ)} of {n_shared} shared episodes differ; {len(missing)} reference episodes "
            f"missing here, {len(extra)} episodes not in the reference."
        )
    if not equal:
        cells: Dict[Tuple[str, str], int] = {}
        for (pol, sc, _), _fs in differ:
            cells[(pol, sc)] = cells.get((pol, sc), 0) + 1
        if cells:
            lines += ["", "| policy | scenario | episodes that differ |", "|---|---|---|"]
            lines += [f"| {pol} | {sc} | {n} |" for (pol, sc), n in sorted(cells.items())]
        for (pol, sc, ep), fs in differ[:5]:
            lines.append(
                f"- {pol} / {sc} / episode {ep}: " + ", ".join(f"{f} {ref[(pol, sc, ep)][f]} -> {new[(pol, sc, ep)][f]}" for f in fs[:4])
            )
        for name, keys in (("missing", missing), ("not in the reference", extra)):
            if keys:
                lines.append(f"- {name}: " + ", ".join("/".join(k) for k in keys[:5]) + (" ..." if len(keys) > 5 else ""))
    return equal, "\n".join(lines) + "\n"


def write_csv(path: Path, rows: List[Dict[str, Any]]) -> None:
    from cc_rl.metrics import EPISODE_FIELDS

    cols = ["policy", "scenario", "episode", "seed", *EPISODE_FIELDS]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(r[k])) if isinstance(r[k], float) else r[k]) for k in cols})
    write_text_atomic(path, buf.getvalue())


def aggregate_rows(
    rows: List[Dict[str, Any]], labels: List[str], scenarios: List[str], n_resamples: int, seed: int
) -> Dict[str, Dict[str, Any]]:
    from cc_rl.metrics import aggregate

    out: Dict[str, Dict[str, Any]] = {}
    for lab in labels:
        out[lab] = {}
        for sc in scenarios:
            recs = [r for r in rows if r["policy"] == lab and r["scenario"] == sc]
            out[lab][sc] = aggregate(recs, n_resamples=n_resamples, seed=seed)
    return out


TABLE_COLUMNS = [
    ("success_rate", "success", "{:.2f}", 1.0),
    ("collision_rate", "collision", "{:.2f}", 1.0),
    ("min_clearance_m", "min clearance (mm)", "{:.1f}", 1000.0),
    ("min_clearance_cvar10_m", "worst-10% clearance (mm)", "{:.1f}", 1000.0),
    ("time_to_goal_s", "time to goal (s)", "{:.2f}", 1.0),
    ("final_tip_error_m", "final tip error (mm)", "{:.1f}", 1000.0),
    ("effort", "effort", "{:.3f}", 1.0),
    ("est_tip_error_m", "est. tip error (mm)", "{:.1f}", 1000.0),
    ("return", "return", "{:.1f}", 1.0),
]


def summary_table(
    agg: Dict[str, Dict[str, Any]],
    scenarios: List[str],
    episodes: int,
    metrics: Tuple[str, ...] = ("success_rate", "collision_rate"),
    fmt: str = ".2f",
    what: str = "Success / collision rate",
) -> str:
    """``metrics`` (joined by " / ") per policy and scenario, with the seeds of a trained agent pooled
    into one row: the mean over seeds and, in brackets, the lowest and highest seed."""
    from cc_rl.experiments.stats import group_of

    groups: Dict[str, List[str]] = {}
    for lab in agg:
        groups.setdefault(group_of(lab), []).append(lab)
    lines = [
        f"{what} per scenario ({episodes} evaluation episodes per policy and scenario). "
        "Baselines: mean [95% bootstrap CI]. Trained agents: mean over training seeds [lowest, highest seed].",
        "",
        "| policy | seeds | " + " | ".join(scenarios) + " |",
        "|" + "---|" * (2 + len(scenarios)),
    ]
    for name, labs in groups.items():
        cells = []
        for sc in scenarios:
            parts = []
            for metric in metrics:
                vals = [agg[lab][sc][metric]["mean"] for lab in labs]
                if len(labs) == 1:
                    a = agg[labs[0]][sc][metric]
                    parts.append(f"{a['mean']:{fmt}} [{a['ci_low']:{fmt}}, {a['ci_high']:{fmt}}]")
                else:
                    parts.append(f"{sum(vals) / len(vals):{fmt}} [{min(vals):{fmt}}, {max(vals):{fmt}}]")
            cells.append(" / ".join(parts))
        lines.append(f"| {name} | {len(labs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_table(agg: Dict[str, Dict[str, Any]], scenarios: List[str], episodes: int, seed: int) -> str:
    """The comparison table: mean [95 % bootstrap CI] per policy and scenario."""
    from cc_rl.metrics import format_ci
    from cc_rl.seeds import eval_seeds

    head = "| scenario | policy | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |"
    sep = "|" + "---|" * (2 + len(TABLE_COLUMNS))
    lines = [
        f"Evaluation: {episodes} episodes per cell, eval seed {seed} (reset seeds {eval_seeds(seed, 1)[0]}..), "
        "mean [95% percentile-bootstrap CI]. time to goal: over episodes that reached the goal.",
        "",
        head,
        sep,
    ]
    for sc in scenarios:
        for lab in agg:
            a = agg[lab][sc]
            cells = [format_ci(a[m], f, s) for m, _, f, s in TABLE_COLUMNS]
            if a["time_to_goal_s"]["n"] < a["episodes"]["n"]:
                cells[4] += f" (n={a['time_to_goal_s']['n']})"
            lines.append(f"| {sc} | {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
