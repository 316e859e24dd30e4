"""The layout is the architecture: every module imports, and imports point one way only.

``mjdmpc`` (the testbed) uses ``controllers`` and ``bridge``; those two never import ``mjdmpc``
or each other. Inside each package the rooms keep the arrows their ``__init__`` states.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mjdmpc", "controllers", "bridge")

FORBIDDEN = {
    "controllers": ("mjdmpc", "bridge"),
    "bridge": ("mjdmpc", "controllers"),
    "controllers.vehicle": ("controllers.mpc", "controllers.solvers"),
    "controllers.solvers": ("controllers.vehicle",),
    "controllers.mpc": ("controllers.vehicle",),
    "mjdmpc.sim": ("mjdmpc.mavlink", "mjdmpc.render", "mjdmpc.experiments", "mjdmpc.cli"),
    "mjdmpc.render": ("mjdmpc.mavlink", "mjdmpc.experiments", "mjdmpc.cli"),
    "mjdmpc.mavlink": ("mjdmpc.render", "mjdmpc.experiments", "mjdmpc.cli"),
    "bridge.codec": ("bridge.transport", "bridge.offboard"),
    "bridge.transport": ("bridge.offboard",),
}
"""Module prefix -> prefixes its modules must not import."""


def modules() -> list[str]:
    names = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__main__":
                continue
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def imported(module: str) -> set[str]:
    """Absolute names of the modules this module's source imports (at any depth)."""
    path = ROOT / Path(*module.split("."))
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


@pytest.mark.parametrize("module", modules())
def test_every_module_imports(module):
    importlib.import_module(module)


@pytest.mark.parametrize("module", modules())
def test_imports_point_one_way(module):
    rules = [bad for prefix, bad in FORBIDDEN.items() if _under(module, prefix)]
    wrong = sorted(
        name for name in imported(module) for bad in rules for b in bad if _under(name, b)
    )
    assert not wrong, f"{module} imports {wrong}"


def test_every_package_says_what_it_holds_and_may_import():
    for package in PACKAGES:
        for init in (ROOT / package).rglob("__init__.py"):
            doc = ast.get_docstring(ast.parse(init.read_text()))
            assert doc and len(doc) > 60, f"{init.relative_to(ROOT)} has no description"


def test_python_dash_m_runs_the_cli():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "mjdmpc", "--help"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "usage: mjdmpc" in out.stdout


def test_an_install_that_is_not_editable_carries_the_models_and_the_c_sources():
    """Every file the code reads from the tree (the MJCF files and meshes under models/, the C
    sources the solvers compile at first use) is named by pyproject.toml's package data, so a
    wheel holds it where the code looks for it (checked by hand: a wheel installed with
    --target flies paper-2 on MuJoCo)."""
    import fnmatch
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "models*" in config["packages"]["find"]["include"]
    data = config["package-data"]
    needed = [p for p in (ROOT / "models").rglob("*") if p.is_file()]
    needed += [p for d in ("controllers", "bridge", "mjdmpc") for p in (ROOT / d).rglob("*.c")]
    assert needed
    patterns = [f"{owner.replace('.', '/')}/{glob}" for owner, gs in data.items() for glob in gs]
    for path in needed:
        rel = path.relative_to(ROOT).as_posix()
        assert any(fnmatch.fnmatch(rel, p) for p in patterns), f"{rel} is not package data"
