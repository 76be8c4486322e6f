"""The docs site's generated pages, from the code's own tables (MkDocs Material, ``mkdocs.yml``).

Generated, never written by hand:

* one page per registered env id (:data:`cc_rl.ENTRY_POINTS`, :data:`cc_rl.GOAL_ENTRY_POINTS`): the
  env module's docstring (observation, action, reward, termination, info tables), the spaces of the
  env as ``gymnasium.make`` builds it, and every config knob with its default and its documentation
  (:func:`cc_rl.envs.tendon_arm_avoid.default_config`'s list, the config dataclasses' field comments);
* one page per scenario file in ``configs/scenarios/`` with a clip of the ``tuned`` planner on test
  episode 0 (:func:`cc_rl.experiments.evaluate.write_side_by_side`), the file's parameters and its text;
* the leaderboard from ``baselines/results/aggregate.json``: per scenario, every evaluated policy's
  success and collision rates with their bootstrap CIs;
* the home page and the API reference page (mkdocstrings ``:::`` blocks of :data:`API_MODULES`).

``python -m cc_rl.docs_site OUT_DIR`` writes them into ``OUT_DIR``. ``mkdocs build --strict`` runs this
module as a hook (``hooks:`` in ``mkdocs.yml``): the pages are added to the site in memory, the clips
are cached in ``build/docs-cache/`` (keyed by a hash of cc_rl's source and configs), and images that the
hand-written ``docs/*.md`` pages take from the repository (``../baselines/...``) are copied into the site.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import importlib
import inspect
import io
import json
import re
import textwrap
import tokenize
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import cc_rl
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, SensorConfig, TaskConfig
from cc_rl.resources import config_dir, read_yaml

if TYPE_CHECKING:
    from mkdocs.config.defaults import MkDocsConfig
    from mkdocs.structure.files import Files
    from mkdocs.structure.pages import Page

#: Modules whose docstrings make the API reference page.
API_MODULES: Tuple[str, ...] = (
    "cc_rl.envs.tendon_arm_avoid",
    "cc_rl.envs.goal",
    "cc_rl.envs.vector",
    "cc_rl.experiments.sb3_vec_env",
    "cc_rl.config",
    "cc_rl.scenarios",
    "cc_rl.policies",
    "cc_rl.safety",
    "cc_rl.policies.cbf",
    "cc_rl.policies.mpc",
    "cc_rl.experiments.dagger",
    "cc_rl.experiments.evaluate",
    "cc_rl.metrics",
    "cc_rl.experiments.stats",
)
#: The config sections of the env and their dataclasses (the order of ``default_config()``).
CONFIG_SECTIONS: Tuple[Tuple[str, type], ...] = (
    ("arm", ArmConfig),
    ("sensor", SensorConfig),
    ("ekf", EKFConfig),
    ("planner", PlannerConfig),
    ("task", TaskConfig),
)
#: The policy, evaluation seed and episode of the scenario clips, and every how many steps a frame is kept.
CLIP_POLICY, CLIP_SEED, CLIP_EPISODE, CLIP_EVERY = "tuned", 0, 0, 10
#: Where the hook caches the clips, relative to the folder of ``mkdocs.yml`` (gitignored).
CACHE_DIR = Path("build") / "docs-cache"
#: The published evaluation the leaderboard is generated from, relative to the repository root.
AGGREGATE_JSON = Path("baselines") / "results" / "aggregate.json"

_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|obj):`~?([^`]+)`")
_BULLET = re.compile(r"^\* ``(\w+)`` \(([^)]*)\): (.*)$")
_REPO_LINK = re.compile(r"\]\(\.\./([^)\s#]+)\)")


def markdown(text: str) -> str:
    """Docstring text as Markdown: Sphinx roles (``:func:`x```) become code spans of their target."""
    return _ROLE.sub(lambda m: f"``{m.group(1)}``", text)


def env_slug(env_id: str) -> str:
    """The page name of an env id: ``cc_rl/TendonArmAvoid-v1`` -> ``TendonArmAvoid-v1``."""
    return env_id.split("/")[-1]


def _cell(value: Any) -> str:
    return f'`"{value}"`' if isinstance(value, str) else f"`{value!r}`"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> List[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in row) + " |" for row in rows]
    return out + [""]


# --------------------------------------------------------------------------------------------------
# Env pages


def field_comments(cls: type) -> Dict[str, str]:
    """Each dataclass field's trailing comment in ``cls``'s source (its documentation), ``""`` where none."""
    src = textwrap.dedent(inspect.getsource(cls))
    comments = {
        t.start[0]: t.string.lstrip("#").strip() for t in tokenize.generate_tokens(io.StringIO(src).readline) if t.type == tokenize.COMMENT
    }
    body = ast.parse(src).body[0]
    assert isinstance(body, ast.ClassDef)
    return {
        n.target.id: comments.get(n.end_lineno or n.lineno, "")
        for n in body.body
        if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)
    }


def top_level_knobs(default_config: Any = None) -> Dict[str, Tuple[str, str]]:
    """``name -> (type, documentation)`` from a ``default_config``'s docstring list (default: the
    one-segment env's, :func:`cc_rl.envs.tendon_arm_avoid.default_config`)."""
    if default_config is None:
        from cc_rl.envs.tendon_arm_avoid import default_config

    out: Dict[str, Tuple[str, str]] = {}
    last = ""
    for line in inspect.getdoc(default_config).splitlines():  # type: ignore[union-attr]
        m = _BULLET.match(line)
        if m:
            last = m.group(1)
            out[last] = (m.group(2), m.group(3))
        elif last and line.startswith("  "):
            out[last] = (out[last][0], out[last][1] + " " + line.strip())
        else:
            last = ""
    return out


