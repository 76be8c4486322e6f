"""The package's shape: no module uses another module's underscore names, and no two cc_rl modules
import each other (directly or in function bodies). Read from the source with ``ast``, so an import
hidden in a function counts as much as one at the top."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Set, Tuple

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cc_rl"


def module_name(path: Path, package: Path = PACKAGE) -> str:
    rel = path.relative_to(package.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def is_module(name: str, package: Path = PACKAGE) -> bool:
    """``cc_rl.x.y`` names a module or package of cc_rl (not an attribute)."""
    path = package.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def resolve_from(mod: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def scan(package: Path = PACKAGE) -> Tuple[Dict[str, Set[str]], List[str]]:
    """Each module's imported cc_rl modules, and every use of another module's underscore name."""
    graph: Dict[str, Set[str]] = {}
    private_uses: List[str] = []
    for path in sorted(package.rglob("*.py")):
        mod = module_name(path, package)
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), str(path))
        deps: Set[str] = set()
        aliases: Dict[str, str] = {}  # local name -> cc_rl module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("cc_rl"):
                        deps.add(a.name)
                        aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom):
                src = resolve_from(mod, is_pkg, node)
                if not src.startswith("cc_rl"):
                    continue
                for a in node.names:
                    full = f"{src}.{a.name}"
                    if is_module(full, package):  # a submodule: an edge to it (a private module is the package's own)
                        deps.add(full)
                        aliases[a.asname or a.name] = full
                    else:
                        deps.add(src)
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            private_uses.append(f"{mod}: from {src} import {a.name}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                if (
                    node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and not is_module(f"{aliases[node.value.id]}.{node.attr}", package)
                ):
                    private_uses.append(f"{mod}: {node.value.id}.{node.attr} ({aliases[node.value.id]})")
        deps.discard(mod)
        graph[mod] = deps
    return graph, private_uses


def test_the_scan_catches_a_planted_circle_and_private_name_even_in_function_bodies(tmp_path):
    pkg = tmp_path / "cc_rl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("_secret = 1\n\ndef f():\n    from cc_rl.b import g\n    return g\n")
    (pkg / "b.py").write_text("import cc_rl.a as A\n\ndef g():\n    return A._secret\n")
    (pkg / "c.py").write_text("from cc_rl.a import _secret\n")
    graph, private = scan(pkg)
    assert graph["cc_rl.a"] == {"cc_rl.b"} and graph["cc_rl.b"] == {"cc_rl.a"}
    assert sorted(private) == ["cc_rl.b: A._secret (cc_rl.a)", "cc_rl.c: from cc_rl.a import _secret"]
    assert mutual_imports(graph) == [("cc_rl.a", "cc_rl.b")]


#: Private names of other libraries that cc_rl reaches for, each for a reason of its own.
FOREIGN_PRIVATE = {
    "caching._CacheLocator": "numba: the cache locator class cc_rl's on-disk cache subclasses",
    "caching.CacheImpl._locator_classes": "numba: where a cache locator is installed",
    "argparse._StoreTrueAction": "argparse: telling boolean flags apart when a run is read back into flags",
    "argparse._StoreFalseAction": "argparse: as above",
    "trial._trial_id": "optuna: the trial's number in its study, for the run folder",
}


def instance_private_uses(package: Path = PACKAGE) -> List[str]:
    """Every ``obj._name`` read in a module that does not itself define ``_name`` (a method, a class
    attribute, or an attribute it assigns), other than through ``self``, ``cls`` or ``super()``, and
    not in :data:`FOREIGN_PRIVATE`: private state of an object reached from outside its class's module."""
    out = []
    for path in sorted(package.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        own: Set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                own.add(node.attr)
        bodies = [tree.body] + [n.body for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]
        for stmt in (st for body in bodies for st in body):  # module and class attributes, not a function's locals
            for target in stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target] if isinstance(stmt, ast.AnnAssign) else []:
                own.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
                continue
            v = node.value
            if (isinstance(v, ast.Name) and v.id in ("self", "cls")) or (isinstance(v, ast.Call) and ast.unparse(v.func) == "super"):
                continue
            if node.attr in own or ast.unparse(node) in FOREIGN_PRIVATE:
                continue
            out.append(f"{module_name(path, package)}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_instance_scan_catches_private_state_read_from_another_module(tmp_path):
    pkg = tmp_path / "cc_rl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("class A:\n    def __init__(self):\n        self._n = 1\n\ndef f(a):\n    return a._n\n")
    (pkg / "b.py").write_text("def g(a):\n    _n = 2\n    return a._n + super()._m()\n")
    assert instance_private_uses(pkg) == ["cc_rl.b:3: a._n"]  # a local of the same name does not own it


def test_no_module_reads_private_state_of_another_modules_objects():
    assert instance_private_uses() == []


def mutual_imports(graph: Dict[str, Set[str]]) -> List[Tuple[str, str]]:
    return sorted({(min(a, b), max(a, b)) for a, ds in graph.items() for b in ds if b in graph and a in graph[b]})


def test_no_module_uses_another_modules_underscore_names():
    _, private = scan()
    assert private == []


def test_no_two_cc_rl_modules_import_each_other():
    graph, _ = scan()
    assert mutual_imports(graph) == []


def test_every_package_of_cc_rl_is_listed_for_the_wheel():
    """pyproject.toml lists the packages by hand (configs/ is mapped into cc_rl.configs): a new
    subpackage missing from the list would be absent from a built wheel though every test here passes."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {module_name(p.parent / "__init__.py") for p in PACKAGE.rglob("__init__.py")}
    found |= {"cc_rl.configs." + p.parent.name for p in (PACKAGE.parent / "configs").glob("*/*.y*ml")} | {"cc_rl.configs"}
    assert found == listed


def raw_empties_in_compiled_code(package: Path = PACKAGE) -> List[str]:
    """Every ``np.empty``/``np.empty_like`` call inside an ``@njit`` function: compiled code takes its
    scratch from :mod:`cc_rl._nb.alloc`, whose poisoned build the tests compare with the normal one."""
    found = []
    for path in sorted(package.rglob("*.py")):
        for fn in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(fn, ast.FunctionDef):
                continue
            jitted = any("jit" in ast.unparse(d.func if isinstance(d, ast.Call) else d) for d in fn.decorator_list)
            if path.name == "alloc.py" or not jitted:  # (alloc's own njit functions are the allocator)
                continue
            for node in ast.walk(fn):
                f = node.func if isinstance(node, ast.Call) else None
                if isinstance(f, ast.Attribute) and f.attr in ("empty", "empty_like") and isinstance(f.value, ast.Name):
                    found.append(f"{module_name(path, package)}.{fn.name}: {f.value.id}.{f.attr}")
    return found


def test_the_scan_catches_a_raw_empty_in_a_planted_kernel(tmp_path):
    pkg = tmp_path / "cc_rl"
    pkg.mkdir()
    (pkg / "k.py").write_text(
        "import numpy as np\nfrom numba import njit\n\n@njit(cache=True)\ndef kernel(n):\n    return np.empty(n)\n\n"
        "def python_side(n):\n    return np.empty(n)\n"
    )
    assert raw_empties_in_compiled_code(pkg) == ["cc_rl.k.kernel: np.empty"]


def test_compiled_code_allocates_scratch_only_through_the_poisonable_allocator():
    assert raw_empties_in_compiled_code() == []


#: The floors of the package, bottom first (docs/architecture.md draws them): a module imports only
#: from its own floor or those below. Each floor is a list of module-name patterns (fnmatch); a module
#: takes the first floor one of whose patterns it matches.
FLOORS: List[Tuple[str, List[str]]] = [
    (
        "infrastructure",
        ["cc_rl", "cc_rl._moved", "cc_rl._numba_cache", "cc_rl._nb", "cc_rl._nb.jit", "cc_rl._nb.alloc", "cc_rl._nb.layouts"]
        + ["cc_rl._pcg64", "cc_rl.config", "cc_rl.resources", "cc_rl.seeds", "cc_rl.metrics", "cc_rl.cli", "cc_rl.safety"]
        + ["cc_rl.envs.threads"],
    ),
    ("the numpy references", ["cc_rl.reference", "cc_rl.reference.*", "cc_rl.multi_segment", "cc_rl.multi_segment.kinematics"]),
    ("compiled maths", ["cc_rl._nb.*"]),
    (
        "observations, scenarios and policies",
        ["cc_rl.envs.layout", "cc_rl.rollout", "cc_rl.scenarios", "cc_rl.scenarios.*", "cc_rl.policies", "cc_rl.policies.*"]
        + ["cc_rl.multi_segment.ekf", "cc_rl.multi_segment.planner", "cc_rl.multi_segment.mpc", "cc_rl.multi_segment.scenarios"],
    ),
    ("environments", ["cc_rl.envs", "cc_rl.envs.*"]),
    ("experiment tools", ["cc_rl.experiments", "cc_rl.experiments.*", "cc_rl.multi_segment.*", "cc_rl.docs_site"]),
]

#: Imports that reach a floor above, each for a reason of its own (today one, in a function body).
UPWARD_IMPORTS = {
    ("cc_rl.envs.policy_base", "cc_rl.experiments.evaluate"): "a residual env on a SAVED model reads it as evaluate.py does "
    "(load_model, model_spec: the run's config.json, its algorithm and its observation), at construction",
}


def floor_of(module: str, floors: List[Tuple[str, List[str]]] = FLOORS) -> int:
    """The index of ``module``'s floor in ``floors`` (ValueError for a module on none)."""
    from fnmatch import fnmatchcase

    for i, (_, patterns) in enumerate(floors):
        if any(fnmatchcase(module, p) for p in patterns):
            return i
    raise ValueError(f"{module} is on no floor of tests/test_architecture.py's FLOORS")


def upward_imports(graph: Dict[str, Set[str]], floors: List[Tuple[str, List[str]]] = FLOORS) -> List[str]:
    return sorted(
        f"{a} ({floors[floor_of(a, floors)][0]}) -> {b} ({floors[floor_of(b, floors)][0]})"
        for a, ds in graph.items()
        for b in ds
        if b in graph and floor_of(b, floors) > floor_of(a, floors) and (a, b) not in UPWARD_IMPORTS
    )


def test_the_floor_scan_catches_a_planted_import_of_a_floor_above(tmp_path):
    pkg = tmp_path / "cc_rl"
    (pkg / "low").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "low" / "__init__.py").write_text("")
    (pkg / "low" / "a.py").write_text("def f():\n    from cc_rl.high import g\n    return g\n")
    (pkg / "high.py").write_text("from cc_rl.low import a\n\ndef g():\n    return a\n")
    floors = [("low", ["cc_rl", "cc_rl.low", "cc_rl.low.*"]), ("high", ["cc_rl.high"])]
    graph, _ = scan(pkg)
    assert upward_imports(graph, floors) == ["cc_rl.low.a (low) -> cc_rl.high (high)"]
    with pytest.raises(ValueError, match="cc_rl.elsewhere is on no floor"):
        floor_of("cc_rl.elsewhere", floors)


def test_every_module_is_on_a_floor_and_imports_only_from_its_floor_or_below():
    graph, _ = scan()
    for module in graph:
        floor_of(module)
    assert upward_imports(graph) == []


def test_every_import_of_cc_rl_names_a_module_on_disk():
    """An import through a 2.3 name (``cc_rl.learnability``, kept working by cc_rl/_moved.py) has no file,
    so the floors above could not place it: the package itself imports every module by its own name."""
    graph, _ = scan()
    assert sorted(f"{a} -> {b}" for a, ds in graph.items() for b in ds if b not in graph) == []


def test_the_module_scan_sees_an_import_through_an_old_name(tmp_path):
    pkg = tmp_path / "cc_rl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from cc_rl.learnability import main\n    return main\n")
    graph, _ = scan(pkg)
    assert graph["cc_rl.a"] == {"cc_rl.learnability"} and "cc_rl.learnability" not in graph


def test_every_listed_upward_import_still_exists():
    """A listed exception that the code no longer needs is removed from the list, not kept as a licence."""
    graph, _ = scan()
    assert [edge for edge in UPWARD_IMPORTS if edge[1] not in graph.get(edge[0], set())] == []
