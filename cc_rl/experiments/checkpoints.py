"""Training checkpoints that survive a crash: written atomically, pruned, resumed from the newest complete one.

A checkpoint of ``num_timesteps = N`` is a set of files in the run's ``checkpoints/`` folder (SB3's
names, so SB3 tools read them):

=====================================  ===================================================
``rl_model_replay_buffer_N_steps.pkl``  SAC/TD3's replay buffer (off-policy algorithms only)
``rl_model_vecnormalize_N_steps.pkl``   the reward normaliser's statistics (when there is one)
``rl_model_N_steps.zip``                the model (weights, optimiser, step count, and any
                                        extra state of the algorithm, e.g. a Lagrange multiplier)
=====================================  ===================================================

Each file is written under a temporary name (``.tmp<pid>_<name>``) and renamed, and the model's zip
comes last: the zip's presence marks the set complete. A ``kill -9`` at any moment therefore leaves
either the complete new checkpoint or only a stray temporary file, which :func:`clean_stale` removes.
:func:`load_newest` still checks that every file of a set loads, and falls back to the next older set
(saying why) should one be damaged some other way (a full disk, a copy cut short).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple

from stable_baselines3.common.callbacks import BaseCallback

from cc_rl.cli import FileLock, write_atomic

_MODEL_RE = re.compile(r"rl_model_(\d+)_steps\.zip")


def model_path(ckpt_dir: Path, steps: int) -> Path:
    return Path(ckpt_dir) / f"rl_model_{steps}_steps.zip"


def replay_buffer_path(ckpt_dir: Path, steps: int) -> Path:
    return Path(ckpt_dir) / f"rl_model_replay_buffer_{steps}_steps.pkl"


def vecnormalize_path(ckpt_dir: Path, steps: int) -> Path:
    return Path(ckpt_dir) / f"rl_model_vecnormalize_{steps}_steps.pkl"


def checkpoints(ckpt_dir: Path) -> List[Tuple[int, Path]]:
    """The checkpoints in ``ckpt_dir`` whose model zip exists, as ``(num_timesteps, zip path)``, newest first."""
    out = []
    for p in Path(ckpt_dir).glob("rl_model_*_steps.zip"):
        m = _MODEL_RE.fullmatch(p.name)
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out, reverse=True)


def save_checkpoint(model: Any, ckpt_dir: Path, replay_buffer: bool = True, keep: int = 0) -> Path:
    """Write the checkpoint of ``model`` at its ``num_timesteps``: replay buffer (if ``replay_buffer``
    and the model has one), reward normaliser (if the model's env is a VecNormalize), model zip last;
    then :func:`prune` to the newest ``keep`` (0: prune nothing). Returns the zip's path."""
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    n = int(model.num_timesteps)
    if replay_buffer and getattr(model, "replay_buffer", None) is not None:
        write_atomic(replay_buffer_path(ckpt_dir, n), model.save_replay_buffer)
    vn = model.get_vec_normalize_env()
    if vn is not None:
        write_atomic(vecnormalize_path(ckpt_dir, n), vn.save)
    path = model_path(ckpt_dir, n)
    write_atomic(path, model.save)
    prune(ckpt_dir, keep)
    return path


_COMPANION_RE = re.compile(r"rl_model_(?:replay_buffer|vecnormalize)_(\d+)_steps\.pkl")


def prune(ckpt_dir: Path, keep: int) -> List[int]:
    """Delete all but the newest ``keep`` checkpoints (``keep <= 0``: keep all), companions included,
    and the companions of sets whose zip never arrived (a kill mid-checkpoint) older than the newest
    zip; returns the step counts deleted. The model zip goes first, so a set never looks complete."""
    sets = checkpoints(ckpt_dir)
    gone = []
    if keep > 0:
        for n, p in sets[keep:]:
            for f in (p, replay_buffer_path(ckpt_dir, n), vecnormalize_path(ckpt_dir, n)):
                f.unlink(missing_ok=True)
            gone.append(n)
    if sets:
        zips = {n for n, _ in sets}
        for f in Path(ckpt_dir).glob("rl_model_*_steps.pkl"):
            m = _COMPANION_RE.fullmatch(f.name)
            if m and int(m.group(1)) not in zips and int(m.group(1)) < sets[0][0]:
                f.unlink(missing_ok=True)
    return gone


def set_aside(ckpt_dir: Path, steps: Sequence[int], keep: int = 3) -> Path:
    """Move the checkpoint sets of ``steps`` (passed over by a resume) into ``ckpt_dir/skipped/``, so
    that they neither count among the kept ones nor get picked by a later resume, and prune that
    folder to its newest ``keep`` sets (``keep <= 0``: all; kills that repeat do not fill the disk);
    returns the folder."""
    dest = Path(ckpt_dir) / "skipped"
    for n in steps:
        for f in (model_path(ckpt_dir, n), replay_buffer_path(ckpt_dir, n), vecnormalize_path(ckpt_dir, n)):
            if f.exists():
                dest.mkdir(exist_ok=True)
                os.replace(f, dest / f.name)
    if dest.is_dir():
        prune(dest, keep)
    return dest


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(ckpt_dir: Path) -> List[Path]:
    """Remove the temporary files left by writers that were killed (their pid no longer runs); returns them."""
    stale = []
    for f in sorted(Path(ckpt_dir).glob(".tmp*")) if Path(ckpt_dir).is_dir() else []:
        m = re.match(r"\.tmp(\d+)_", f.name)
        if m is None or not _alive(int(m.group(1))) or int(m.group(1)) == os.getpid():
            f.unlink(missing_ok=True)
            stale.append(f)
    return stale


class RunLock(FileLock):
    """An exclusive lock on a run folder (``<run>/.lock``, :class:`cc_rl.cli.FileLock`) until
    :meth:`release` or the end of the process: a second trainer on the same run is refused instead of
    sharing its checkpoints (RuntimeError naming the folder and the other trainer's pid)."""

    def __init__(self, run_dir: Path) -> None:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        super().__init__(Path(run_dir) / ".lock", f"run folder {run_dir} is in use by another trainer")


class AtomicCheckpointCallback(BaseCallback):
    """SB3 callback: :func:`save_checkpoint` every ``save_freq`` calls (env steps / n_envs), then
    :func:`prune` to the newest ``keep``. Replaces SB3's ``CheckpointCallback``, whose writes are not
    atomic (a kill during the write of a replay buffer left a truncated file that broke every resume)."""

    def __init__(self, save_freq: int, ckpt_dir: str | Path, keep: int = 3, replay_buffer: bool = True, verbose: int = 0) -> None:
        super().__init__(verbose)
        if save_freq < 1:
            raise ValueError(f"save_freq must be >= 1 (calls between checkpoints), got {save_freq}")
        self.save_freq, self.ckpt_dir, self.keep, self.replay_buffer = int(save_freq), Path(ckpt_dir), int(keep), replay_buffer

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            path = save_checkpoint(self.model, self.ckpt_dir, self.replay_buffer, self.keep)
            if self.verbose:
                print(f"checkpoint {path}")
        return True


def load_newest(algo_cls: Any, ckpt_dir: Path, env: Any, off_policy: bool, **load_kwargs: Any) -> Tuple[Any, Any, int, List[str]]:
    """Load the newest checkpoint of ``ckpt_dir`` that loads whole, onto ``env``.

    ``env`` may be a VecNormalize, whose statistics are then restored from the checkpoint's. Returns
    ``(model, env, num_timesteps, skipped)`` where ``skipped`` says, per newer checkpoint passed over,
    why; raises ``FileNotFoundError`` if none loads.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    skipped: List[str] = []
    for n, path in checkpoints(ckpt_dir):
        rb, vn = replay_buffer_path(ckpt_dir, n), vecnormalize_path(ckpt_dir, n)
        if off_policy and not rb.is_file():
            skipped.append(f"{path.name}: no replay buffer {rb.name}")
            continue
        if isinstance(env, VecNormalize) and not vn.is_file():
            skipped.append(f"{path.name}: no reward normaliser {vn.name}")
            continue
        try:
            venv = VecNormalize.load(str(vn), env.venv) if isinstance(env, VecNormalize) else env
            model = algo_cls.load(str(path), env=venv, **load_kwargs)
            if off_policy:
                model.load_replay_buffer(str(rb))
        except (MemoryError, KeyboardInterrupt):
            raise  # not a damaged file: the same set may load next time
        except Exception as e:  # noqa: BLE001 - any damaged file: fall back to the previous checkpoint
            skipped.append(f"{path.name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".rstrip(": "))
            continue
        return model, venv, int(model.num_timesteps), skipped
    raise FileNotFoundError(f"no complete checkpoint in {ckpt_dir}" + (f" ({'; '.join(skipped)})" if skipped else ""))


def report_skipped(skipped: List[str], file: Optional[Any] = None) -> None:
    for s in skipped:
        print(f"warning: skipped checkpoint {s}", file=file or sys.stderr)
