"""The direction of dependencies (CONVENTIONS.md): opt and wire import nothing of ours; sim and rig,
peers, import only themselves, opt's pure numerics (the jog segmentation they share) and wire (the
byte formats they share); `import opt` / `import rig` / `import sim` stay cheap (no torch,
pybullet, serial, casadi, cv2, ray); the simulated loop does not import rig."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OURS = {"hapctl", "sim", "rig", "opt", "wire"}
ALLOWED = {"opt": {"opt"}, "wire": {"wire"}, "sim": {"sim", "opt", "wire"}, "rig": {"rig", "opt", "wire"},
           "hapctl": OURS}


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


@pytest.mark.parametrize("package", ["opt", "wire", "sim", "rig", "hapctl", "hapctl.cli"])
def test_top_level_import_is_light(package: str) -> None:
    code = (
        f"import sys, {package}; "
        "heavy = [m for m in ('torch', 'pybullet', 'serial', 'casadi', 'cv2', 'ray') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import {package} pulled in {out.stdout.strip()}"


@pytest.mark.parametrize("module", ["hapctl/loop/engine.py", "hapctl/loop/run.py"])
def test_the_simulated_loop_does_not_import_rig(module: str) -> None:
    assert "rig" not in _imports(ROOT / module), f"{module} imports rig (the loop runs without it)"


def test_no_test_skips_by_a_missing_import() -> None:
    """Our packages and declared dependencies are imported plainly: a missing one is a failure."""
    bad = [str(p.relative_to(ROOT)) for p in sorted((ROOT / "tests").rglob("*.py"))
           if "importorskip(" in p.read_text() and p.name != "test_layout.py"]
    assert not bad, f"pytest.importorskip in {bad}"