def _space(space: Any) -> str:
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return "`Dict(" + ", ".join(f"{k}: Box({v.shape}, {v.dtype})" for k, v in space.spaces.items()) + ")`"
    if (
        isinstance(space, spaces.Box)
        and space.low.size
        and (space.low == space.low.flat[0]).all()
        and (space.high == space.high.flat[0]).all()
    ):
        return f"`Box({space.low.flat[0]:g}, {space.high.flat[0]:g}, {space.shape}, {space.dtype})`"
    return f"`Box(low, high, {space.shape}, {space.dtype})` (bounds per entry: the table below)"


def config_tables(config: Mapping[str, Any], default_config: Any = None) -> List[str]:
    """The knobs of an env's resolved ``config`` (documented by ``default_config``'s docstring, see
    :func:`top_level_knobs`): the top-level ones, then one table per section."""
    knobs = top_level_knobs(default_config)
    lines = ["## Configuration knobs", ""]
    lines += [
        "Every knob of `default_config()` with the default of this id. Give any of them in `config` (nested by "
        "section) or as a keyword argument of `gymnasium.make` (flat field names work too: `max_episode_steps=200`). "
        "`None`: inherited, from the scenario's `sensor:` block or the base planner's preset; the dataclass default "
        "is shown beside it.",
        "",
    ]
    rows = [(f"`{k}`", knobs[k][0], _cell(config[k]), markdown(knobs[k][1])) for k in config if not isinstance(config[k], dict)]
    lines += _table(("knob", "type", "default", "documentation"), rows)
    for section, cls in CONFIG_SECTIONS:
        lines += [f"### `{section}`: `{cls.__name__}`", "", f"*In `default_config()`:* {markdown(knobs[section][1])}", ""]
        lines += [markdown(inspect.getdoc(cls) or ""), ""]
        docs, base = field_comments(cls), cls()
        rows = []
        for f in dataclasses.fields(cls):
            value, default = config[section][f.name], getattr(base, f.name)
            shown = _cell(value) if value is not None else f"`None` (`{cls.__name__}`: {_cell(default)})"
            rows.append((f"`{section}.{f.name}`", str(f.type), shown, markdown(docs.get(f.name, ""))))
        lines += _table(("knob", "type", "default", "documentation"), rows)
    return lines


