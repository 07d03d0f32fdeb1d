"""The import rule (docs/contracts.md, *Imports*), checked on every module's syntax tree.

Imports flow one way, ``core <- kitti <- proposals <- frustum <- detector <- active``; ``eval`` never
imports ``active``; ``core`` imports no stage; no stage imports the command-line package ``frustal``; no
stage imports another stage's command-line module (``*.cli``). Imports inside functions count too.

The seams between modules: a private name (``_name``) is imported only within its own package, and a
command-line module stands on public functions, never on another command-line module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: a stage may import the stages at or below its own rank
RANK = {"core": 0, "kitti": 1, "proposals": 2, "frustum": 3, "detector": 4, "active": 5}
#: eval may import everything below active
ALLOWED = {name: {s for s, r in RANK.items() if r <= rank} for name, rank in RANK.items()}
ALLOWED["eval"] = ALLOWED["detector"] | {"eval"}
ALLOWED["configs"] = set()
STAGES = tuple(ALLOWED)
#: packages that stages may not import at all, whatever their rank
FORBIDDEN = {"frustal"}


def package_of(module: str) -> str:
    """The package a module (dotted name) belongs to: itself for a package's ``__init__``."""
    return module.removesuffix(".__init__") if module.endswith(".__init__") else module.rsplit(".", 1)[0]


def _from_module(node: ast.ImportFrom, module: str) -> str:
    """The absolute module name of ``from X import ...`` in `module`."""
    if not node.level:
        return node.module or ""
    parts = package_of(module).split(".")  # relative: resolve against this module's package
    base = ".".join(parts[: len(parts) - node.level + 1])
    return f"{base}.{node.module}" if node.module else base


