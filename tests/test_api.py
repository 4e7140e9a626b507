"""The public Python API (``import pydesign``) and the test-suite hygiene."""
from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def test_no_test_module_imports_another_test_module():
    bad = []
    for f in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            bad += [f"{f.name}: {n}" for n in names if n.split(".")[0].startswith("test_")]
        if f.name != Path(__file__).name:  # code run in a subprocess, too
            bad += [f"{f.name}: in a string" for _ in range(f.read_text().count("from test_"))]
    assert not bad, bad
