"""cc_rl.experiments.curves: learning curves (mean and spread over seeds) and the training-cost table."""

import json

import numpy as np
import pytest

from cc_rl.cli import UserError
from cc_rl.experiments import curves


def _run(folder, seed, success, collision, sps):
    d = folder / "ppo" / f"random_residual_seed{seed}"
    d.mkdir(parents=True)
    hist = [{"timesteps": 500_000 * (i + 1), "success_rate": s, "collision_rate": c} for i, (s, c) in enumerate(zip(success, collision))]
    (d / "evaluations.json").write_text(json.dumps(hist))
    (d / "config.json").write_text(
        json.dumps({"seed": seed, "algo": "ppo", "final_num_timesteps": 500_000 * len(success), "throughput_steps_per_s": [sps]})
    )


def test_curves_are_the_mean_and_range_over_seeds_and_the_table_says_the_cost(tmp_path):
    conf = tmp_path / "cfg"
    _run(conf, 0, [0.1, 0.3, 0.4], [0.7, 0.5, 0.4], 4000.0)
    _run(conf, 1, [0.2, 0.5, 0.2], [0.6, 0.3, 0.5], 5000.0)
    c = curves.load_configuration(conf)
    m = curves.mean_curve(c["runs"], "success")
    np.testing.assert_allclose(m["mean"], [0.15, 0.4, 0.3])
    np.testing.assert_allclose(m["lo"], [0.1, 0.3, 0.2])
    np.testing.assert_allclose(m["hi"], [0.2, 0.5, 0.4])
    table = curves.cost_table([c])
    # 1.5 M steps at 4500 steps/s = 5.6 min; the best mean point (success - collision) is at 1 M steps
    assert "| cfg | ppo | 2 | 1,500,000 | 4500 | 5.6 | 0.30 / 0.45 | 1,000,000: 0.40 / 0.40 |" in table
    assert curves.main([str(conf), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "learning_curves.png").stat().st_size > 0 and (tmp_path / "out" / "training_cost.md").is_file()


def test_a_folder_without_runs_is_a_one_line_error(tmp_path):
    with pytest.raises(UserError, match="no training runs"):
        curves.load_configuration(tmp_path)


def _dagger_run(folder, teacher, seed, labels, success, collision, episodes=64):
    folder.mkdir(parents=True)
    hist = [{"labels": n, "success_rate": s, "collision_rate": c} for n, s, c in zip(labels, success, collision)]
    (folder / "evaluations.json").write_text(json.dumps(hist))
    (folder / "config.json").write_text(json.dumps({"dagger": {"teacher": teacher, "seed": seed, "history": 1, "episodes": episodes}}))


def test_the_label_curve_is_the_mean_over_a_teachers_seeds_per_iteration(tmp_path):
    _dagger_run(tmp_path / "a", "mpc", 0, [100, 200], [0.1, 0.3], [0.6, 0.4])
    _dagger_run(tmp_path / "b", "mpc", 1, [110, 210], [0.2, 0.5], [0.5, 0.2])
    _dagger_run(tmp_path / "c", "mpc-oracle", 0, [90, 190], [0.0, 0.1], [0.9, 0.7])
    _dagger_run(tmp_path / "d", "mpc", 0, [1000], [0.7], [0.1], episodes=640)  # more episodes per iteration: its own curve
    out = tmp_path / "out"
    assert curves.main([str(tmp_path / d) for d in "abcd"] + ["--labels", "--out", str(out)]) == 0
    table = (out / "label_curves.md").read_text()
    assert "| mpc, 64 episodes/iteration | 2 | 1 | 205 | 0.40 | 0.30 |" in table  # (200 + 210) / 2, (0.3 + 0.5) / 2, (0.4 + 0.2) / 2
    assert "| mpc-oracle, 64 episodes/iteration | 1 | 0 | 90 | 0.00 | 0.90 |" in table
    assert "| mpc, 640 episodes/iteration | 1 | 0 | 1,000 | 0.70 | 0.10 |" in table
    assert (out / "label_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert curves.main([str(tmp_path), "--labels", "--out", str(out)]) == 2  # not a DAgger run: one line


def test_iterations_that_only_some_seeds_ran_are_the_mean_of_those_seeds(tmp_path):
    _dagger_run(tmp_path / "a", "mpc", 0, [100, 200], [0.1, 0.3], [0.6, 0.4])
    _dagger_run(tmp_path / "b", "mpc", 1, [110, 210, 310], [0.2, 0.5, 0.6], [0.5, 0.2, 0.1])  # resumed for one more
    out = tmp_path / "out"
    assert curves.main([str(tmp_path / d) for d in "ab"] + ["--labels", "--out", str(out)]) == 0
    table = (out / "label_curves.md").read_text()
    assert "| mpc, 64 episodes/iteration | 2 | 1 | 205 | 0.40 | 0.30 |" in table
    assert "| mpc, 64 episodes/iteration | 1 | 2 | 310 | 0.60 | 0.10 |" in table
