"""Smoke test of cc_rl.experiments.reproduce: a shortened run writes every figure and a parseable table."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from cc_rl.experiments import reproduce


def test_short_run_writes_figures_and_table(tmp_path: Path) -> None:
    out = reproduce.main(["--out", str(tmp_path), "--seed", "1", "--steps-scale", "0.1"])
    names = ["fig4_zero_input.png", "fig5_circle.png", "fig6_obstacle_tip.png", "fig7_obstacle_mid.png", "results.md"]
    for n in names:
        assert (tmp_path / n).stat().st_size > 1000, n
    assert not list(tmp_path.glob(".tmp*")) and not list(tmp_path.glob("*.tmp"))  # atomic writes leave no temporaries
    md = (tmp_path / "results.md").read_text()
    rows = [r for r in md.splitlines() if r.startswith("| fig")]
    assert len(rows) == 2 + 2 * 8
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        nums = [float(c) for c in cells if re.fullmatch(r"-?\d+(\.\d+)?|nan", c)]
        assert nums and all(math.isfinite(x) or math.isnan(x) for x in nums)
    # Table numbers agree with the returned values.
    clear = out["obstacles"]["fig6"]["a_none|paper"]["min_clearance_m"]  # type: ignore[index]
    assert f"{clear * 1e3:.2f}" in md


def test_bad_steps_scale() -> None:
    with pytest.raises(ValueError, match="steps-scale"):
        reproduce.main(["--steps-scale", "0"])
