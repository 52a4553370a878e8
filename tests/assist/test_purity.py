"""assist/ is pure numpy: no SUMO, Zenoh, HTTP or disk imports."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ASSIST = Path(__file__).resolve().parents[2] / "assist"
ALLOWED = {"numpy", "assist", "__future__", "collections", "dataclasses", "enum", "typing", "math"}


def test_assist_imports_only_numpy_and_the_standard_library_basics():
    for path in ASSIST.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                root = name.split(".")[0]
                assert root in ALLOWED, f"{path.name} imports {name}"


def test_importing_assist_pulls_in_no_io_modules():
    import subprocess

    code = (
        "import sys, assist, assist.avoidance, assist.guidance, assist.driver, assist.geometry;"
        "bad = [m for m in ('libsumo', 'zenoh', 'fastapi', 'pandas', 'matplotlib') "
        "if m in sys.modules]; print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
