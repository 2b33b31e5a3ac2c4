"""Shared test set-up: `analytic` (depth maps of plane arrangements) is importable."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def ran_fused():
    """``ran_fused(method)``: whether one of ``method``'s kernels was compiled and none fell
    back to eager (:func:`ssao_torch.sampling.fused`), so that a comparison of the fused and
    the eager path cannot pass by running eager twice."""
    from ssao_torch import sampling

    def check(method: str) -> bool:
        kernels = {fn for fn in sampling._compiled if fn.__module__ == f"ssao_torch.methods.{method}"}
        return bool(kernels) and not kernels & sampling._eager

    return check
