"""PID-Lagrangian PPO (cc_rl.experiments.lagrangian.PIDLagrange, PPOPIDLagrangian, train.py --algo ppo-pid): the
controller against closed forms, the multiplier through a run and its resume, and bad input."""

import json
import math

import numpy as np
import pytest

from cc_rl.experiments.lagrangian import DualAscent, PIDLagrange, PPOLagrangian, PPOPIDLagrangian


def _run(pid, costs):
    return [pid.update(c) for c in costs]


def test_the_integral_term_alone_is_dual_ascent_with_step_ki_and_never_winds_up_below_zero():
    costs = [5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 2.5]  # limit 2: above, then below long enough to hit 0
    pid = PIDLagrange(cost_limit=2.0, kp=0.0, ki=0.1, kd=0.0, delta_p_ema_alpha=0.0, integral=0.05, value=0.05)
    sgd = DualAscent(cost_limit=2.0, value=0.05, lr=0.1, optimizer="sgd")
    lam = _run(pid, costs)
    assert lam == pytest.approx([sgd.update(c) for c in costs], abs=1e-15)  # a second implementation
    # closed form: 0.05 + 0.3 t up to 0.95, then down by 0.2 per step to 0 (not below), then up from 0 at once
    want = [0.35, 0.65, 0.95, 0.75, 0.55, 0.35, 0.15, 0.0, 0.1, 0.15]
    assert lam == pytest.approx(want, abs=1e-12)


def test_the_proportional_term_alone_is_kp_times_the_ema_of_the_error():
    a, kp, e = 0.9, 0.5, 4.0
    pid = PIDLagrange(cost_limit=1.0, kp=kp, ki=0.0, kd=0.0, delta_p_ema_alpha=a, integral=0.0, value=0.0)
    lam = _run(pid, [1.0 + e] * 6)
    assert lam == pytest.approx([kp * e * (1 - a**t) for t in range(1, 7)], rel=1e-12)
    # below the limit the P term is negative and lambda is clipped at 0, without memory of the clip
    pid = PIDLagrange(cost_limit=10.0, kp=kp, ki=0.0, kd=0.0, delta_p_ema_alpha=a, integral=0.0, value=0.0)
    assert _run(pid, [0.0] * 3) == [0.0, 0.0, 0.0] and pid.delta_p == pytest.approx(-10.0 * (1 - a**3))


def test_the_derivative_term_alone_reacts_to_a_rising_cost_against_its_value_d_delay_updates_ago():
    a, kd, D, J = 0.8, 2.0, 3, 6.0
    pid = PIDLagrange(cost_limit=100.0, kp=0.0, ki=0.0, kd=kd, d_delay=D, delta_d_ema_alpha=a, integral=0.0, value=0.0)
    lam = _run(pid, [J] * 8)
    c = [0.0] + [J * (1 - a**t) for t in range(1, 9)]  # the cost EMA, c[0] = 0 before any update
    assert lam == pytest.approx([kd * (c[t] - c[max(0, t - D)]) for t in range(1, 9)], rel=1e-12)
    assert len(pid.cost_history) == D
    assert _run(pid, [0.0, 0.0])[-1] == 0.0  # a falling cost: no derivative push (and no pull below 0)


def test_lambda_is_clipped_at_penalty_max_while_the_integral_keeps_its_own_value():
    pid = PIDLagrange(cost_limit=0.0, kp=0.0, ki=1.0, kd=0.0, penalty_max=2.5, integral=0.0, value=0.0)
    assert _run(pid, [1.0, 1.0, 1.0, 1.0]) == [1.0, 2.0, 2.5, 2.5] and pid.integral == 4.0


@pytest.mark.parametrize(
    "field, value",
    [("kp", -0.1), ("ki", math.nan), ("kd", math.inf), ("d_delay", 0), ("delta_p_ema_alpha", 1.0), ("penalty_max", 0.0)],
)
def test_bad_gains_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        PIDLagrange(cost_limit=1.0, **{field: value})


def test_a_start_above_the_cap_is_refused():
    with pytest.raises(ValueError, match=r"lambda_init \(500\) must not exceed penalty_max \(100\)"):
        PIDLagrange(cost_limit=1.0, value=500.0, integral=500.0)


def _pid_args(tmp, n, limit="0", extra=()):
    return [
        "--algo", "ppo-pid", "--scenario", "transient", "-n", str(n), "--seed", "0", "-f", str(tmp),
        "--n-envs", "8", "--eval-freq", "640", "--eval-episodes", "2", "--save-freq", "640", "--cost-limit", limit,
        "-v", "0", "--env-kwargs", "max_episode_steps:40",
        "-params", "n_steps:40", "batch_size:80", "n_epochs:1", "policy_kwargs:{net_arch: [16]}", "lambda_init:0.5",
        "pid_kp:0.2", "pid_kd:0.05", "pid_d_delay:2", *extra,
    ]  # fmt: skip


def _logged(run, *tags):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {t: [] for t in tags}
    for ev in sorted((run / "tb").glob("*/events.out.tfevents.*")):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        for t in tags:
            out[t] += [e.value for e in acc.Scalars(t)]
    return out


