"""Camera geometry: intrinsics, unprojection (vs kornia), normals, depth buffers, masks."""

from __future__ import annotations

import math

import kornia
import pytest
import torch

import analytic
from ssao_torch.camera import (
    depth_to_points,
    fill_background,
    intrinsics_from_fov,
    linear_depth_from_buffer,
    normals_from_depth,
    orthonormal_basis,
    pixels_per_unit,
    valid_mask,
)


def test_intrinsics_from_fov():
    K = intrinsics_from_fov(90.0, 10, 20)
    assert K[0, 0] == pytest.approx(10.0) and K[1, 1] == pytest.approx(10.0)
    assert K[0, 2] == pytest.approx(9.5) and K[1, 2] == pytest.approx(4.5)
    Kv = intrinsics_from_fov(90.0, 10, 20, axis="vertical")
    assert Kv[1, 1] == pytest.approx(5.0)
    for bad in (0.0, 180.0, -5.0):
        with pytest.raises(ValueError, match="fov_degrees"):
            intrinsics_from_fov(bad, 10, 20)
    with pytest.raises(ValueError, match="axis"):
        intrinsics_from_fov(60.0, 10, 20, axis="diagonal")


def test_points_match_kornia():
    K = intrinsics_from_fov(70.0, 12, 16, dtype=torch.float64)
    depth = 1.0 + torch.rand(2, 1, 12, 16, dtype=torch.float64)
    ours = depth_to_points(depth, K.expand(2, 3, 3))
    theirs = kornia.geometry.depth.depth_to_3d_v2(depth[:, 0], K.expand(2, 3, 3)).permute(0, 3, 1, 2)
    torch.testing.assert_close(ours, theirs)


def test_points_reproject_with_skew():
    K = intrinsics_from_fov(70.0, 12, 16, dtype=torch.float64)
    K[0, 1] = 0.3  # skew: the full inverse of K is used
    depth = 1.0 + torch.rand(1, 1, 12, 16, dtype=torch.float64)
    pts = depth_to_points(depth, K.unsqueeze(0))
    pix = torch.einsum("ij,bjhw->bihw", K, pts / pts[:, 2:3])
    v, u = torch.meshgrid(torch.arange(12.0), torch.arange(16.0), indexing="ij")
    torch.testing.assert_close(pix[0, 0], u.double())
    torch.testing.assert_close(pix[0, 1], v.double())
    torch.testing.assert_close(pts[:, 2:3], depth)


def test_points_orthographic():
    K = torch.tensor([[[10.0, 0, 1.5], [0, 10.0, 0.5], [0, 0, 1]]])
    pts = depth_to_points(torch.full((1, 1, 2, 4), 7.0), K, orthographic=True)
    assert pts[0, :, 1, 3].tolist() == pytest.approx([0.15, 0.05, 7.0])


def test_normals_of_planes():
    depth, K = analytic.tilted_plane(24, 32)  # the floor y = 1 fills the lower half
    valid = valid_mask(depth)
    n = normals_from_depth(depth_to_points(fill_background(depth, valid), K.unsqueeze(0)), valid)
    floor = valid.expand_as(n)
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64).view(1, 3, 1, 1).expand_as(n)
    torch.testing.assert_close(n[floor], up[floor])
    assert int(valid.sum()) > 200


def test_normals_do_not_smear_across_depth_edges():
    """A box in front of a wall: pixels on both sides of the silhouette keep their own normal."""
    K = intrinsics_from_fov(60.0, 20, 20, dtype=torch.float64)
    depth = torch.full((1, 1, 20, 20), 5.0, dtype=torch.float64)
    depth[..., 5:15, 5:15] = 2.0
    n = normals_from_depth(depth_to_points(depth, K.unsqueeze(0)))
    facing = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).view(1, 3, 1, 1).expand_as(n)
    torch.testing.assert_close(n, facing, atol=1e-9, rtol=0)


@pytest.mark.parametrize("orthographic", [False, True])
def test_normals_pick_their_own_plane_beyond_a_convex_edge(orthographic):
    """Two planes meeting between columns 5 and 6, the right one much steeper in depth:
    column 6's depth difference towards column 5 (across the edge) is the smaller one, so
    the smaller-difference rule alone takes the wrong plane there; extrapolating two
    neighbours each way picks the right one at every pixel."""
    K = intrinsics_from_fov(60.0, 6, 12, dtype=torch.float64).unsqueeze(0)
    u = torch.arange(12, dtype=torch.float64).expand(1, 1, 6, 12)
    # Affine in the pixel on each plane: 1 / z (perspective) or z (orthographic).
    gentle, steep = 0.01 * (u - 5.5), 0.12 * (u - 5.5)
    if orthographic:
        gentle, steep = 3.0 + 10 * gentle, 3.0 + 10 * steep
        to_depth = lambda w: w
    else:
        gentle, steep = 1.0 / 3.0 - gentle, 1.0 / 3.0 - steep
        to_depth = lambda w: 1.0 / w
    left = u <= 5
    depth = to_depth(torch.where(left, gentle, steep))
    z = depth[0, 0, 0]
    assert abs(float(z[6] - z[5])) < abs(float(z[7] - z[6]))  # the smaller difference crosses the edge

    def normals(d):
        return normals_from_depth(depth_to_points(d, K, orthographic=orthographic), orthographic=orthographic)

    expected = torch.where(left, normals(to_depth(gentle)), normals(to_depth(steep)))
    torch.testing.assert_close(normals(depth), expected, atol=1e-9, rtol=0)


