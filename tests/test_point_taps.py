"""The two forms of :func:`ssao_torch.methods.point_taps.read_pixels` agree.

Eager, ``read_pixels`` is one ``grid_sample``; inside a compiled graph it is
``_gather_bilinear``, four gathers that inductor fuses, or ``read_interleaved``, the same
read per channel of an image stored with its channels interleaved. Both are called eagerly here (no
compilation), in float64 so that only rounding separates them, on coordinates that cover
the cases of clamp-to-edge addressing: inside, on texel centres, off every edge, far off
and NaN.
"""

from __future__ import annotations

import pytest
import torch

from ssao_torch.methods.point_taps import _gather_bilinear, read_interleaved, read_pixels


def _coordinates(h: int, w: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(2, 3, n, 4)`` columns and rows: random ones over and beyond the image, then centres,
    edges, far-off and NaN coordinates."""
    g = torch.Generator().manual_seed(0)
    u = torch.rand(2, 3, n, 4, generator=g, dtype=torch.float64) * (w + 6.0) - 3.0
    v = torch.rand(2, 3, n, 4, generator=g, dtype=torch.float64) * (h + 6.0) - 3.0
    special_u = torch.tensor([0.0, w - 1.0, 2.0, -1e9, 1e9, float("nan"), 1.25, float("inf")], dtype=torch.float64)
    special_v = torch.tensor([0.0, h - 1.0, -5.0, 3.0, float("nan"), 0.5, h + 40.0, -float("inf")], dtype=torch.float64)
    u[0, 0, 0], v[0, 0, 0] = special_u[:4], special_v[:4]
    u[0, 0, 1], v[0, 0, 1] = special_u[4:], special_v[4:]
    return u, v


@pytest.mark.parametrize("channels", [1, 3])
def test_gathers_equal_grid_sample(channels):
    h, w = 7, 9
    image = torch.rand(2, channels, h, w, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    u, v = _coordinates(h, w, 5)
    expected = read_pixels(image, u, v)
    got = _gather_bilinear(image, u, v)
    assert got.shape == expected.shape == (2, 3, channels, 5, 4)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, expected, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("channels", [1, 3])
def test_interleaved_reads_equal_grid_sample(channels):
    h, w = 7, 9
    image = torch.rand(2, channels, h, w, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    u, v = _coordinates(h, w, 5)
    expected = read_pixels(image, u, v)  # (2, 3, C, 5, 4)
    got = read_interleaved(image.permute(0, 2, 3, 1).contiguous(), u, v)
    assert len(got) == channels
    for k, plane in enumerate(got):
        assert plane.shape == u.shape
        assert torch.isfinite(plane).all()
        torch.testing.assert_close(plane, expected[:, :, k], rtol=0.0, atol=1e-12)


def test_gathers_equal_grid_sample_in_gradient():
    """Gradients in the image and in the coordinates, off the measure-zero texel boundaries."""
    h, w = 6, 8
    image = torch.rand(1, 1, h, w, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    u, v = _coordinates(h, w, 6)
    finite = torch.isfinite(u) & torch.isfinite(v)
    u, v = torch.where(finite, u, 2.5) + 0.01, torch.where(finite, v, 1.5) + 0.01  # off whole-texel kinks
    weight = torch.rand(u.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3)).unsqueeze(2)
    grads = []
    for read in (read_pixels, _gather_bilinear):
        x, uu, vv = (t.clone().requires_grad_(True) for t in (image, u[:1], v[:1]))
        (read(x, uu, vv) * weight[:1]).sum().backward()
        grads.append((x.grad, uu.grad, vv.grad))
    for expected, got in zip(*grads):
        assert float(expected.abs().max()) > 0.0
        torch.testing.assert_close(got, expected, rtol=0.0, atol=1e-10)
