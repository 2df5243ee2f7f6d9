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
