"""The direction of dependencies (CONVENTIONS.md): opt imports nothing of ours; sim and rig, peers,
import only themselves and opt's pure numerics (the jog segmentation they share); and `import opt` / `import rig` / `import sim` stay cheap (no torch, pybullet, serial)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OURS = {"hapctl", "sim", "rig", "opt"}
ALLOWED = {"opt": {"opt"}, "sim": {"sim", "opt"}, "rig": {"rig", "opt"}, "hapctl": OURS}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_it_may(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path) & OURS:
            if name not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("package", ["opt", "sim", "rig", "hapctl", "hapctl.cli"])
def test_top_level_import_is_light(package: str) -> None:
    code = (
        f"import sys, {package}; "
        "heavy = [m for m in ('torch', 'pybullet', 'serial', 'ray') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import {package} pulled in {out.stdout.strip()}"
