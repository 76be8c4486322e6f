"""The cost-return front: the statistics are means with bootstrap CIs of the test episodes' costs,
returns and successes; a limit is judged by the cost's CI; the folders must be one evaluation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from cc_rl.experiments.front import _main, cost_limit_of, front_table, load_evaluations, verdict

COLUMNS = ["policy", "scenario", "episode", "seed", "success", "collided", "return", "cost"]


def _folder(path: Path, rows: list, reward_mode: str = "constrained", reset_seeds: tuple = (100, 119), episodes: int = 20) -> Path:
    path.mkdir(parents=True)
    meta = {"reward_mode": reward_mode, "reset_seeds": list(reset_seeds), "episodes": episodes, "scenarios": ["random"], "eval_seed": 0}
    (path / "aggregate.json").write_text(json.dumps({"meta": meta}))
    with open(path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return path


def _rows(label: str, costs, returns, successes, scenario: str = "random") -> list:
    return [
        {
            "policy": label,
            "scenario": scenario,
            "episode": i,
            "seed": 100 + i,
            "success": s,
            "collided": float(c > 0),
            "return": r,
            "cost": c,
        }
        for i, (c, r, s) in enumerate(zip(costs, returns, successes))
    ]


def test_the_cost_limit_is_read_from_a_lagrangian_label_and_nowhere_else():
    assert cost_limit_of("ppo-pid-residual[random,limit1,best_model]") == 1.0
    assert cost_limit_of("ppo-lag-residual[random,limit2.5,s0,model]") == 2.5
    assert cost_limit_of("ppo-pid-residual[random,limit0,best_model]") == 0.0
    assert cost_limit_of("ppo-pid-residual-tuned-limit25[random,best]") == 25.0  # a sweep's group name
    assert cost_limit_of("tuned") is None
    assert cost_limit_of("ppo-residual[random,unlimited,model]") is None


def test_a_limit_is_met_only_when_the_whole_cost_ci_is_within_it():
    assert verdict(0.2, 0.9, 1.0) == "met"
    assert verdict(0.2, 1.0, 1.0) == "met"
    assert verdict(0.5, 1.5, 1.0) == "undecided"
    assert verdict(1.01, 3.0, 1.0) == "missed"


def test_the_points_are_the_means_over_every_seed_and_episode_and_their_cis_cover_them():
    rng = np.random.default_rng(3)
    rows = []
    costs = {k: rng.poisson(3.0 + k, 200).astype(float) for k in range(2)}
    for k in range(2):
        rows += _rows(f"ppo-pid-residual[random,limit1,s{k},best_model]", costs[k], -costs[k] * 2.0, (costs[k] == 0).astype(float))
    const = _rows("tuned", [4.0] * 200, [-10.0] * 200, [1.0] * 200)
    table = front_table(rows + const, [r["policy"] for r in rows[::200]] + ["tuned"], ["random"], reps=500)
    cell = table["ppo-pid-residual[random,limit1,best_model]"]["random"]
    pooled = np.concatenate([costs[0], costs[1]])
    assert cell["cost"]["value"] == pytest.approx(pooled.mean())
    assert cell["return"]["value"] == pytest.approx(-2.0 * pooled.mean())
    assert cell["success"]["value"] == pytest.approx(np.mean(pooled == 0))
    assert cell["cost"]["ci_low"] < cell["cost"]["value"] < cell["cost"]["ci_high"]
    # a 95 % CI of a mean of 400 Poisson draws: about +-1.96 sqrt(var / n) (the bootstrap's is close to it)
    half = 1.96 * pooled.std() / np.sqrt(pooled.size)
    assert (cell["cost"]["ci_high"] - cell["cost"]["ci_low"]) / 2 == pytest.approx(half, rel=0.25)
    assert cell["seeds"] == ["ppo-pid-residual[random,limit1,s0,best_model]", "ppo-pid-residual[random,limit1,s1,best_model]"]
    assert cell["limit"] == 1.0 and cell["verdict"] == "missed"
    flat = table["tuned"]["random"]
    assert flat["cost"] == {"value": 4.0, "ci_low": 4.0, "ci_high": 4.0}
    assert "limit" not in flat and "verdict" not in flat


def test_the_same_policy_in_two_folders_counts_once_and_must_agree(tmp_path):
    a = _folder(tmp_path / "a", _rows("tuned", [1.0, 2.0], [-1.0, -2.0], [0.0, 0.0]), episodes=2)
    b = _folder(
        tmp_path / "b",
        _rows("tuned", [1.0, 2.0], [-1.0, -2.0], [0.0, 0.0]) + _rows("mpc", [0.0, 0.0], [-3.0, -3.0], [1.0, 1.0]),
        episodes=2,
    )
    rows, labels, _ = load_evaluations([str(a), str(b)])
    assert labels == ["tuned", "mpc"] and len(rows) == 4
    c = _folder(tmp_path / "c", _rows("tuned", [1.0, 5.0], [-1.0, -2.0], [0.0, 0.0]), episodes=2)
    with pytest.raises(ValueError, match="tuned on random episode 1 differs"):
        load_evaluations([str(a), str(c)])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: _folder(p, _rows("tuned", [1.0], [-1.0], [0.0]), reward_mode="v1"), "needs the constrained task"),
        (lambda p: _folder(p, _rows("tuned", [1.0], [-1.0], [0.0]), reset_seeds=(5, 24)), "other test episodes"),
        (lambda p: p, "not an evaluate.py output folder"),
    ],
)
def test_bad_folders_are_one_line_and_nothing_is_written(tmp_path, capsys, make, message):
    good = _folder(tmp_path / "good", _rows("tuned", [1.0], [-1.0], [0.0]))
    bad = make(tmp_path / "bad")
    out = tmp_path / "out"
    assert _main([str(good), str(bad), "--out", str(out), "--no-plot"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_the_command_writes_the_table_json_and_plot(tmp_path, capsys):
    rows = _rows("tuned", [3.0, 4.0, 5.0], [-9.0, -8.0, -7.0], [0.0, 1.0, 0.0])
    rows += _rows("ppo-pid-residual[random,limit1,s0,best_model]", [0.0, 1.0, 0.0], [-5.0, -6.0, -4.0], [1.0, 1.0, 0.0])
    rows += _rows("ppo-pid-residual[random,limit5,s0,best_model]", [2.0, 3.0, 4.0], [-3.0, -2.0, -1.0], [1.0, 1.0, 1.0])
    ev = _folder(tmp_path / "ev", rows, episodes=3)
    out = tmp_path / "front"
    assert _main([str(ev), "--out", str(out), "--bootstrap", "200"]) == 0
    doc = json.loads((out / "front.json").read_text())
    assert doc["front"]["ppo-pid-residual[random,limit5,best_model]"]["random"]["cost"]["value"] == pytest.approx(3.0)
    md = (out / "front.md").read_text()
    # sorted by cost: the limit-1 agent first, tuned last
    order = [line.split(" | ")[0].lstrip("| ") for line in md.splitlines() if line.startswith("| ") and "policy" not in line]
    assert order == ["ppo-pid-residual[random,limit1,best_model]", "ppo-pid-residual[random,limit5,best_model]", "tuned"]
    assert (out / "front.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_a_policy_not_evaluated_on_a_scenario_has_no_point_there(tmp_path, capsys):
    rows = _rows("tuned", [1.0, 2.0], [-1.0, -2.0], [0.0, 1.0]) + _rows("tuned", [0.0, 0.0], [-1.0, -1.0], [1.0, 1.0], scenario="transient")
    rows += _rows("mpc", [0.0, 0.0], [-3.0, -3.0], [1.0, 1.0])
    ev = _folder(tmp_path / "ev", rows, episodes=2)
    out = tmp_path / "front"
    assert _main([str(ev), "--out", str(out), "--scenarios", "random,transient", "--bootstrap", "100"]) == 0
    front = json.loads((out / "front.json").read_text())["front"]
    assert set(front["mpc"]) == {"random"} and set(front["tuned"]) == {"random", "transient"}
