"""The fast sampling paths (periodic tiles, row chunks, memory budget) against the simple one."""

from __future__ import annotations

import math

import pytest
import torch

from ssao_torch.methods.auerbach import depth_ratio_occlusion
from ssao_torch.ops import make_ops
from ssao_torch.sampling import (
    DEFAULT_MAX_BYTES,
    get_memory_budget,
    memory_budget,
    row_chunks,
    sample_lines,
    sample_offsets,
    sample_periodic,
    set_compile,
    set_memory_budget,
)


def _tiled(tile: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """``(S, P, Q, 2)`` tile -> ``(1, S, H, W, 2)`` per-pixel offsets, by explicit indexing."""
    p, q = tile.shape[1:3]
    v = torch.arange(h).view(-1, 1) % p
    u = torch.arange(w).view(1, -1) % q
    return tile[:, v, u].unsqueeze(0)


def _image(b=2, c=2, h=13, w=11, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, c, h, w, generator=g, dtype=torch.float64)


class TestSamplePeriodic:
    @pytest.mark.parametrize("p,q", [(1, 1), (3, 4), (8, 8)])
    def test_matches_sample_offsets(self, p, q):
        img = _image()
        g = torch.Generator().manual_seed(p * q)
        tile = (torch.rand(5, p, q, 2, generator=g, dtype=torch.float64) - 0.5) * 30  # beyond the borders
        expected = sample_offsets(img, _tiled(tile, 13, 11))
        torch.testing.assert_close(sample_periodic(img, tile), expected, atol=1e-12, rtol=0)

    @pytest.mark.parametrize("rows", [(0, 1), (2, 7), (5, 13), (12, 13)])
    def test_rows_are_slices_of_the_full_result(self, rows):
        img = _image()
        tile = (torch.rand(4, 3, 5, 2, dtype=torch.float64) - 0.5) * 12
        full = sample_periodic(img, tile)
        torch.testing.assert_close(sample_periodic(img, tile, rows=rows), full[:, :, :, rows[0]:rows[1]],
                                   atol=1e-12, rtol=0)

    def test_gradcheck_with_rows(self):
        img = _image(1, 1, 7, 6).requires_grad_(True)
        tile = torch.tensor([[[[1.3, -2.6]], [[-0.4, 3.2]]]], dtype=torch.float64)  # (1, 2, 1, 2)
        assert torch.autograd.gradcheck(lambda x: sample_periodic(x, tile, rows=(2, 5)), (img,))

    def test_bad_tile_shape(self):
        with pytest.raises(ValueError, match=r"\(S, P, Q, 2\)"):
            sample_periodic(_image(), torch.zeros(3, 4, 2))


class TestSampleOffsetRows:
    @pytest.mark.parametrize("rows", [(0, 4), (4, 9), (9, 13)])
    def test_chunk_equals_full(self, rows):
        img = _image()
        g = torch.Generator().manual_seed(1)
        off = (torch.rand(2, 3, 13, 11, 2, generator=g, dtype=torch.float64) - 0.5) * 20
        full = sample_offsets(img, off)
        part = sample_offsets(img, off[:, :, rows[0]:rows[1]], rows=rows)
        torch.testing.assert_close(part, full[:, :, :, rows[0]:rows[1]], atol=1e-12, rtol=0)

    def test_batch_of_offsets_broadcasts(self):
        img = _image()
        off = torch.randn(1, 3, 13, 11, 2, dtype=torch.float64) * 3
        both = sample_offsets(img, off)
        for i in range(2):
            torch.testing.assert_close(both[i : i + 1], sample_offsets(img[i : i + 1], off))

    def test_bad_rows(self):
        with pytest.raises(ValueError, match="rows must be"):
            sample_offsets(_image(), torch.zeros(1, 1, 3, 11, 2, dtype=torch.float64), rows=(12, 15))


class TestBudget:
    def test_row_chunks_cover_and_fit(self):
        for height, per_row, budget in [(1, 10, 5), (17, 3, 10), (100, 7, 700), (5, 0, 1)]:
            chunks = row_chunks(height, per_row, max_bytes=budget)
            assert [r for a, b in chunks for r in range(a, b)] == list(range(height))
            assert all(b - a == 1 or (b - a) * per_row <= budget for a, b in chunks)

    def test_global_budget_and_context(self):
        assert get_memory_budget() == DEFAULT_MAX_BYTES
        with memory_budget(1000):
            assert get_memory_budget() == 1000
            assert len(row_chunks(10, 300)) == 4
        assert get_memory_budget() == DEFAULT_MAX_BYTES

    @pytest.mark.parametrize("bad", [0, -5, 1.5, True, "1"])
    def test_bad_budget(self, bad):
        with pytest.raises(ValueError, match="max_bytes"):
            set_memory_budget(bad)
        assert get_memory_budget() == DEFAULT_MAX_BYTES


def _simple_occlusion(buffer: torch.Tensor, angles: str, scale: torch.Tensor | None) -> torch.Tensor:
    """The seed kernel on per-pixel offsets and one call of the simple sampler (no chunks)."""
    b, _, h, w = buffer.shape
    v = torch.arange(h, dtype=buffer.dtype).view(h, 1)
    u = torch.arange(w, dtype=buffer.dtype).view(1, w)
    jitter = torch.remainder(u + 0.5, 8.0) + torch.remainder(v + 0.5, 8.0) + 1.0  # (H, W)
    degrees = (0.0, 45.0, 90.0, 135.0)
    angle_values = degrees if angles == "original" else [math.radians(a) for a in degrees]
    unit = torch.tensor([[j * math.cos(a), j * math.sin(a)] for j in (1, 2) for a in angle_values],
                        dtype=buffer.dtype)  # (8, 2)
    offsets = unit.view(1, 8, 1, 1, 2) * jitter.view(1, 1, h, w, 1)
    if scale is not None:
        offsets = offsets * scale.view(b, 1, h, w, 1)
    q = torch.sqrt(sample_offsets(buffer, torch.cat((offsets, -offsets), dim=1))[:, :, 0])  # (B, 16, H, W)
    p = torch.sqrt(buffer)
    r = p / q[:, :8] - q[:, 8:] / p
    return (30.0 * r * ((r > 0.001) & (r < 0.05))).sum(dim=1, keepdim=True)


class TestAuerbachFastPath:
    @pytest.mark.parametrize("angles", ["original", "even"])
    @pytest.mark.parametrize("with_scale", [False, True])
    def test_chunked_matches_simple(self, angles, with_scale):
        g = torch.Generator().manual_seed(3)
        buf = 1.0 + torch.rand(2, 1, 29, 23, generator=g, dtype=torch.float64)
        scale = 0.3 + torch.rand(2, 1, 29, 23, generator=g, dtype=torch.float64) if with_scale else None
        expected = _simple_occlusion(buf, angles, scale)
        assert float((expected > 0).float().mean()) > 0.2  # the window is exercised
        hard = make_ops(False, None, 1.0)
        for budget in (None, 1):  # one chunk; one row per chunk
            for graph in (False, True):  # without a gradient, scale=None reads phase planes
                x = buf.clone().requires_grad_(graph)
                with memory_budget(budget):
                    out = depth_ratio_occlusion(x, hard, angles=angles, scale=scale)
                torch.testing.assert_close(out.detach(), expected, atol=1e-9, rtol=0)

    def test_soft_gradients_through_chunks(self):
        buf = (1.0 + torch.rand(1, 1, 6, 5, dtype=torch.float64)).requires_grad_(True)
        soft = make_ops(True, 0.01, 1.0)
        with memory_budget(16 * 5 * 7 * 8 * 2):  # two rows per chunk: three chunks
            assert torch.autograd.gradcheck(lambda x: depth_ratio_occlusion(x, soft), (buf,))


@pytest.mark.parametrize("angles,soft,dtype,size", [("original", False, torch.float64, (21, 26)),
                                                     ("even", True, torch.float64, (3, 5)),
                                                     ("original", True, torch.float32, (8, 8)),
                                                     ("even", False, torch.float32, (9, 17))])
@pytest.mark.parametrize("fused", [False, True], ids=["bands", "one-kernel"])
def test_phase_kernel_matches_simple(monkeypatch, angles, soft, dtype, size, fused):
    """The kernel over phase planes, eager in bands of plane rows or as the one kernel that
    set_compile fuses (torch.compile replaced by the function itself), against the periodic
    grid_sample path that a gradient takes: both angle modes, hard and soft, sizes below and
    not a multiple of the period, batch of 2."""
    import ssao_torch.methods.auerbach as auerbach

    monkeypatch.setattr(auerbach, "compiled", lambda fn: fn)
    g = torch.Generator().manual_seed(6)
    buf = (1.0 + torch.rand(2, 1, *size, generator=g, dtype=torch.float64)).to(dtype)
    ops = make_ops(soft, None, 0.01)
    expected = depth_ratio_occlusion(buf.clone().requires_grad_(True), ops, angles=angles).detach()
    set_compile(fused)
    try:
        with torch.no_grad(), memory_budget(None if fused else 1):  # bands: one plane row each
            out = depth_ratio_occlusion(buf, ops, angles=angles)
    finally:
        set_compile(False)
    if dtype == torch.float64:
        torch.testing.assert_close(out, expected, atol=1e-9, rtol=0)
    else:  # a tap's r within rounding of the window's ends flips it: few pixels, by <= 1.5
        differ = (out - expected).abs() > 1e-3
        assert float(differ.float().mean()) < 0.02
        torch.testing.assert_close(out[~differ], expected[~differ], atol=1e-3, rtol=0)


@pytest.mark.slow
def test_compiled_kernel_matches_simple():
    """The fused torch.compile kernel (opt-in) against the simple path, batch of 2, float64."""
    g = torch.Generator().manual_seed(5)
    buf = 1.0 + torch.rand(2, 1, 21, 26, generator=g, dtype=torch.float64)
    expected = _simple_occlusion(buf, "original", None)
    set_compile(True)
    try:
        with torch.no_grad():
            out = depth_ratio_occlusion(buf, make_ops(False, None, 1.0))
    finally:
        set_compile(False)
    torch.testing.assert_close(out, expected, atol=1e-9, rtol=0)


class TestSampleLines:
    @pytest.mark.parametrize("rows", [None, (3, 9)])
    def test_matches_sample_offsets(self, rows):
        """Taps along per-pixel lines equal sample_offsets at ``dist * direction``, in rows
        or whole, with a batch of directions and reaches past the border."""
        img = _image(b=2, c=2, h=13, w=11)
        h = 13 if rows is None else rows[1] - rows[0]
        g = torch.Generator().manual_seed(3)
        angle = 2 * math.pi * torch.rand(2, 1, h, 11, generator=g, dtype=torch.float64)
        direction = (torch.cos(angle), torch.sin(angle))
        dist = 12 * torch.rand(2, 5, h, 11, generator=g, dtype=torch.float64) - 6
        offsets = torch.stack((dist * direction[0], dist * direction[1]), dim=-1)  # (B, S, h, W, 2)
        expected = sample_offsets(img, offsets, rows=rows)
        torch.testing.assert_close(sample_lines(img, direction, dist, rows=rows), expected, atol=1e-12, rtol=0)

    def test_reach_bounds_the_band(self):
        """With ``reach`` (the exact bound on |dist|), a band of a tall image reads the rows it
        needs, no fewer: the same taps as sample_offsets; a bound that does not hold reads
        clamped values (documented), which this test must be able to see."""
        img = _image(b=1, c=1, h=60, w=9)
        rows, h = (28, 32), 4
        g = torch.Generator().manual_seed(4)
        angle = 2 * math.pi * torch.rand(1, 1, h, 9, generator=g, dtype=torch.float64)
        direction = (torch.cos(angle), torch.sin(angle))
        dist = 6 * torch.rand(1, 5, h, 9, generator=g, dtype=torch.float64) - 3
        offsets = torch.stack((dist * direction[0], dist * direction[1]), dim=-1)
        expected = sample_offsets(img, offsets, rows=rows)
        bound = dist.abs().amax(dim=1, keepdim=True)
        got = sample_lines(img, direction, dist, rows=rows, reach=bound)
        torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
        too_small = sample_lines(img, direction, dist, rows=rows, reach=0.25 * bound)
        assert float((too_small - expected).abs().max()) > 0.01

    def test_gradients_flow_to_image_direction_and_dist(self):
        img = _image(b=1, c=1, h=6, w=5).requires_grad_(True)
        direction = (torch.full((1, 1, 3, 5), 0.6, dtype=torch.float64, requires_grad=True),
                     torch.full((1, 1, 3, 5), 0.8, dtype=torch.float64, requires_grad=True))
        dist = (torch.rand(1, 3, 3, 5, dtype=torch.float64) * 2 + 0.25).requires_grad_(True)  # rows 1 to 3
        assert torch.autograd.gradcheck(lambda *a: sample_lines(a[0], a[1:3], a[3], rows=(1, 4)),
                                        (img, *direction, dist))

    def test_bad_dist_is_refused(self):
        img = _image(b=2, c=1, h=6, w=5)
        line = (torch.ones(2, 1, 6, 5, dtype=torch.float64), torch.zeros(2, 1, 6, 5, dtype=torch.float64))
        with pytest.raises(ValueError, match=r"dist must have shape \(2 or 1, S, 6, 5\), got \(2, 6, 5\)"):
            sample_lines(img, line, torch.zeros(2, 6, 5, dtype=torch.float64))

    def test_bad_direction_and_reach_are_refused(self):
        img = _image(b=2, c=1, h=6, w=5)
        dist = torch.zeros(2, 3, 2, 5, dtype=torch.float64)  # rows 1 to 2
        good = torch.ones(2, 1, 2, 5, dtype=torch.float64)
        with pytest.raises(TypeError, match="direction must be a pair \\(du, dv\\) of tensors, got Tensor"):
            sample_lines(img, good, dist, rows=(1, 3))
        with pytest.raises(ValueError, match=r"direction\[1\] must have shape \(2 or 1, 1, 2, 5\), got \(2, 1, 6, 5\)"):
            sample_lines(img, (good, torch.ones(2, 1, 6, 5, dtype=torch.float64)), dist, rows=(1, 3))
        with pytest.raises(ValueError, match=r"reach must have shape \(2 or 1, 1, 2, 5\), got \(2, 3, 2, 5\)"):
            sample_lines(img, (good, good), dist, rows=(1, 3), reach=dist)


@pytest.mark.parametrize("with_reach", [False, True])
@pytest.mark.parametrize("finite", [False, True])
def test_sample_lines_outside_autograd_sanitises_like_the_recorded_path(with_reach, finite):
    """Outside autograd the grid is made safe in place, or not at all where the reach bounds
    it inside the clamp: NaN and infinite distances read the clamped edge exactly as the
    recorded path does, finite ones give the same values, and the caller's tensors are
    untouched."""
    torch.manual_seed(0)
    image = torch.rand(1, 2, 6, 8)
    dist = (torch.rand(1, 4, 6, 8) * 2.0 - 1.0) * 1.5
    if not finite:
        dist[0, 0, 1, 2], dist[0, 1, 3, 4], dist[0, 2, 5, 7] = float("nan"), float("inf"), -float("inf")
    line = (torch.full((1, 1, 6, 8), 0.6), torch.full((1, 1, 6, 8), -0.8))
    reach = torch.full((1, 1, 6, 8), 1.5) if with_reach else None
    kept = dist.clone()
    with torch.no_grad():
        fast = sample_lines(image, line, dist, reach=reach)
    recorded = sample_lines(image, line, dist.clone().requires_grad_(True), reach=reach).detach()
    assert torch.equal(dist.nan_to_num(), kept.nan_to_num()) and bool(dist.isnan().any()) != finite
    assert torch.isfinite(fast).all()
    assert torch.equal(fast, recorded)
