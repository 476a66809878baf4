"""No function in ``nvsaug/`` is longer than 80 lines (docstring included): long ones split along their steps."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "nvsaug"
LIMIT = 80


def test_no_function_is_longer_than_80_lines():
    long = []
    for f in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > LIMIT:
                    long.append(f"{f.relative_to(ROOT.parent)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "functions over 80 lines: " + "; ".join(long)