def test_normals_of_a_strip_between_a_wall_and_the_background():
    """A 2-pixel strip before a wall, background beyond it: the extrapolation towards the
    background would read a far point, so there the strip keeps the smaller difference, its
    own plane."""
    K = intrinsics_from_fov(60.0, 5, 11, dtype=torch.float64)
    depth = torch.tensor([4.0] * 5 + [3.0] * 2 + [0.0] * 4, dtype=torch.float64).expand(1, 1, 5, 11).clone()
    valid = valid_mask(depth)
    n = normals_from_depth(depth_to_points(fill_background(depth, valid), K.unsqueeze(0)), valid)
    facing = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).view(1, 3, 1, 1).expand_as(n)
    torch.testing.assert_close(n, facing, atol=1e-9, rtol=0)


def test_normals_stay_unit_at_a_point_on_the_eye():
    """A point at z = 0 (no mask given) makes 1 / z infinite in the side choice: the choice
    only selects, so every normal is still finite and unit."""
    K = intrinsics_from_fov(60.0, 6, 9).unsqueeze(0)
    depth = torch.full((1, 1, 6, 9), 3.0)
    depth[..., 2, 4] = 0.0
    n = normals_from_depth(depth_to_points(depth, K))
    assert bool(torch.isfinite(n).all())
    torch.testing.assert_close(n.norm(dim=1), torch.ones(1, 6, 9))


def test_normals_with_background_and_one_pixel_images():
    K = intrinsics_from_fov(60.0, 1, 9)
    depth = torch.full((1, 1, 1, 9), 3.0)
    valid = valid_mask(depth)
    n = normals_from_depth(depth_to_points(depth, K.unsqueeze(0)), valid)
    assert torch.isfinite(n).all()
    torch.testing.assert_close(n.norm(dim=1), torch.ones(1, 1, 9))
    assert bool(((n * depth_to_points(depth, K.unsqueeze(0))).sum(1) < 0).all())


def test_valid_mask_and_fill():
    depth = torch.tensor([[[[1.0, 0.0, -1.0, float("nan"), float("inf"), 3.0]]]], requires_grad=True)
    valid = valid_mask(depth)
    assert valid.tolist() == [[[[True, False, False, False, False, True]]]]
    filled = fill_background(depth, valid)
    assert torch.isfinite(filled).all() and float(filled.detach()[0, 0, 0, 1]) > 3.0
    filled.sum().backward()
    # the four background pixels are filled at 4 * 3.0 + 1 and pass their gradient to the largest depth
    assert depth.grad.tolist() == [[[[1.0, 0.0, 0.0, 0.0, 0.0, 1.0 + 4 * 4.0]]]]


@pytest.mark.parametrize("far", [10.0, math.inf])
@pytest.mark.parametrize("reversed_z", [False, True])
def test_depth_buffer_round_trip(far, reversed_z):
    near = 0.1
    z = torch.tensor([0.1, 0.5, 1.0, 3.0, 9.9], dtype=torch.float64).view(1, 1, 1, 5)
    d = (1 - near / z) if math.isinf(far) else far * (z - near) / (z * (far - near))
    if reversed_z:
        d = 1 - d
    torch.testing.assert_close(linear_depth_from_buffer(d, near, far, reversed_z=reversed_z), z)
    gl = linear_depth_from_buffer(d * 2 - 1, near, far, reversed_z=reversed_z, ndc_range="-11")
    torch.testing.assert_close(gl, z)


def test_depth_buffer_clear_value_is_background():
    clear = torch.tensor([[[[1.0, float("nan"), 1.5, -0.1]]]])
    assert bool((linear_depth_from_buffer(clear, 0.1, 100.0) == 0).all())
    with pytest.raises(ValueError, match="near"):
        linear_depth_from_buffer(clear, 0.0)
    with pytest.raises(ValueError, match="far"):
        linear_depth_from_buffer(clear, 1.0, 0.5)


def test_pixels_per_unit():
    K = intrinsics_from_fov(90.0, 10, 10).unsqueeze(0)
    z = torch.full((1, 1, 10, 10), 2.0)
    assert float(pixels_per_unit(z, K)[0, 0, 0, 0]) == pytest.approx(2.5)
    assert float(pixels_per_unit(z, K, orthographic=True)[0, 0, 0, 0]) == pytest.approx(5.0)


def test_orthonormal_basis_for_every_normal():
    n = torch.randn(1, 3, 8, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    n[0, :, 0, 0] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)  # the branch's edge
    n[0, :, 0, 1] = torch.tensor([1e-9, 0.0, -1.0], dtype=torch.float64)
    n = n / n.norm(dim=1, keepdim=True)
    t, b = orthonormal_basis(n)
    for u, v in ((t, t), (b, b), (n, n)):
        torch.testing.assert_close((u * v).sum(1), torch.ones(1, 8, 8, dtype=torch.float64))
    for u, v in ((t, b), (t, n), (b, n)):
        torch.testing.assert_close((u * v).sum(1), torch.zeros(1, 8, 8, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.cross(t, b, dim=1), n)  # right-handed
