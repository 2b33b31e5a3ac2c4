"""Property test: any scale, focal length, background kind, dtype and method gives a finite
visibility in [0, 1], exactly 1 on background, and finite soft gradients."""

from __future__ import annotations

import math

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ssao_torch
from ssao_torch import ssao
from ssao_torch.checks import FOCAL_RANGE

H, W = 10, 12
BACKGROUNDS = {"zero": 0.0, "nan": float("nan"), "inf": float("inf"), "huge": None}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    log_scale=st.floats(-30.0, 30.0),
    log_focal=st.floats(math.log10(FOCAL_RANGE[0]), math.log10(FOCAL_RANGE[1])),
    background=st.sampled_from(sorted(BACKGROUNDS)),
    dtype=st.sampled_from([torch.float32, torch.float64]),
    method=st.sampled_from(ssao_torch.METHODS),
    seed=st.integers(0, 2**16),
)
def test_hostile_inputs_give_finite_visibility(log_scale, log_focal, background, dtype, method, seed):
    scale, f = 10.0 ** log_scale, 10.0 ** log_focal
    g = torch.Generator().manual_seed(seed)
    d = (2.0 + 0.5 * torch.rand(1, 1, H, W, generator=g, dtype=torch.float64)) * scale
    mask = torch.zeros(1, 1, H, W, dtype=torch.bool)
    mask[..., : H // 3, :] = True
    mask[..., :, W - 2:] = True
    fill = BACKGROUNDS[background]
    d = torch.where(mask, torch.tensor(torch.finfo(dtype).max if fill is None else fill, dtype=torch.float64), d)
    d = d.to(dtype).requires_grad_(True)
    K = torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    for soft in (False, True):
        vis = ssao(d, K, method=method, radius=0.5 * scale, soft=soft)
        assert torch.isfinite(vis).all()
        assert float(vis.detach().min()) >= 0.0 and float(vis.detach().max()) <= 1.0
        assert (vis[mask] == 1).all()
    (grad,) = torch.autograd.grad(vis.sum(), d)
    assert torch.isfinite(grad).all()