@pytest.mark.slow
def test_the_pid_state_survives_resume_and_the_logged_lambda_is_a_replay_of_the_logged_costs(tmp_path, cli):
    assert cli("train.py", *_pid_args(tmp_path, 640)).returncode == 0
    run = tmp_path / "ppo-pid" / "transient_residual_seed0"
    m = PPOPIDLagrangian.load(str(run / "final_model.zip"), device="cpu")
    assert isinstance(m.lagrange, PIDLagrange) and m.lagrange.t == 2 and m.lagrange.kp == 0.2 and m.lagrange.d_delay == 2
    r = cli("train.py", *_pid_args(tmp_path, 1600), "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    m2 = PPOPIDLagrangian.load(str(run / "final_model.zip"), device="cpu")
    assert m2.lagrange.t == 5  # 2 + 3 more rollouts, from the saved state
    logs = _logged(run, "lagrangian/lambda", "lagrangian/episode_cost", "lagrangian/pid_i")
    replay = PIDLagrange(cost_limit=0.0, kp=0.2, kd=0.05, d_delay=2, integral=0.5, value=0.5)
    assert len(logs["lagrangian/lambda"]) == len(logs["lagrangian/episode_cost"]) == 5
    for jc, lam, i in zip(logs["lagrangian/episode_cost"], logs["lagrangian/lambda"], logs["lagrangian/pid_i"]):
        assert replay.update(jc) == pytest.approx(lam, rel=1e-6) and replay.integral == pytest.approx(i, rel=1e-6)
    # (the replay reads float32 costs from tensorboard: equal to the run's float64 ones to float32 precision)
    assert replay.value == pytest.approx(m2.lagrange.value, rel=1e-6)
    assert replay.cost_history == pytest.approx(m2.lagrange.cost_history, rel=1e-6)
    # above the limit (every transient episode collides at the start) lambda has risen from its start
    assert m2.lagrange.value > 0.5 and min(logs["lagrangian/episode_cost"]) > 0
    with pytest.raises(ValueError, match=r"load it with PPOPIDLagrangian \(--algo ppo-pid\)"):
        PPOLagrangian.load(str(run / "final_model.zip"), device="cpu")


@pytest.mark.slow
def test_below_the_limit_a_short_run_lowers_lambda_step_by_step(tmp_path, cli):
    # cost limit 100 colliding steps, far above a 40-step episode's cost: each update moves the integral
    # by ki * (cost - 100), about -0.07 from the start of 0.5 (P and D off, so lambda is the integral)
    extra = ("pid_ki:0.001", "pid_kp:0", "pid_kd:0")
    r = cli("train.py", *_pid_args(tmp_path, 960, limit="100", extra=extra))
    assert r.returncode == 0, r.stderr[-2000:]
    logs = _logged(tmp_path / "ppo-pid" / "transient_residual_seed0", "lagrangian/lambda", "lagrangian/episode_cost")
    lam, cost = logs["lagrangian/lambda"], logs["lagrangian/episode_cost"]
    assert len(lam) == 3 and np.all(np.diff([0.5, *lam]) < 0) and lam[-1] > 0
    assert lam == pytest.approx(0.5 + 0.001 * np.cumsum(np.subtract(cost, 100.0)), rel=1e-5)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--algo", "ppo-pid", "-params", "pid_kp:-1"], "pid kp must be a finite number >= 0, got -1"),
        (["--algo", "ppo-pid", "-params", "pid_ki:.nan"], "pid ki must be a finite number >= 0, got nan"),
        (["--algo", "ppo-pid", "-params", "pid_d_delay:0"], "pid d_delay must be an integer >= 1"),
        (["--algo", "ppo-pid", "--cost-limit", "-2"], "cost_limit must be a finite number >= 0"),
        (["--algo", "ppo", "-params", "pid_kp:0.1"], "unknown hyperparameter(s) ['pid_kp'] for ppo"),
        (["--algo", "ppo-pid", "-params", "lambda_lr:0.1"], "unknown hyperparameter(s) ['lambda_lr'] for ppo-pid"),
        (["--algo", "ppo-lag", "-params", "pid_kd:0.1"], "unknown hyperparameter(s) ['pid_kd'] for ppo-lag"),
        (["--algo", "ppo-pid", "-params", "pid_delta_p_ema_alpha:1.0"], "pid delta_p_ema_alpha must be a number >= 0 and < 1"),
        (["--algo", "ppo-pid", "-params", "lambda_init:-1"], "lambda_init (integral) must be a finite number >= 0, got -1"),
        # a base class's parameter PPO's own constructor does not take, and SB3's private load switch
        (["--algo", "ppo-pid", "-params", "monitor_wrapper:false"], "unknown hyperparameter(s) ['monitor_wrapper'] for ppo-pid"),
        (["--algo", "ppo", "-params", "_init_setup_model:false"], "unknown hyperparameter(s) ['_init_setup_model'] for ppo"),
    ],
)
def test_bad_pid_input_is_one_line_and_nothing_is_written(tmp_path, args, needle, capsys):
    from cc_rl.experiments.train import main

    assert main([*args, "-n", "64", "-f", str(tmp_path / "runs")]) == 2  # in process: train.py's own entry
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err[-500:]
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_a_cost_limit_changed_on_resume_is_one_line_and_the_run_is_untouched(tmp_path, cli):
    assert cli("train.py", *_pid_args(tmp_path, 320)).returncode == 0
    run = tmp_path / "ppo-pid" / "transient_residual_seed0"
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    r = cli("train.py", *_pid_args(tmp_path, 640, limit="5"), "--resume")
    assert r.returncode == 2 and "--cost-limit cannot change on --resume" in r.stderr and "Traceback" not in r.stderr
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
    assert json.loads((run / "config.json").read_text())["hyperparams"]["cost_limit"] == 0.0