def imported_modules(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`, the module `module` (dotted name);
    ``from a import b`` counts as importing ``a`` and ``a.b`` (b may be a submodule)."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            name = _from_module(node, module)
            found.append((node.lineno, name))
            found += [(node.lineno, f"{name}.{a.name}") for a in node.names if a.name != "*"]
    return found


def seam_violations(source: str, module: str) -> list[str]:
    """Every import of `source` (module `module`) across a seam: a private name (``_x``, not ``__x__``)
    from a module of another package, or anything from another command-line module (``*.cli``) into a
    command-line module."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.ImportFrom):
            continue
        name = _from_module(node, module)
        where = f"{module}:{node.lineno} imports from {name}"
        is_package = (REPO / name.replace(".", "/") / "__init__.py").is_file()
        home = name if is_package else package_of(name)
        private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
        if private and home != package_of(module):
            out.append(f"{where} the private {', '.join(private)}: only its own package may")
        if module.endswith(".cli") and name.endswith(".cli") and name != module:
            out.append(f"{where}: a command-line module uses public functions, not another command's module")
    return out


def violations(source: str, module: str) -> list[str]:
    """Every import of `source` (module `module`, e.g. ``"eval.tables"``) that breaks the rule."""
    stage = module.split(".")[0]
    own_cli = f"{stage}." if stage in STAGES else None
    out = []
    for line, name in imported_modules(source, module):
        top = name.split(".")[0]
        where = f"{module}:{line} imports {name}"
        if top in FORBIDDEN:
            out.append(f"{where}: no stage imports the command-line package {top!r}")
        elif top in STAGES and top not in ALLOWED[stage]:
            out.append(f"{where}: {stage} may import only {sorted(ALLOWED[stage]) or 'no stage'}")
        elif top in STAGES and name.split(".")[-1] == "cli" and not name.startswith(own_cli):
            out.append(f"{where}: a stage never imports another stage's command-line module")
    return out


def stage_modules() -> list[tuple[str, Path]]:
    mods = []
    for stage in STAGES:
        for path in sorted((REPO / stage).rglob("*.py")):
            rel = path.relative_to(REPO).with_suffix("")
            mods.append((".".join(rel.parts), path))
    return mods


def test_every_stage_module_follows_the_import_rule() -> None:
    mods = stage_modules()
    assert len(mods) > 60 and {m.split(".")[0] for m, _ in mods} == set(STAGES)
    bad = [v for module, path in mods for v in violations(path.read_text(), module)]
    assert not bad, "imports against the rule (docs/contracts.md, Imports):\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "module, source",
    [
        ("eval.ledger_io", "from active.ledger import comparable_config"),
        ("eval.tables", "def f():\n    import active.runner\n"),
        ("core.io", "import kitti"),
        ("core.config", "from detector import model"),
        ("kitti.dataset", "from proposals.base import ProposalSource"),
        ("frustum.build", "import detector.model as m"),
        ("detector.checkpoint", "from frustal import __version__"),
        ("active.runner", "from frustum.cli import extract_store"),
        ("active.loop", "from frustum import cli"),
        ("eval.report", "import frustal.cli"),
    ],
)
def test_an_import_against_the_rule_is_found(module: str, source: str) -> None:
    assert violations(source, module)


@pytest.mark.parametrize(
    "module, source",
    [
        (
            "eval.ledger_io",
            "from core.ledger_schema import STEP_COLUMNS\nfrom frustum.store import open_store",
        ),
        ("active.runner", "from frustum.pipeline import extract_store\nimport kitti, core.io"),
        ("frustum.cli", "from frustum.pipeline import extract_store\nfrom . import preview"),
        ("kitti.synth.cli", "from kitti.synth.generate import generate\nfrom ..synth import camera"),
        ("proposals.__init__", "from .base import get_source\nfrom . import cli"),
    ],
)
def test_imports_along_the_rule_pass(module: str, source: str) -> None:
    assert violations(source, module) == []


#: the training machinery every trainer shares (the epoch loop, its hooks, the state file) ...
SHARED_TRAINING = ("detector.train_loop", "detector.hooks", "detector.train_state")
#: ... knows no particular network, its data or its loss
NETWORK_TRAINING = (
    "detector.model",
    "detector.train",
    "detector.ensemble",
    "detector.losses",
    "detector.train_data",
)


def _imports_of(module: str) -> list[str]:
    path = REPO / (module.replace(".", "/") + ".py")
    return [name for _, name in imported_modules(path.read_text(), module)]


def test_the_shared_training_modules_import_no_network_training() -> None:
    bad = [
        f"{module} imports {name}"
        for module in SHARED_TRAINING
        for name in _imports_of(module)
        if any(name == n or name.startswith(n + ".") for n in NETWORK_TRAINING)
    ]
    assert not bad, "the epoch loop and its hooks serve every trainer:\n" + "\n".join(bad)


def test_one_network_training_does_not_import_the_ensembles() -> None:
    # detector.ensemble builds on detector.train, never the other way round
    assert not [n for n in _imports_of("detector.train") if n.startswith("detector.ensemble")]
    assert "detector.train" in _imports_of("detector.ensemble")


#: the grid and what runs its cells: the executors are its plug-ins, so none of them may import back into it
GRID_MODULES = (
    "active.grid",
    "active.cells",
    "active.executors",
    "active.pool_executor",
    "active.ray_executor",
)


def import_graph(prefix: str) -> dict[str, set[str]]:
    """Every module under `prefix` -> the modules under `prefix` it imports (inside functions too)."""
    found = [(m, p) for m, p in stage_modules() if m.startswith(prefix)]
    mods = {m.removesuffix(".__init__") for m, _ in found}
    graph: dict[str, set[str]] = {}
    for module, path in found:
        m = module.removesuffix(".__init__")
        deps = set()
        for _, name in imported_modules(path.read_text(), module):
            parts = name.split(".")
            known = [".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in mods]
            if known:  # the module itself, not a name inside it
                deps.add(known[0])
        graph[m] = deps - {m}
    return graph


def circle_through(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """A path of imports from `start` back to `start`, or None."""
    stack, seen = [(start, [start])], set()
    while stack:
        node, path = stack.pop()
        for dep in sorted(graph.get(node, ())):
            if dep == start:
                return [*path, start]
            if dep not in seen:
                seen.add(dep)
                stack.append((dep, [*path, dep]))
    return None


def test_a_circle_of_imports_is_found() -> None:
    graph = {"a.grid": {"a.loop", "a.ray"}, "a.ray": {"a.cells"}, "a.cells": {"a.grid"}, "a.loop": set()}
    assert circle_through(graph, "a.grid") == ["a.grid", "a.ray", "a.cells", "a.grid"]
    assert circle_through(graph, "a.loop") is None


def test_the_grid_and_its_executors_import_no_circle() -> None:
    graph = import_graph("active.")
    assert set(GRID_MODULES) <= set(graph)
    circles = [" -> ".join(c) for m in GRID_MODULES if (c := circle_through(graph, m)) is not None]
    assert not circles, "a circle of imports through the grid:\n" + "\n".join(circles)


def test_every_module_keeps_to_the_seams() -> None:
    mods = [*stage_modules(), *((f"frustal.{p.stem}", p) for p in sorted((REPO / "frustal").glob("*.py")))]
    bad = [v for module, path in mods for v in seam_violations(path.read_text(), module)]
    assert not bad, "imports across a seam:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "module, source, across",
    [
        ("active.labelling.cli", "def f():\n    from active.cli import _open_run, _strategy_of\n", True),
        ("active.labelling.cli", "from active.cli import ACTIONS", True),
        ("active.labelling.desk", "from active.loop import _kept_answers", True),
        ("eval.tables", "from core.io import _atomic_write", True),
        ("active.labelling.cli", "from active.runs import ledger_strategy, open_run", False),
        ("kitti.synth.camera", "from kitti.synth.textures import _noise_textures", False),
        ("kitti.synth.lidar", "from .textures import _noise_textures\nfrom . import __version__", False),
        ("active.cli", "from active.cells import cell_lock", False),
    ],
)
def test_an_import_across_a_seam_is_told_from_one_along_it(module: str, source: str, across: bool) -> None:
    assert bool(seam_violations(source, module)) == across
