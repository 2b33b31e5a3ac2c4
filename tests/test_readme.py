"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec("\n".join(blocks), namespace)  # noqa: S102 - our own documentation
    vis, loss = namespace["vis"], namespace["loss"]
    assert vis.shape == (2, 1, 240, 320) and bool(((vis >= 0) & (vis <= 1)).all())
    assert torch.isfinite(loss) and namespace["ao"].radius.grad is not None
