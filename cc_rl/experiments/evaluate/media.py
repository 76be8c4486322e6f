"""What an evaluation draws: the plots, one video per policy, and two policies side by side on one
test episode."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from cc_rl.cli import UserError, write_atomic
from cc_rl.experiments.evaluate.cells import make_envs, policy_for
from cc_rl.experiments.evaluate.specs import PolicySpec


def _savefig(fig: Any, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def write_plots(
    out: Path, rows: List[Dict[str, Any]], agg: Dict[str, Dict[str, Any]], trajs: Dict[str, Dict[str, Any]], scenarios: List[str]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = list(agg)
    x = np.arange(len(scenarios))
    w = 0.8 / max(1, len(labels))
    # one distinct colour per policy (the default cycle repeats after 10)
    colours = plt.get_cmap("tab20" if len(labels) > 10 else "tab10")(np.arange(len(labels)) % 20)
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.6 * len(scenarios) + 2), 6), sharex=True)
    for ax, m, title in ((axes[0], "success_rate", "success rate"), (axes[1], "collision_rate", "collision rate")):
        for j, lab in enumerate(labels):
            mean = np.array([agg[lab][sc][m]["mean"] for sc in scenarios])
            lo = np.array([agg[lab][sc][m]["ci_low"] for sc in scenarios])
            hi = np.array([agg[lab][sc][m]["ci_high"] for sc in scenarios])
            ax.bar(x + (j - (len(labels) - 1) / 2) * w, mean, w, yerr=[mean - lo, hi - mean], capsize=2, label=lab, color=colours[j])
        ax.set_ylabel(title)
        ax.set_ylim(0, 1.05)
    axes[1].set_xticks(x, scenarios)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[0].set_title("95% bootstrap CIs")
    _savefig(fig, out / "success_collision.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, len(scenarios), figsize=(3.2 * len(scenarios), 3.6), squeeze=False, sharey=True)
    for ax, sc in zip(axes[0], scenarios):
        data = [[1000 * r["min_clearance_m"] for r in rows if r["policy"] == lab and r["scenario"] == sc] for lab in labels]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), [str(i) for i in range(len(labels))])
        ax.axhline(0.0, color="r", lw=0.8)
        ax.set_title(sc)
    axes[0][0].set_ylabel("min clearance per episode (mm)")
    fig.text(0.5, -0.02, "  ".join(f"{i}: {lab}" for i, lab in enumerate(labels)), ha="center", fontsize=7, wrap=True)
    _savefig(fig, out / "clearance.png")
    plt.close(fig)

    sc = "paper-body" if "paper-body" in scenarios else scenarios[0]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for lab in labels:
        t = trajs.get(f"{lab}|{sc}")
        if t is None or len(t.get("tip_error_m", [])) == 0:
            continue
        steps = np.arange(1, len(t["tip_error_m"]) + 1)
        axes[0].plot(steps, 1000 * np.asarray(t["tip_error_m"]), label=lab)
        axes[1].plot(steps, 1000 * np.asarray(t["clearance_m"]), label=lab)
    axes[0].set_ylabel("true tip error (mm)")
    axes[1].set_ylabel("true body clearance (mm)")
    axes[1].axhline(0.0, color="r", lw=0.8)
    for ax in axes:
        ax.set_xlabel("step (dt = 25 ms)")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"example trajectory: {sc}, episode 0")
    _savefig(fig, out / "trajectory.png")
    plt.close(fig)


def write_videos(out: Path, specs: List[PolicySpec], scenario: str, seed: int) -> None:
    """One MP4 per policy of episode 0 on ``scenario`` (needs the env's rgb_array render + moviepy)."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise UserError("--video needs moviepy (pip install 'cc_rl[video]')") from None
    from gymnasium.wrappers import RecordVideo

    from cc_rl.rollout import run_episodes
    from cc_rl.seeds import eval_seeds

    for spec in specs:
        env = make_envs(spec, scenario, 1, render_mode="rgb_array")[0]
        name = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in spec.label)
        env = RecordVideo(env, str(out / "videos"), name_prefix=f"{name}_{scenario}", episode_trigger=lambda i: i == 0, disable_logger=True)
        run_episodes([env], policy_for(spec, [env]), eval_seeds(seed, 1))
        env.close()


