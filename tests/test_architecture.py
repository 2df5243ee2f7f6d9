"""docs/architecture.md stays true: the modules it names exist, the imports point its way."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "architecture.md"
# what each room may import from the project (its own modules aside)
ALLOWED = {
    "datasets": set(),
    "recorder": {"datasets"},
    "dqfd": {"datasets"},
    "experiments": {"datasets", "recorder", "dqfd", "cli", "benchmarks"},
}
ROOMS = {"datasets", "recorder", "dqfd", "cli", "experiments", "benchmarks", "tests"}


def imports(path: Path) -> set[str]:
    """Dotted names of the project's modules that `path` imports (at any depth: lazy ones too)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return {n for n in names if n.split(".")[0] in ROOMS}


def test_every_module_the_page_names_exists():
    named = set(re.findall(r"`([a-z_]+(?:/[a-z_]+)*\.py)`", DOC.read_text()))
    assert len(named) >= 30, named  # the page names the modules, not only a few
    missing = sorted(p for p in named if not (REPO / p).is_file())
    assert not missing, f"docs/architecture.md names modules that do not exist: {missing}"


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_imports_point_one_way(room):
    wrong = []
    for path in sorted((REPO / room).rglob("*.py")):
        if "runs" in path.relative_to(REPO).parts:
            continue
        for name in imports(path):
            top = name.split(".")[0]
            if top != room and top not in ALLOWED[room]:
                wrong.append(f"{path.relative_to(REPO)} imports {name}")
    assert not wrong, wrong


def test_no_circle_among_the_experiments_modules():
    mods = {p.stem: p for p in (REPO / "experiments").glob("*.py") if p.stem != "__init__"}
    graph = {
        m: {n.split(".")[1] for n in imports(p) if n.startswith("experiments.")} & set(mods)
        for m, p in mods.items()
    }

    def reaches(a: str, b: str, seen: set[str]) -> bool:
        return any(c == b or (c not in seen and reaches(c, b, seen | {c})) for c in graph[a])

    circles = sorted(m for m in graph if reaches(m, m, {m}))
    assert not circles, {m: sorted(graph[m]) for m in circles}


# Private names (a leading underscore) are a module's own: no other module imports them or
# reads them off an imported module. The exceptions, each with its reason:
PRIVATE_ALLOWED: dict[str, str] = {}  # "path: use" -> why it may stay (none now)
PACKAGES = ("cli.py", "datasets", "dqfd", "recorder", "experiments", "benchmarks")


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    """Whether the dotted `name` is one of the project's modules or packages."""
    path = REPO.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def dotted(node: ast.expr) -> str | None:
    """`a.b.c` for an expression that is a chain of names, else None."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute) and (head := dotted(node.value)):
        return f"{head}.{node.attr}"
    return None


def private_uses(source: str, me: str) -> list[str]:
    """Module `me`'s uses of another project module's private names: `from m import _x`, `m._x`."""
    tree, uses = ast.parse(source), []
    modules: dict[str, str] = {}  # local name -> the project module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in ROOMS:
                    local = a.asname or a.name.split(".")[0]
                    modules[local] = a.name if a.asname else local
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] not in ROOMS or node.module == me:
                continue
            for a in node.names:
                if private(a.name):
                    uses.append(f"from {node.module} import {a.name}")
                elif is_module(f"{node.module}.{a.name}"):
                    modules[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            head = dotted(node.value)
            if head is None or head.split(".")[0] not in modules:
                continue
            first, _, rest = head.partition(".")
            target = modules[first] + (f".{rest}" if rest else "")
            if target != me and is_module(target):
                uses.append(f"{head}.{node.attr}")
    return uses


def test_no_module_uses_another_modules_private_names():
    paths = [REPO / "cli.py"] + [
        p
        for package in PACKAGES[1:]
        for p in sorted((REPO / package).rglob("*.py"))
        if "runs" not in p.relative_to(REPO).parts
    ]
    wrong = [
        f"{path.relative_to(REPO)}: {use}"
        for path in paths
        for use in private_uses(path.read_text(), module_name(path))
        if f"{path.relative_to(REPO)}: {use}" not in PRIVATE_ALLOWED
    ]
    assert not wrong, wrong


def test_the_private_names_check_sees_both_spellings():
    source = (
        "from recorder import scripted as s\n"
        "from recorder.scripted import _action_ids, make_scripted\n"
        "import recorder.scripted\n"
        "import numpy as np\n"
        "s._reflect, recorder.scripted._BX_X, s.__name__, s.GAMES._x, np._private\n"
    )
    assert sorted(private_uses(source, "recorder.human")) == sorted(
        ["from recorder.scripted import _action_ids", "s._reflect", "recorder.scripted._BX_X"]
    )
    # a module's own private names are its own
    own = "import recorder.scripted\nrecorder.scripted._BX_X\n"
    assert private_uses(own, "recorder.scripted") == []
