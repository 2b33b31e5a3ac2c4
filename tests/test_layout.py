"""The core (top-level modules and ``methods/``) never imports its users or an extra.

The core is what ``pip install ssao-torch`` gives: torch and numpy only. Its users live in
subpackages (``truth``, ``evaluation``, ``inverse``, ``batch``, ``cli``) and may import the
core, never the other way round; third-party packages of the extras are imported only there.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "src" / "ssao_torch"
USERS = ("truth", "evaluation", "inverse", "batch", "cli")
EXTRAS = ("trimesh", "embreex", "rtree", "PIL", "tifffile", "OpenEXR", "tqdm", "matplotlib", "kornia", "ray")


def core_files() -> list[Path]:
    """Every module of the core: the package's top-level files and ``methods/``."""
    return sorted([*PACKAGE.glob("*.py"), *(PACKAGE / "methods").glob("*.py")])


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_of(path: Path) -> str:
    """The package a file's relative imports start from."""
    name = module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def imported(source: str, package: str) -> set[str]:
    """Absolute names of every module ``source`` imports, relative imports resolved from ``package``."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                prefix = ".".join(base[:len(base) - node.level + 1])
                target = f"{prefix}.{node.module}" if node.module else prefix
            else:
                target = node.module
            names.add(target)
            names.update(f"{target}.{a.name}" for a in node.names)  # ``from . import truth``
    return names


def forbidden(name: str) -> bool:
    top = name.split(".")
    return (top[0] == "ssao_torch" and len(top) > 1 and top[1] in USERS) or top[0] in EXTRAS


def test_resolves_relative_imports():
    assert module_name(PACKAGE / "methods" / "gtao.py") == "ssao_torch.methods.gtao"
    assert package_of(PACKAGE / "methods" / "gtao.py") == "ssao_torch.methods"
    assert "ssao_torch.truth.scenes" in imported("from ..truth import scenes", "ssao_torch.methods")
    assert "ssao_torch.cli" in imported("from . import cli", "ssao_torch")
    assert forbidden("ssao_torch.truth.scenes") and forbidden("PIL.Image") and not forbidden("ssao_torch.ops")


@pytest.mark.parametrize("path", core_files(), ids=lambda p: module_name(p))
def test_core_module_imports_no_user_and_no_extra(path):
    bad = sorted(n for n in imported(path.read_text(), package_of(path)) if forbidden(n))
    assert not bad, f"{module_name(path)} imports {bad}: the core may import torch, numpy and itself only"


def test_importing_the_core_loads_no_user_and_no_extra():
    modules = [module_name(p) for p in core_files()]
    # torch itself may import some of these (tqdm, in some builds): only what the core adds counts
    script = ("import importlib, json, sys\n"
              "import numpy, torch\n"
              "before = set(sys.modules)\n"
              f"for name in {modules!r}:\n"
              "    importlib.import_module(name)\n"
              "print(json.dumps(sorted(set(sys.modules) - before)))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(PACKAGE.parent)})
    loaded = json.loads(out.stdout.splitlines()[-1])
    assert "ssao_torch.methods.gtao" in loaded  # the probe saw the core being imported
    bad = sorted(n for n in loaded if forbidden(n))
    assert not bad, f"importing the core loaded {bad}"
