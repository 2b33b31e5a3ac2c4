"""The core installs and runs with torch and numpy alone.

A fresh virtual environment gets this torch's release and ``pip install .`` (no extras);
every method then runs in hard and soft mode, gtao's native kernel builds from the
installed package's C source, and each optional part names the extra to install when it
is imported without it.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent(
    """
    import importlib, sys
    import torch, ssao_torch
    from ssao_torch.camera import intrinsics_from_fov

    depth = 2.0 + 0.3 * torch.rand(1, 1, 12, 16, generator=torch.Generator().manual_seed(0))
    depth.requires_grad_(True)
    K = intrinsics_from_fov(60.0, 12, 16)
    for method in ssao_torch.METHODS:
        for soft in (False, True):
            vis = ssao_torch.ssao(depth, K, method=method, radius=0.5, soft=soft)
            assert vis.shape == (1, 1, 12, 16) and bool(torch.isfinite(vis).all()), method
        vis.sum().backward()
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gtao's native kernel builds from the installed source
        with torch.no_grad():
            fused = ssao_torch.ssao(depth, K, method="gtao", radius=0.5, compile=True)
    assert bool(torch.isfinite(fused).all())
    heavy = [m for m in ("trimesh", "PIL", "tifffile", "OpenEXR", "tqdm", "matplotlib", "kornia", "ray")
             if m in sys.modules]
    assert not heavy, heavy
    for part, extra in (("ssao_torch.truth", "truth"), ("ssao_torch.evaluation", "truth")):
        try:
            importlib.import_module(part)
        except ImportError as exc:
            assert f"ssao-torch[{extra}]" in str(exc), str(exc)
        else:
            raise AssertionError(part + " imported without its extra")
    print("core ok", len(ssao_torch.METHODS))
    """
)


@pytest.mark.slow
def test_core_alone_runs_every_method(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = str(venv / "bin" / "python")
    pip = [python, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    release = torch.__version__.split("+")[0]
    subprocess.run([*pip, f"torch=={release}"], check=True)
    subprocess.run([*pip, str(REPO)], check=True)
    out = subprocess.run([python, "-c", SCRIPT], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    import ssao_torch

    assert out.stdout.strip() == f"core ok {len(ssao_torch.METHODS)}"
    listed = subprocess.run([python, "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True,
                            check=True).stdout.lower()
    for package in ("trimesh", "kornia", "pillow", "tifffile", "tqdm", "matplotlib"):
        assert f"\n{package}==" not in "\n" + listed, f"{package} was installed with the core"