def env_page(env_id: str, entry_point: str) -> str:
    """The page of one registered env id: the class, its spaces, its module docstring and its knobs."""
    import gymnasium as gym

    module_name, class_name = entry_point.split(":")
    module = importlib.import_module(module_name)
    cls = getattr(module, class_name)
    env = gym.make(env_id)
    try:
        u: Any = env.unwrapped
        task: Any = getattr(u, "task_env", u)  # a goal env steps a task env
        spec = gym.spec(env_id)
        lines = [f"# `{env_id}`", "", markdown(inspect.getdoc(cls) or ""), ""]
        rows = [
            ("make", f'`gymnasium.make("{env_id}", scenario="random")`'),
            ("entry point", f"`{entry_point}`"),
            (
                "vector entry point",
                f"`{spec.vector_entry_point}`" if spec.vector_entry_point else "none (Gymnasium's sync/async vectorisation)",
            ),
            ("action space", _space(env.action_space)),
            ("observation space", _space(env.observation_space)),
            ("render modes", ", ".join(f"`{m}`" for m in u.metadata["render_modes"]) + f" at {u.metadata['render_fps']} fps"),
        ]
        lines += _table(("property", "value"), rows)
        doc = inspect.getdoc(module) or ""
        summary, _, rest = doc.partition("\n")
        lines += [markdown(summary), "", markdown(rest.strip()), ""]
        if task is not u:
            task_id = cc_rl.RESIDUAL_ENV_ID if task.residual else cc_rl.ENV_ID
            lines += [
                f"Action space, starting state, episode end and info: as the task, [`{task_id}`]({env_slug(task_id)}.md).",
                "",
            ]
        lines += config_tables(task.config, getattr(importlib.import_module(type(task).__module__), "default_config", None))
        return "\n".join(lines)
    finally:
        env.close()


def env_pages() -> Dict[str, str]:
    """``envs/<slug>.md -> page`` for every registered id."""
    entries = {**cc_rl.ENTRY_POINTS, **cc_rl.GOAL_ENTRY_POINTS, **cc_rl.MULTI_SEGMENT_ENTRY_POINTS}
    return {f"envs/{env_slug(i)}.md": env_page(i, e) for i, e in entries.items()}


# --------------------------------------------------------------------------------------------------
# Scenario pages


def scenario_names() -> List[str]:
    """The bundled scenarios' names (``configs/scenarios/*.yaml``, :data:`cc_rl.scenarios.SCENARIOS`)."""
    from cc_rl.scenarios import SCENARIOS

    return list(SCENARIOS)


def _flatten(data: Mapping[str, Any], prefix: str = "") -> List[Tuple[str, Any]]:
    out: List[Tuple[str, Any]] = []
    for k, v in data.items():
        if isinstance(v, Mapping) and v:
            out += _flatten(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def scenario_page(name: str) -> str:
    """The page of scenario ``name``: its clip, what it tests (the file's header comment), its parameters and its file."""
    from cc_rl.seeds import eval_seeds

    path = config_dir() / "scenarios" / f"{name}.yaml"
    text = path.read_text()
    data = read_yaml(path, "scenario file")
    header = [ln[1:].strip() for ln in text.splitlines()[: next(i for i, ln in enumerate(text.splitlines()) if not ln.startswith("#"))]]
    seed = eval_seeds(CLIP_SEED, CLIP_EPISODE + 1)[CLIP_EPISODE]
    lines = [
        f"# Scenario `{name}`",
        "",
        f"> {data.get('description', '')}",
        "",
        f"![{name}: the {CLIP_POLICY} planner on test episode {CLIP_EPISODE}]({name}.gif)",
        "",
        f"*The `{CLIP_POLICY}` planner on test episode {CLIP_EPISODE} (reset seed {seed}), every {CLIP_EVERY}th step; "
        "the true body solid, the EKF estimate dashed.* "
        f'`gymnasium.make("{cc_rl.ENV_ID}", scenario="{name}")`; results: [leaderboard](../leaderboard.md#{name}).',
        "",
        "## What it tests",
        "",
        " ".join(header),
        "",
        "## Parameters",
        "",
    ]
    lines += _table(("parameter", "value"), [(f"`{k}`", _cell(v)) for k, v in _flatten(data)])
    lines += [f"## The file: `configs/scenarios/{name}.yaml`", "", "```yaml", text.rstrip(), "```", ""]
    return "\n".join(lines)


def source_hash() -> str:
    """A hash of cc_rl's source and configs: a cached clip is reused only while both are unchanged."""
    from cc_rl._numba_cache import package_stamp  # the hash of cc_rl's source the compiled kernels are keyed by

    h = hashlib.sha256(repr((CLIP_POLICY, CLIP_SEED, CLIP_EPISODE, CLIP_EVERY, package_stamp())).encode())
    root = config_dir()
    for p in sorted(root.rglob("*.y*ml")):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:16]