def side_by_side_episode(rows: List[Dict[str, Any]], a: str, b: str, scenario: str) -> Tuple[int, str]:
    """The test episode to show ``a`` beside ``b``: the first where ``a`` collides and ``b`` does not
    (else where their outcomes differ, else episode 0), and why it was chosen."""
    out = {(r["policy"], int(r["episode"])): r for r in rows if r["scenario"] == scenario}
    eps = sorted(e for (p, e) in out if p == a and (b, e) in out)
    for test, why in (
        (lambda x, y: x["collided"] and not y["collided"], f"the first test episode in which {a} collides and {b} does not"),
        (lambda x, y: x["success"] != y["success"], f"the first test episode in which {a} and {b} differ in success"),
    ):
        for e in eps:
            if test(out[(a, e)], out[(b, e)]):
                return e, why
    return 0, "test episode 0"


def write_side_by_side(
    path: Path, specs: Sequence[PolicySpec], scenario: str, episode: int, seed: int, caption: str, every: int = 2
) -> None:
    """An animated GIF of ``specs`` side by side on one test episode (the env's own frames, with its
    legend and readout, and the policy's name above each), every ``every``-th step, in real time."""
    from cc_rl.rollout import takes_episode_start
    from cc_rl.seeds import eval_seeds

    envs = [make_envs(sp, scenario, 1, render_mode="rgb_array")[0] for sp in specs]
    pols = [policy_for(sp, [e]) for sp, e in zip(specs, envs)]
    stateful = [takes_episode_start(p) for p in pols]
    s = eval_seeds(seed, episode + 1)[episode]
    obs = [e.reset(seed=s)[0] for e in envs]
    done = [False] * len(envs)
    frames, last = [], [e.render() for e in envs]
    t = 0
    while not all(done):
        for i, (e, p) in enumerate(zip(envs, pols)):
            if done[i]:
                continue
            kw = {"episode_start": np.array([t == 0])} if stateful[i] else {}
            a, _ = p.predict(obs[i], deterministic=True, **kw)
            obs[i], _, term, trunc, _ = e.step(a)
            done[i] = bool(term or trunc)
            last[i] = e.render()
        if t % every == 0 or all(done):
            frames.append(side_by_side_frame(last, [sp.label for sp in specs], f"{scenario}: {caption} (reset seed {s})"))
        t += 1
    for e in envs:
        e.close()
    save_gif(path, frames, int(round(1000 * every * envs[0].unwrapped.arm.dt_s)))


def side_by_side_frame(frames: Sequence[np.ndarray], labels: Sequence[str], caption: str, size: int = 320) -> Any:
    """One GIF frame (a 64-colour PIL image): the env frames ``frames`` side by side, each resized to
    ``size`` pixels square under its label, and ``caption`` on a line above them."""
    from PIL import Image, ImageDraw

    canvas = Image.new("RGB", (size * len(frames), size + 34), "white")
    draw = ImageDraw.Draw(canvas)
    for i, (label, fr) in enumerate(zip(labels, frames)):
        canvas.paste(Image.fromarray(fr).resize((size, size), Image.Resampling.LANCZOS), (i * size, 34))
        draw.text((i * size + 6, 2), label[:48], fill="black")
    draw.text((6, 18), caption, fill="#555555")
    return canvas.convert("P", palette=Image.Palette.ADAPTIVE, colors=64)


def save_gif(path: Path, frames: Sequence[Any], frame_ms: int) -> None:
    """``frames`` (PIL images) as a looping GIF at ``frame_ms`` per frame, written atomically."""
    rest = list(frames[1:])
    write_atomic(
        Path(path),
        lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=rest, duration=frame_ms, loop=0, optimize=True),
    )
