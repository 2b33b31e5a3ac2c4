"""Phase planes (ssao_torch.phases) against sample_periodic, the grid_sample path."""

from __future__ import annotations

import pytest
import torch

from ssao_torch.phases import PhaseLayout, bilinear, whole_axes, windows
from ssao_torch.sampling import sample_periodic


def _tile(s: int, p: int, reach: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.rand(s, p, p, 2, generator=g, dtype=torch.float64) - 1) * reach


@pytest.mark.parametrize("h,w,p,reach", [(13, 11, 8, 9.5), (16, 16, 4, 4.0), (7, 20, 3, 7.0), (5, 5, 8, 32.0)])
def test_taps_match_sample_periodic(h, w, p, reach):
    """Every tap of every pixel, read from the planes, equals the clamp-to-edge bilinear
    read; sizes that are not multiples of the period and reaches past the image included."""
    g = torch.Generator().manual_seed(1)
    img = torch.rand(2, 1, h, w, generator=g, dtype=torch.float64)
    tile = _tile(5, p, reach, seed=h)
    tile[0] = torch.round(tile[0])  # whole offsets, and a reach that is reached exactly
    tile[1, 0, 0] = torch.tensor([reach, -reach], dtype=torch.float64)
    layout = PhaseLayout(h, w, p, reach)
    corner, frac = layout.tables(tile, img.dtype)
    win = windows(layout.split(img), layout.hi, layout.wi, layout.row_stride)
    got = torch.stack([layout.merge(bilinear(win, corner, frac, k))[:, 0] for k in range(5)], dim=1)
    expected = sample_periodic(img, tile)[:, :, 0]  # (B, S, H, W)
    torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_whole_axes_skip_only_exact_interpolation(dtype):
    """Taps whose offsets are whole pixels in u, in v or in both (at every phase) are found by
    whole_axes, and reading them without that axis's interpolation gives the very values of
    the full bilinear read; a fraction at one phase only keeps the axis interpolated."""
    h, w, p, reach = 13, 11, 4, 6.0
    img = 1 + torch.rand(2, 1, h, w, generator=torch.Generator().manual_seed(3), dtype=dtype)
    tile = _tile(5, p, reach, seed=5)
    tile[0] = torch.round(tile[0])  # whole in both axes
    tile[1, ..., 0] = torch.round(tile[1, ..., 0])  # whole in u
    tile[2, ..., 1] = torch.round(tile[2, ..., 1])  # whole in v
    tile[3] = torch.round(tile[3])
    tile[3, 1, 2, 1] += 0.25  # whole in u, fractional in v at one phase
    layout = PhaseLayout(h, w, p, reach)
    corner, frac = layout.tables(tile, dtype)
    whole = whole_axes(frac)
    assert whole == ((True, True), (True, False), (False, True), (True, False), (False, False))
    win = windows(layout.split(img), layout.hi, layout.wi, layout.row_stride)
    for k in range(5):
        assert torch.equal(bilinear(win, corner, frac, k, whole[k]), bilinear(win, corner, frac, k))


def test_merge_inverts_split():
    img = torch.arange(2 * 9 * 10, dtype=torch.float64).view(2, 1, 9, 10)
    layout = PhaseLayout(9, 10, 4, 3.0)
    zero = torch.zeros(1, 4, 4, 2, dtype=torch.float64)
    corner, frac = layout.tables(zero, img.dtype)
    win = windows(layout.split(img), layout.hi, layout.wi, layout.row_stride)
    assert torch.equal(layout.merge(win[:, corner[:, 0, 0]]), img)


def test_margin_covers_the_reach():
    assert PhaseLayout(8, 8, 8, 32.0).margin == 5  # 40 pixels >= 32 + 1
    assert PhaseLayout(8, 8, 8, 31.5).margin == 4  # 32 pixels >= floor(31.5) + 1
    assert PhaseLayout(8, 8, 4, 3.0).margin == 1


@pytest.mark.parametrize("args,message", [((0, 8, 8, 1.0), "height must be an int >= 1, got 0"),
                                          ((8, 8.0, 8, 1.0), "width must be an int >= 1, got 8.0"),
                                          ((8, 8, 0, 1.0), "period must be an int >= 1, got 0"),
                                          ((8, 8, 8, -1.0), "reach must be a finite number >= 0"),
                                          ((8, 8, 8, float("nan")), "reach must be a finite number >= 0")])
def test_bad_layouts_are_refused(args, message):
    with pytest.raises(ValueError, match=message):
        PhaseLayout(*args)


def test_bad_tiles_are_refused():
    layout = PhaseLayout(8, 8, 4, 2.0)
    with pytest.raises(ValueError, match=r"tile must have shape \(S, 4, 4, 2\), got \(3, 4, 2, 2\)"):
        layout.tables(torch.zeros(3, 4, 2, 2), torch.float32)
    with pytest.raises(ValueError, match="within reach 2.0, got 2.5"):
        layout.tables(torch.full((1, 4, 4, 2), 2.5), torch.float32)
    with pytest.raises(ValueError, match="finite and within reach 2.0, got nan"):
        layout.tables(torch.full((1, 4, 4, 2), float("nan")), torch.float32)
