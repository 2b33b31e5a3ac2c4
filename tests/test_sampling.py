"""Offset lookups: the texel-centre, bilinear, clamp-to-edge convention, checked by hand."""

from __future__ import annotations

import torch

from ssao_torch.sampling import sample_offsets


def _reference(img: torch.Tensor, u: float, v: float) -> float:
    h, w = img.shape
    x, y = min(max(u, 0.0), w - 1.0), min(max(v, 0.0), h - 1.0)
    x0, y0 = int(x), int(y)
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    return float((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
                 + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)


def test_random_offsets_match_reference():
    g = torch.Generator().manual_seed(0)
    img = torch.rand(2, 3, 5, 7, generator=g, dtype=torch.float64)
    off = (torch.rand(2, 4, 5, 7, 2, generator=g, dtype=torch.float64) - 0.5) * 12
    out = sample_offsets(img, off)
    assert out.shape == (2, 4, 3, 5, 7)
    for b in range(2):
        for s in range(4):
            for c in range(3):
                for v in range(5):
                    for u in range(7):
                        du, dv = off[b, s, v, u].tolist()
                        assert abs(float(out[b, s, c, v, u]) - _reference(img[b, c], u + du, v + dv)) < 1e-12


def test_integer_offsets_are_shifts_and_broadcast():
    img = torch.arange(12.0).view(1, 1, 3, 4)
    off = torch.tensor([1.0, 0.0]).expand(1, 1, 3, 4, 2)
    out = sample_offsets(img.expand(2, 1, 3, 4), off)
    assert out.shape == (2, 1, 1, 3, 4)
    expected = torch.tensor([[1.0, 2, 3, 3], [5, 6, 7, 7], [9, 10, 11, 11]])
    torch.testing.assert_close(out[0, 0, 0], expected)  # float32 rounding of the grid only


def test_gradients_flow_to_image_and_offsets():
    img = torch.rand(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    off = torch.full((1, 2, 4, 4, 2), 0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sample_offsets, (img, off))


def test_read_back_off_traces_as_one_graph_with_the_same_values():
    """``read_back=False`` (the fused slices' samplers): no band search, so the samplers trace
    into one graph (``fullgraph=True`` raises at a graph break, such as the band search's
    read-back of the offsets), and the values are those of the band search within rounding."""
    from ssao_torch.sampling import sample_lines

    g = torch.Generator().manual_seed(1)
    img = torch.rand(1, 2, 9, 7, generator=g)
    rows = (3, 6)
    off = (torch.rand(1, 4, 3, 7, 2, generator=g) - 0.5) * 6
    line = (torch.full((1, 1, 3, 7), 0.6), torch.full((1, 1, 3, 7), 0.8))
    dist = (torch.rand(1, 4, 3, 7, generator=g) - 0.5) * 6
    reach = dist.abs().amax(dim=1, keepdim=True)

    def whole(img, off, dist):
        return (sample_offsets(img, off, rows=rows, read_back=False),
                sample_lines(img, line, dist, rows=rows, reach=reach, read_back=False))

    traced = torch.compile(whole, backend="eager", fullgraph=True, dynamic=False)
    for got, band in zip(traced(img, off, dist), (sample_offsets(img, off, rows=rows),
                                                  sample_lines(img, line, dist, rows=rows, reach=reach))):
        torch.testing.assert_close(got, band, atol=1e-6, rtol=0.0)


def test_safe_grid_node_has_the_gradient_of_nan_to_num_and_clamp():
    """A grid that requires grad is made safe by one autograd node; its values and the
    gradients through ``grid_sample`` equal those of ``nan_to_num`` and ``clamp`` recorded
    as two ops, on a grid with NaN, infinite, far-off, edge and inside coordinates."""
    import torch.nn.functional as F

    from ssao_torch.sampling import _safe_grid

    g = torch.Generator().manual_seed(0)
    image = torch.rand(3, 1, 5, 6, dtype=torch.float64, generator=g)
    raw = torch.rand(3, 4, 6, 2, dtype=torch.float64, generator=g) * 2.4 - 1.2
    raw[0, 0, :, 0] = torch.tensor([float("nan"), float("inf"), -float("inf"), 1e30, -2.0, 2.0], dtype=torch.float64)
    weight = torch.rand(3, 1, 4, 6, dtype=torch.float64, generator=g)
    results = []
    for make_safe in (_safe_grid, lambda t: torch.nan_to_num(t, nan=2.0, posinf=2.0, neginf=-2.0).clamp(-2.0, 2.0)):
        grid = raw.clone().requires_grad_(True)
        out = F.grid_sample(image, make_safe(grid), mode="bilinear", padding_mode="border", align_corners=False)
        (out * weight).sum().backward()
        results.append((out.detach(), grid.grad))
    (value, grad), (expected_value, expected_grad) = results
    assert torch.equal(value, expected_value)
    assert torch.isfinite(grad).all() and float(grad.abs().max()) > 0.0
    assert torch.equal(grad, expected_grad)


def test_taps_grouped_by_threads_read_what_each_tap_reads_alone():
    """The taps go into one ``grid_sample`` batch item per thread (several taps stacked in a
    batch item's rows): values and gradients equal each tap's own ``grid_sample`` within
    float64 rounding, for tap counts that the threads divide and that they do not."""
    import torch.nn.functional as F

    from ssao_torch.sampling import pixel_to_grid

    g = torch.Generator().manual_seed(2)
    before = torch.get_num_threads()
    try:
        for threads, taps in ((1, 4), (2, 4), (3, 6), (2, 5)):
            torch.set_num_threads(threads)
            img = torch.rand(2, 2, 6, 5, generator=g, dtype=torch.float64, requires_grad=True)
            off = ((torch.rand(2, taps, 6, 5, 2, generator=g, dtype=torch.float64) - 0.5) * 8).requires_grad_(True)
            out = sample_offsets(img, off)  # (B, S, C, H, W)
            u = torch.arange(5, dtype=torch.float64).view(1, 1, 5)
            v = torch.arange(6, dtype=torch.float64).view(1, 6, 1)
            grid = pixel_to_grid(torch.stack((u + off[..., 0], v + off[..., 1]), dim=-1), 6, 5)  # (B, S, H, W, 2)
            alone = torch.stack([torch.stack([F.grid_sample(img[b:b + 1], grid[b, s:s + 1], mode="bilinear",
                                                            padding_mode="border", align_corners=False)[0]
                                              for s in range(taps)]) for b in range(2)])
            torch.testing.assert_close(out, alone, atol=1e-12, rtol=0.0)
            weights = torch.rand(out.shape, generator=g, dtype=torch.float64)
            got = torch.autograd.grad((out * weights).sum(), (img, off))
            want = torch.autograd.grad((alone * weights).sum(), (img, off))
            for a, b in zip(got, want):
                torch.testing.assert_close(a, b, atol=1e-12, rtol=0.0)
    finally:
        torch.set_num_threads(before)
