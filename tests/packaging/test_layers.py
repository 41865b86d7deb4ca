"""The import rule of the README's "Layers" section, read from every module's source with `ast`.

Library layers import only their own layer and those below; an application (train, evaluate,
bench, nwm_ros) imports the library and itself, never another application; the command modules
on top may compose applications. Nothing in nwm_core imports ROS (rclpy, message packages,
nwm_ros), and no library module parses command lines. Imports inside functions count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("nwm_core", "nwm_ros")

# Lowest first. A module belongs to the longest prefix that names it.
LIBRARY: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("nwm_core", "nwm_core.errors", "nwm_core.checkpoint")),
    ("ops", ("nwm_core.ops",)),
    ("model", ("nwm_core.model", "nwm_core.cache")),
    ("flow", ("nwm_core.flow",)),
    ("representation", ("nwm_core.representation", "nwm_core.trained_model")),
    ("data", ("nwm_core.data",)),
    ("sim", ("nwm_core.sim",)),
    ("planning", ("nwm_core.planning",)),
    ("serving", ("nwm_core.serving",)),
    ("route", ("nwm_core.route",)),
)
APPLICATIONS = ("nwm_core.train", "nwm_core.evaluate", "nwm_core.bench", "nwm_ros")
# The commands: `nwm`'s dispatchers and each application's own `cli` (`nwm train` ends with evaluate's
# serving tuning), so they may import any application.
COMMANDS = ("nwm_core.cli", "nwm_ros.cli", "nwm_ros.bench_cli",
            "nwm_core.train.cli", "nwm_core.evaluate.cli", "nwm_core.bench.cli")
ROS = ("rclpy", "nwm_ros", "nwm_msgs", "rosidl_runtime_py", "std_msgs", "sensor_msgs", "geometry_msgs", "nav_msgs",
       "action_msgs", "builtin_interfaces", "lifecycle_msgs", "rosgraph_msgs", "tf2_msgs")
COMMAND_LINE = ("argparse",)

# (importer, imported): known violations in files being fixed by their owners; each must still occur,
# so a fixed one has to leave this list.
KNOWN_VIOLATIONS: dict[tuple[str, str], str] = {}  # (importer, imported) -> why it is tolerated for now


def modules() -> dict[str, Path]:
    """Every module of the project: dotted name -> file."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def classify(name: str) -> tuple[str, int | str]:
    """('library', rank) | ('application', its package) | ('command', name) | ('outside', top package)."""
    if any(name == c for c in COMMANDS):
        return "command", name
    for app in APPLICATIONS:
        if _under(name, app):
            return "application", app
    best = max(((len(p), rank) for rank, (_, prefixes) in enumerate(LIBRARY) for p in prefixes if _under(name, p)),
               default=None)
    if best is not None:
        return "library", best[1]
    return "outside", name.split(".")[0]


def imports(name: str, source: str, is_package: bool, known: set[str]) -> list[tuple[str, int]]:
    """(imported module, line) for every import in `source`; `from a import b` names a.b when that is a module."""
    package = name if is_package else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.append((candidate if candidate in known else base, node.lineno))
    return found


def violation(importer: str, imported: str) -> str | None:
    """Why `importer` may not import `imported`, or None."""
    top = imported.split(".")[0]
    if _under(importer, "nwm_core") and top in ROS:
        return "nwm_core imports ROS"
    kind, where = classify(importer)
    if kind == "library" and top in COMMAND_LINE:
        return "a library layer parses command lines"
    if top not in PACKAGES:
        return None
    target_kind, target = classify(imported)
    if target_kind == "outside":
        return f"{imported} is in no layer: add it to the README's layers and to LIBRARY or APPLICATIONS"
    if kind == "library":
        if target_kind != "library":
            return f"library layer {LIBRARY[where][0]} imports the {target_kind} {target}"
        if target > where:
            return f"upward: layer {LIBRARY[where][0]} imports layer {LIBRARY[target][0]}"
    if kind == "application" and target_kind in ("application", "command") and target != where:
        return f"cross-application: {where} imports {imported}"
    return None


def all_violations() -> list[tuple[str, str, str]]:
    """(importer:line, imported, why) over the whole project, known violations included."""
    known = modules()
    found = []
    for name, path in known.items():
        kind, _ = classify(name)
        if kind == "outside":
            found.append((name, "", "module in no layer: add it to the README's layers and to this test"))
        for imported, line in imports(name, path.read_text(), path.name == "__init__.py", set(known)):
            why = violation(name, imported)
            if why:
                found.append((f"{name}:{line}", imported, why))
    return found


def test_imports_go_only_downward_and_applications_stay_apart():
    unexpected = [v for v in all_violations() if (v[0].split(":")[0], v[1]) not in KNOWN_VIOLATIONS]
    assert not unexpected, "import rule broken:\n" + "\n".join(f"  {a} -> {b}: {why}" for a, b, why in unexpected)


def test_every_known_violation_still_occurs():
    occurring = {(v[0].split(":")[0], v[1]) for v in all_violations()}
    stale = set(KNOWN_VIOLATIONS) - occurring
    assert not stale, f"fixed, so remove from KNOWN_VIOLATIONS: {sorted(stale)}"


def test_the_core_command_table_names_no_ros_module():
    from nwm_core.bench.cli import BENCHMARKS
    from nwm_core.cli import COMMANDS as CORE_COMMANDS

    assert not [m for m, _ in (*CORE_COMMANDS.values(), *BENCHMARKS.values()) if m.split(".")[0] in ROS]


@pytest.mark.parametrize("importer, source, why", [
    ("nwm_core.ops.attention", "from nwm_core.serving import Predictor", "upward: layer ops imports layer serving"),
    ("nwm_core.data.samples", "from ..planning import cem", "upward: layer data imports layer planning"),
    ("nwm_core.model.world", "import nwm_core.train.trainer", "library layer model imports the application"),
    ("nwm_core.evaluate.metrics", "from nwm_core.train.sources import x", "cross-application"),
    ("nwm_core.serving.predictor", "import rclpy", "nwm_core imports ROS"),
    ("nwm_core.planning.cem", "import argparse", "parses command lines"),
    ("nwm_ros.node", "from nwm_core.bench import plan", "cross-application"),
])
def test_the_rule_catches(importer, source, why):
    known = set(modules())
    reasons = [violation(importer, m) for m, _ in imports(importer, source, False, known)]
    assert any(r and why in r for r in reasons), reasons


@pytest.mark.parametrize("importer, source", [
    ("nwm_core.serving.predictor", "from nwm_core.planning import plan"),
    ("nwm_core.model.world", "from nwm_core.cache import HistoryCache"),
    ("nwm_core.evaluate.plan", "from nwm_core.evaluate.bootstrap import interval"),
    ("nwm_core.train.cli", "from nwm_core.evaluate.serving import tune_serving"),
    ("nwm_ros.node", "from nwm_core.serving import Predictor"),
])
def test_the_rule_allows(importer, source):
    known = set(modules())
    assert [violation(importer, m) for m, _ in imports(importer, source, False, known)] == [None]
