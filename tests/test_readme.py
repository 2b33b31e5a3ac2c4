"""The README's Python examples run as written; its method table is rewritten between its markers."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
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


def test_readme_table_rewrites_between_its_markers_only():
    from benchmarks.readme_table import BEGIN, END, rewritten, table

    text = f"intro\n{BEGIN}\n| old |\n{END}\noutro\n"
    assert rewritten(text, "| new |") == f"intro\n{BEGIN}\n| new |\n{END}\noutro\n"
    with pytest.raises(ValueError, match="markers"):
        rewritten("no markers here", "| new |")
    # the committed README is what the tool writes from the committed reports
    assert rewritten(README.read_text(), table()) == README.read_text()


def test_readme_table_names_a_report_without_its_section(tmp_path):
    from benchmarks import readme_table

    stale = tmp_path / "ACCURACY.md"
    stale.write_text("# Accuracy\n\nno tables here\n")
    with pytest.raises(ValueError, match=r"ACCURACY.md has no section '## Mean over scenes'"):
        readme_table.mean_psnr(stale)
    stale.write_text("## Mean over scenes\n\nthe table is missing\n")
    with pytest.raises(ValueError, match="no Markdown table"):
        readme_table.mean_psnr(stale)
