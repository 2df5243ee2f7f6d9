"""cli.py stays thin: short command bodies, shared options declared once (cli_support.py)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = REPO / "cli.py"
MAX_BODY = 40  # lines of a command's body after its docstring
SHARED = ("--device", "--zoom", "--seed", "--root")  # cli_support.py's option decorators


def commands() -> dict[str, ast.FunctionDef]:
    """The functions of cli.py that a `@main.command`/`@*.command` decorator makes commands."""
    tree = ast.parse(CLI.read_text())
    found = {}
    for node in tree.body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for d in node.decorator_list:
            call = d.func if isinstance(d, ast.Call) else d
            if isinstance(call, ast.Attribute) and call.attr in ("command", "group"):
                found[node.name] = node
    return found


def body_lines(fn: ast.FunctionDef) -> int:
    first = fn.body[0]
    docstring = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
    start = fn.body[1].lineno if docstring and len(fn.body) > 1 else first.lineno
    return 0 if docstring and len(fn.body) == 1 else fn.end_lineno - start + 1


def test_every_command_body_is_short_and_the_file_under_600_lines():
    found = commands()
    assert {"inspect", "record", "train", "eval_command", "watch", "merge"} <= set(found)
    long = {name: body_lines(fn) for name, fn in found.items() if body_lines(fn) > MAX_BODY}
    assert not long, f"command bodies over {MAX_BODY} lines: {long}"
    assert len(CLI.read_text().splitlines()) < 600


def test_the_shared_options_are_declared_only_in_cli_support():
    text = CLI.read_text()
    repeated = [flag for flag in SHARED if f'"{flag}"' in text]
    assert not repeated, f"declare these with cli_support.py's decorators: {repeated}"