def scenario_clip(name: str, cache: Path, key: str) -> bytes:
    """The GIF of scenario ``name`` (rendered by :func:`cc_rl.experiments.evaluate.write_side_by_side`), cached in
    ``cache`` under ``key`` (:func:`source_hash`)."""
    from cc_rl.experiments.evaluate import parse_policies, write_side_by_side

    path = cache / f"{name}-{key}.gif"
    if not path.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        for stale in cache.glob(f"{name}-*.gif"):  # clips of an older source
            stale.unlink()
        caption = f"{CLIP_POLICY} planner, test episode {CLIP_EPISODE}"
        write_side_by_side(path, parse_policies([CLIP_POLICY]), name, CLIP_EPISODE, CLIP_SEED, caption, every=CLIP_EVERY)
    return path.read_bytes()


# --------------------------------------------------------------------------------------------------
# Leaderboard


def privileged_labels(kinds: Mapping[str, str]) -> List[str]:
    """The baselines of ``kinds`` (label -> ``"baseline"`` or ``"model"``) that read the hidden true state:
    upper references, not deployable controllers (each built by :func:`cc_rl.policies.make_policy` to ask it)."""
    import gymnasium as gym

    from cc_rl.policies import make_policy

    env = gym.make(cc_rl.ENV_ID)
    try:
        return [lab for lab, kind in kinds.items() if kind == "baseline" and getattr(make_policy(lab, env=env), "privileged", False)]
    finally:
        env.close()


def leaderboard_page(aggregate: Mapping[str, Any], images: Mapping[str, str], plot: Optional[str] = None) -> str:
    """Per scenario, the policies of an ``evaluate.py`` aggregate sorted by success rate (then fewer
    collisions), privileged references last; ``images``: scenario -> clip path shown beside its table;
    ``plot``: the path of the evaluation's success/collision figure, shown first."""
    from cc_rl.metrics import format_ci

    meta, results = aggregate["meta"], aggregate["results"]
    kinds = {lab: meta["policies"][lab]["kind"] for lab in results}
    refs = privileged_labels(kinds)
    privileged = {lab: lab in refs for lab in results}
    conf = int(round(100 * meta["confidence"]))
    lines = [
        "# Leaderboard",
        "",
        f"Generated from `{AGGREGATE_JSON.as_posix()}` (`{meta['command']}`): {meta['episodes']} test episodes per policy and "
        f"scenario, evaluation seed {meta['eval_seed']} (reset seeds {meta['reset_seeds'][0]}-{meta['reset_seeds'][1]}), "
        f"mean [{conf}% percentile-bootstrap CI, {meta['bootstrap_resamples']} resamples]. Success: the true tip within "
        "the goal tolerance at the last step and no collision. Sorted by success rate, then by collision rate; a trained "
        "agent has one row per training seed. *Privileged* policies read the hidden true state: upper references, not "
        "deployable controllers, listed last.",
        "",
    ]
    if plot is not None:
        lines += [f"![success and collision rates per policy and scenario]({plot})", ""]
    for sc in meta["scenarios"]:
        ranked = sorted(
            results,
            key=lambda lab: (privileged[lab], -results[lab][sc]["success_rate"]["mean"], results[lab][sc]["collision_rate"]["mean"], lab),
        )
        lines += [f"## {sc}", "", f"Scenario: [`{sc}`](scenarios/{sc}.md).", ""]
        if sc in images:
            lines += [f"![{sc}: the {CLIP_POLICY} planner]({images[sc]}){{ width=320 }}", ""]
        rows = []
        for rank, lab in enumerate(ranked, 1):
            r = results[lab][sc]
            kind = kinds[lab] + (", privileged" if privileged[lab] else "")
            rows.append(
                (
                    "reference" if privileged[lab] else str(rank),
                    f"`{lab}`",
                    kind,
                    format_ci(r["success_rate"], "{:.2f}"),
                    format_ci(r["collision_rate"], "{:.2f}"),
                )
            )
        lines += _table(("rank", "policy", "kind", f"success [{conf}% CI]", f"collision [{conf}% CI]"), rows)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Home and API


def home_page(scenarios: Sequence[str]) -> str:
    """The home page: the package docstring and where everything is."""
    doc = inspect.getdoc(cc_rl) or ""
    summary, _, rest = doc.partition("\n")
    envs = ", ".join(f"[`{i}`](envs/{env_slug(i)}.md)" for i in (*cc_rl.ENTRY_POINTS, *cc_rl.GOAL_ENTRY_POINTS))
    lines = [
        f"# cc_rl {cc_rl.__version__}",
        "",
        markdown(summary),
        "",
        markdown(rest.strip()),
        "",
        f"* **Environments**: {envs}.",
        "* **Scenarios**: " + ", ".join(f"[`{s}`](scenarios/{s}.md)" for s in scenarios) + ".",
        "* **[Leaderboard](leaderboard.md)** of the published evaluation; [results in detail](results.md).",
        "* **[The model](model.md)**: every equation simulated; **[architecture](architecture.md)**; **[API reference](api.md)**.",
        "",
    ]
    return "\n".join(lines)


def api_page() -> str:
    """The API reference: one mkdocstrings block per module of :data:`API_MODULES`."""
    lines = ["# API reference", "", "From the docstrings (read statically by griffe)."]
    for mod in API_MODULES:
        lines += ["", f"::: {mod}"]
    return "\n".join(lines) + "\n"


def generate(root: Path, cache: Path) -> Dict[str, Any]:
    """Every generated page and clip: ``path in the site -> text or bytes``; ``root``: the repository."""
    names = scenario_names()
    pages: Dict[str, Any] = {"index.md": home_page(names), "api.md": api_page(), **env_pages()}
    images: Dict[str, str] = {}
    key = source_hash()
    for name in names:
        pages[f"scenarios/{name}.md"] = scenario_page(name)
        pages[f"scenarios/{name}.gif"] = scenario_clip(name, cache, key)
        images[name] = f"scenarios/{name}.gif"
    agg = root / AGGREGATE_JSON
    plot = agg.with_name("success_collision.png")
    if plot.is_file():
        pages[plot.name] = plot.read_bytes()
    pages["leaderboard.md"] = leaderboard_page(json.loads(agg.read_text()), images, plot.name if plot.is_file() else None)
    return pages


# --------------------------------------------------------------------------------------------------
# MkDocs hook


def nav(pages: Iterable[str]) -> List[Any]:
    """The site's navigation over the generated and hand-written pages."""
    envs = [{p.split("/")[1][:-3]: p} for p in pages if p.startswith("envs/") and p.endswith(".md")]
    scenarios = [{p.split("/")[1][:-3]: p} for p in pages if p.startswith("scenarios/") and p.endswith(".md")]
    return [
        {"Home": "index.md"},
        {"Environments": envs},
        {"Scenarios": scenarios},
        {"Leaderboard": "leaderboard.md"},
        {"Results": "results.md"},
        {"Paper reproduction": "reproduction/results.md"},
        {"Model": "model.md"},
        {"Architecture": "architecture.md"},
        {"API reference": "api.md"},
    ]


_GENERATED: Dict[str, Any] = {}


def _root(config: "MkDocsConfig") -> Path:
    return Path(config.config_file_path).resolve().parent


def on_config(config: "MkDocsConfig") -> "MkDocsConfig":
    """Generate the pages (once per build) and set the navigation over them."""
    root = _root(config)
    _GENERATED.clear()
    _GENERATED.update(generate(root, root / CACHE_DIR))
    config.nav = nav(_GENERATED)
    return config


def on_files(files: "Files", config: "MkDocsConfig") -> "Files":
    """Add the generated pages and clips, and the repository files that hand-written pages link to as ``../<path>``."""
    from mkdocs.structure.files import File

    root = _root(config)
    for uri, content in _GENERATED.items():
        files.append(File.generated(config, uri, content=content))
    for page in list(files.documentation_pages()):
        for target in _REPO_LINK.findall(page.content_string):
            if files.get_file_from_path(target) is None and (root / target).is_file():
                files.append(File.generated(config, target, abs_src_path=str(root / target)))
    return files


def on_page_markdown(markdown_text: str, page: "Page", config: "MkDocsConfig", files: "Files") -> str:
    """Point a hand-written page's ``../<path>`` links at the copies :func:`on_files` added (pages at the top of docs/)."""
    if "/" in page.file.src_uri:
        return markdown_text
    return _REPO_LINK.sub(lambda m: f"]({m.group(1)})" if files.get_file_from_path(m.group(1)) else m.group(0), markdown_text)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description="Write the docs site's generated pages and clips (the mkdocs hook does the same in memory).")
    ap.add_argument("out", type=Path, help="folder to write into (created)")
    ap.add_argument("--root", type=Path, default=Path("."), help="the repository (where baselines/results/aggregate.json is)")
    args = ap.parse_args(argv)
    for uri, content in generate(args.root, args.out / ".clips").items():
        path = args.out / uri
        path.parent.mkdir(parents=True, exist_ok=True)
        (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
