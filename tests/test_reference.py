"""The references against closed forms: a plane, a 90-degree crease, convergence, and the
height-field reference against the ray-traced one where the depth buffer shows everything.

The crease value (used by several tests). A point on a plane at distance ``h`` from a
perpendicular wall (taller than R), rays of length ``R``, cosine-weighted directions ``w``
about the plane's normal. By Malley's method (the Nusselt analog) the projection
``(w_x, w_y)`` of a cosine-weighted direction onto the plane is uniform on the unit disk.
With x pointing to the wall, the ray reaches the wall at length ``h / w_x``, so it is
blocked iff ``w_x >= a = h / R`` (it then hits the wall at height ``h w_z / w_x <= R``).
The blocked fraction is the area of the disk segment ``x >= a`` over ``pi``:

``V(h) = 1 - (acos(a) - a sqrt(1 - a^2)) / pi`` for ``a <= 1``, else 1;

on the crease line (``h = 0``) exactly one half of the cosine-weighted hemisphere is blocked.
"""

import math

import numpy as np
import pytest
import torch
import trimesh

from analytic import crease, fronto_plane, rays, tilted_plane
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.truth.reference import cosine_directions, height_field_ao, ray_traced_ao
from ssao_torch.truth.scenes import render_depth, render_normals

R = 0.5


def crease_visibility(h: np.ndarray | torch.Tensor, radius: float = R):
    """The closed form of the module docstring, elementwise."""
    a = (h / radius).clip(0.0, 1.0)
    return 1.0 - (np.arccos(a) - a * np.sqrt(1.0 - a * a)) / np.pi


def crease_mesh() -> trimesh.Trimesh:
    """View space: the floor y = 1 (a slab below it) meeting the wall z = 4 (a slab behind it)."""
    floor = trimesh.creation.box((30.0, 0.2, 30.0))
    floor.apply_translation((0.0, 1.1, 4.0))
    wall = trimesh.creation.box((30.0, 30.0, 0.2))
    wall.apply_translation((0.0, 1.0 - 15.0, 4.1))
    return trimesh.util.concatenate([floor, wall])


def distance_to_other_plane(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(H, W): for a floor point the distance to the wall, for a wall point the height above the floor."""
    h, w = depth.shape[-2:]
    p = rays(K.double(), h, w) * depth[0].double()  # (3, H, W)
    on_floor = (p[1] - 1.0).abs() < 1e-4
    return torch.where(on_floor, 4.0 - p[2], 1.0 - p[1])


def test_closed_form_endpoints():
    assert crease_visibility(np.array(0.0)) == pytest.approx(0.5)
    assert crease_visibility(np.array(R)) == pytest.approx(1.0)
    assert crease_visibility(np.array(0.5 * R)) == pytest.approx(1 - (math.pi / 3 - math.sqrt(3) / 4) / math.pi)


class TestCosineDirections:
    def test_unit_upper_hemisphere_and_cosine_moments(self):
        n = torch.nn.functional.normalize(torch.randn(1, 3, 4, 5, dtype=torch.float64), dim=1)
        w = cosine_directions(n, 0, 256, 256, seed=3)  # (1, 256, 3, 4, 5)
        assert w.shape == (1, 256, 3, 4, 5)
        assert torch.allclose(w.norm(dim=2), torch.ones(()).double())
        cos = (w * n.unsqueeze(1)).sum(2)
        assert bool((cos >= 0).all())
        # cosine-weighted: E[cos] = 2/3, E[cos^2] = 1/2
        assert torch.allclose(cos.mean(1), torch.full((1, 4, 5), 2 / 3).double(), atol=0.01)
        assert torch.allclose((cos ** 2).mean(1), torch.full((1, 4, 5), 0.5).double(), atol=0.01)

    def test_chunks_are_slices_of_the_full_set(self):
        n = torch.tensor([0.0, 0.6, -0.8]).view(1, 3, 1, 1)
        full = cosine_directions(n, 0, 16, 16, seed=1)
        assert torch.equal(full[:, 5:9], cosine_directions(n, 5, 4, 16, seed=1))
        assert not torch.equal(full, cosine_directions(n, 0, 16, 16, seed=2))


class TestRayTraced:
    def test_lone_plane_is_unoccluded(self):
        K = intrinsics_from_fov(70.0, 16, 20)
        slab = trimesh.creation.box((60.0, 0.2, 60.0))
        slab.apply_translation((0.0, 1.1, 20.0))  # the floor y = 1 seen at an angle
        vis = ray_traced_ao(slab, K, 16, 20, R, rays=64)
        assert vis.shape == (1, 1, 16, 20) and vis.dtype == torch.float32
        assert bool((vis == 1).all())  # above the horizon: background, also 1

    def test_crease_matches_closed_form(self):
        h, w = 24, 32
        K = intrinsics_from_fov(70.0, h, w)
        mesh = crease_mesh()
        vis = ray_traced_ao(mesh, K, h, w, R, rays=256)[0, 0].double()
        dist = distance_to_other_plane(render_depth(mesh, K, h, w), K)
        expected = crease_visibility(dist.numpy())
        near = dist.numpy() < R
        assert near.sum() > 40  # many pixels within reach of the crease
        err = vis.numpy() - expected
        assert np.abs(err[near]).mean() < 0.02
        assert abs(err[near].mean()) < 0.006  # unbiased
        assert np.abs(err[~near]).max() == 0.0
        on_line = dist.numpy() < 0.05  # the rows next to the crease line: V near 1/2
        assert on_line.sum() >= 8 and vis.numpy()[on_line].mean() < 0.6
        assert np.abs(err[on_line]).mean() < 0.05

    def test_converges_like_monte_carlo(self):
        """Doubling the rays at least halves the variance across seeds (Monte Carlo: exactly
        halves; the stratified lattice: up to 2^1.5 with a discontinuous integrand)."""
        h, w = 12, 16
        K = intrinsics_from_fov(70.0, h, w)
        mesh = crease_mesh()
        var = {}
        for n in (16, 32):
            runs = torch.stack([ray_traced_ao(mesh, K, h, w, R, rays=n, seed=s) for s in range(10)])
            var[n] = runs.var(dim=0).mean().item()
        assert var[32] > 0
        assert 1.6 < var[16] / var[32] < 3.6

    def test_deterministic_and_background(self):
        K = intrinsics_from_fov(60.0, 12, 16)
        ball = trimesh.creation.icosphere(subdivisions=2, radius=0.6)
        ball.apply_translation((0.0, 0.0, 3.0))
        a = ray_traced_ao(ball, K, 12, 16, 2.0, rays=16, seed=4)
        assert torch.equal(a, ray_traced_ao(ball, K, 12, 16, 2.0, rays=16, seed=4))
        background = render_depth(ball, K, 12, 16) == 0
        assert background.any() and bool((a[background] == 1).all())

    def test_smooth_normals_tilted_off_a_plane_see_the_sky_view_factor(self):
        """A plane whose vertex normals are tilted by theta: the rays about the shading normal
        that point below the plane meet it, so V = (1 + cos theta) / 2 (the view factor of the
        sky from a surface tilted by theta); the face normals see the open plane, V = 1."""
        h, w, theta = 12, 16, math.radians(60.0)
        K = intrinsics_from_fov(50.0, h, w)
        tilted = np.array([math.sin(theta), 0.0, -math.cos(theta)])  # about the plane's -z normal
        quad = trimesh.Trimesh([[-40, -40, 3.0], [40, -40, 3.0], [40, 40, 3.0], [-40, 40, 3.0]],
                               [[0, 2, 1], [0, 3, 2]], vertex_normals=np.tile(tilted, (4, 1)), process=False)
        assert quad.face_normals[0] @ [0, 0, -1] > 0.999 and np.allclose(quad.vertex_normals, tilted)
        face = ray_traced_ao(quad, K, h, w, R, rays=128)
        smooth = ray_traced_ao(quad, K, h, w, R, rays=128, normals="smooth")
        assert bool((face == 1).all())
        expected = (1 + math.cos(theta)) / 2
        assert abs(smooth.mean().item() - expected) < 0.01
        assert (smooth - expected).abs().max().item() < 0.06  # 128 stratified rays per pixel

    def test_smooth_default_face_and_sphere(self):
        K = intrinsics_from_fov(60.0, 12, 16)
        ball = trimesh.creation.icosphere(subdivisions=2, radius=0.6)
        ball.apply_translation((0.0, 0.0, 3.0))
        face = ray_traced_ao(ball, K, 12, 16, 2.0, rays=16)
        assert torch.equal(face, ray_traced_ao(ball, K, 12, 16, 2.0, rays=16, normals="face"))
        assert bool((face == 1).all())  # convex: nothing above a facet's plane
        coarse = trimesh.creation.icosphere(subdivisions=0, radius=0.6)  # vertex normals ~37 deg off the faces
        coarse.apply_translation((0.0, 0.0, 3.0))
        smooth = ray_traced_ao(coarse, K, 12, 16, 2.0, rays=64, normals="smooth")
        seen = render_depth(coarse, K, 12, 16) > 0
        # about the smooth normal some rays dip under the facet's plane and meet the sphere;
        # at most (1 - cos 37 deg) / 2 = 0.1 of them, at a vertex
        assert 0.9 < smooth[seen].mean() < 0.995 and bool((smooth[~seen] == 1).all())

    def test_rejects_bad_arguments(self):
        K = intrinsics_from_fov(60.0, 4, 4)
        with pytest.raises(ValueError, match="normals must be one of"):
            ray_traced_ao(trimesh.creation.box(), K, 4, 4, 1.0, normals="phong")
        with pytest.raises(ValueError, match="radius"):
            ray_traced_ao(trimesh.creation.box(), K, 4, 4, 0.0)
        with pytest.raises(ValueError, match="rays"):
            ray_traced_ao(trimesh.creation.box(), K, 4, 4, 1.0, rays=0)
        with pytest.raises(ValueError, match="threads must be an int >= 1"):
            ray_traced_ao(trimesh.creation.box(), K, 4, 4, 1.0, threads=0)


class TestHeightField:
    @pytest.mark.parametrize("make", [fronto_plane, tilted_plane])
    @pytest.mark.parametrize("thickness", [math.inf, 0.1])
    def test_lone_plane_is_unoccluded(self, make, thickness):
        depth, K = make(24, 32)
        vis = height_field_ao(depth, K, R, rays=32, thickness=thickness)
        assert vis.shape == depth.shape and vis.dtype == depth.dtype
        assert bool((vis == 1).all())

    def _on_screen(self, depth, K, h, w):
        """Pixels whose every ray stays on screen: |du| <= f R (|x|/z + 1) / (z - R)."""
        f = float(K[0, 0])
        z = depth[0, 0]
        reach = f * R * (1.0 + 0.8) / (z - R) + 1.0
        v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        return (u >= reach) & (u <= w - 1 - reach) & (v >= reach) & (v <= h - 1 - reach)

    def test_crease_matches_closed_form(self):
        h, w = 40, 56
        depth, K, crease_row = crease(h, w)
        vis = height_field_ao(depth, K, R, rays=128)[0, 0]
        dist = distance_to_other_plane(depth, K)
        rows = (torch.arange(h) - crease_row).abs().view(h, 1) >= 2  # reconstructed normals are off at the line
        test = self._on_screen(depth, K, h, w) & rows & (dist < R)
        assert test.sum() > 40
        err = vis.numpy() - crease_visibility(dist.numpy())
        assert np.abs(err[test.numpy()]).mean() < 0.025
        assert abs(err[test.numpy()].mean()) < 0.01

    def test_agrees_with_ray_traced_on_a_planar_crease(self):
        """With the true normals both references trace the same rays; on a crease the depth
        buffer shows every occluder, so they agree ray for ray (up to off-screen rays)."""
        h, w = 32, 40
        K = intrinsics_from_fov(70.0, h, w)
        mesh = crease_mesh()
        depth, normals = render_depth(mesh, K, h, w), render_normals(mesh, K, h, w)
        traced = ray_traced_ao(mesh, K, h, w, R, rays=64, seed=7)[0, 0]
        screen = height_field_ao(depth, K, R, rays=64, seed=7, normals=normals)[0, 0]
        test = self._on_screen(depth.double(), K, h, w)
        assert test.sum() > 100 and traced[test].min() < 0.7
        assert (screen - traced)[test].abs().mean() < 0.01

    def test_thickness_lets_rays_pass_behind_a_thin_occluder(self):
        """A thin pole in front of a wall: with infinite thickness the wall behind it is
        shadowed in the height field (but not in reality); a small thickness removes that."""
        h, w = 24, 32
        K = intrinsics_from_fov(60.0, h, w)
        wall = trimesh.creation.box((20.0, 20.0, 0.2))
        wall.apply_translation((0.0, 0.0, 4.1))
        pole = trimesh.creation.box((0.4, 20.0, 0.1))
        pole.apply_translation((0.0, 0.0, 3.7))
        mesh = trimesh.util.concatenate([wall, pole])
        depth = render_depth(mesh, K, h, w)
        on_wall = (depth[0, 0] - 4.0).abs() < 1e-4
        inf = height_field_ao(depth, K, R, rays=32)[0, 0]
        thin = height_field_ao(depth, K, R, rays=32, thickness=0.1)[0, 0]
        traced = ray_traced_ao(mesh, K, h, w, R, rays=32)[0, 0]
        near = on_wall & (inf < 1)  # wall pixels beside the pole
        assert near.sum() >= 8
        assert inf[near].mean() < thin[near].mean() - 0.05
        assert (thin - traced)[near].abs().mean() < 0.5 * (inf - traced)[near].abs().mean()

    def test_background_deterministic_and_batched(self):
        depth, K, _ = crease(16, 20)
        depth = depth.clone()
        depth[..., :3, :] = 0.0
        depth[..., 3, 4] = float("nan")
        a = height_field_ao(depth, K, R, rays=8, seed=2)
        assert bool((a[..., :3, :] == 1).all()) and a[..., 3, 4].item() == 1.0
        assert not torch.isnan(a).any()
        batch = height_field_ao(torch.cat((depth, depth)), K, R, rays=8, seed=2)
        assert torch.equal(batch[:1], a) and torch.equal(batch[1:], a)

    def test_rejects_bad_arguments(self):
        depth, K = fronto_plane(8, 8)
        with pytest.raises(ValueError, match="thickness"):
            height_field_ao(depth, K, R, thickness=0.0)
        with pytest.raises(ValueError, match="steps"):
            height_field_ao(depth, K, R, steps=0)
        with pytest.raises(ValueError, match="normals"):
            height_field_ao(depth, K, R, normals=torch.zeros(1, 3, 4, 4, dtype=depth.dtype))


def _slow_cosine_directions(normals, first, count, rays, seed):
    """The image-shaped direction code ``ray_traced_ao`` used before it traced pixel lists."""
    from ssao_torch.camera import orthonormal_basis
    from ssao_torch.noise import pixel_noise

    _, _, h, w = normals.shape
    shift = pixel_noise(h, w, channels=2, seed=seed, dtype=torch.float64)  # (2, H, W)
    i = torch.arange(first, first + count, dtype=torch.float64).view(-1, 1, 1)
    x = torch.frac((i + 0.5) / rays + shift[0])
    y = torch.frac(i * ((math.sqrt(5.0) - 1.0) / 2.0) + shift[1])
    r, phi = torch.sqrt(x), 2.0 * math.pi * y
    local = torch.stack((r * torch.cos(phi), r * torch.sin(phi), torch.sqrt(1.0 - x)), dim=1).to(normals.dtype)
    local = local.unsqueeze(0)  # (1, count, 3, H, W)
    t, b = orthonormal_basis(normals)
    n = normals.unsqueeze(1)
    return local[:, :, 0:1] * t.unsqueeze(1) + local[:, :, 1:2] * b.unsqueeze(1) + local[:, :, 2:3] * n


def _slow_ray_traced_ao(mesh, K, height, width, radius, rays, pose, seed, normals):
    """``ray_traced_ao`` as it was before it was made faster: every ray's direction built for
    the whole image, one chunk of a million rays at a time (the slow reference)."""
    from ssao_torch.truth.reference import _OFFSET
    from ssao_torch.truth.scenes import CHUNK_RAYS, RayCaster, primary_hits, smooth_normals

    caster = RayCaster(mesh)
    depth, face, n_view, origins, directions, R = primary_hits(mesh, K, height, width, pose, caster)
    hit = face >= 0
    vis = np.ones(height * width)
    count = int(hit.sum())
    points = origins[hit] + depth[hit, None] * directions[hit]
    start = points + (_OFFSET * float(mesh.scale)) * (n_view[hit] @ R.T)
    n_rays = n_view if normals == "face" else smooth_normals(mesh, face, origins + depth[:, None] * directions, n_view, R)
    normals_image = torch.from_numpy(n_rays.T.reshape(1, 3, height, width).copy())
    hit_index = torch.from_numpy(np.flatnonzero(hit))
    per_chunk = max(1, CHUNK_RAYS // count)
    unoccluded = np.zeros(count)
    for first in range(0, rays, per_chunk):
        c = min(per_chunk, rays - first)
        w_view = _slow_cosine_directions(normals_image, first, c, rays, seed)
        w_view = w_view.flatten(3)[0, :, :, hit_index].permute(0, 2, 1).numpy()  # (c, N, 3)
        w_world = (w_view @ R.T).reshape(-1, 3)
        o = np.broadcast_to(start, (c, count, 3)).reshape(-1, 3)
        unoccluded += (~caster.occluded(o, w_world, radius).reshape(c, count)).sum(axis=0)
    vis[hit] = unoccluded / rays
    return torch.from_numpy(vis.reshape(1, 1, height, width).astype(np.float32))


@pytest.mark.parametrize("name, normals, rays, threads", [("contact", "face", 40, 1), ("thin", "smooth", 23, 3),
                                                          ("terrain", "face", 9, 2)])
def test_ray_traced_is_bit_for_bit_the_slow_reference(name, normals, rays, threads, monkeypatch):
    """The fast path traces the very same rays: the same float32 origins and directions reach
    Embree, and the visibility is identical, not just close (the harness caches references
    by version, and the accuracy reports depend on them). Small chunks of a few ray indices
    each, the last one partial, exercise the chunking; on several threads too."""
    from ssao_torch.truth import reference
    from ssao_torch.truth.scenes import RayCaster, load_scene

    monkeypatch.setattr(reference, "_TRACE_CHUNK_RAYS", 3000)
    scene = load_scene(name)
    h, w = 24, 32
    K = scene.intrinsics(h, w)
    fast = ray_traced_ao(scene.mesh, K, h, w, scene.radius, rays=rays, pose=scene.pose, seed=5, normals=normals,
                         threads=threads)
    slow = _slow_ray_traced_ao(scene.mesh, K, h, w, scene.radius, rays, scene.pose, 5, normals)
    assert (fast < 1).float().mean() > 0.2  # a real test: many pixels are occluded
    assert torch.equal(fast, slow)

    occluded = RayCaster.occluded
    chunks = []  # the rays of each query, in Embree's float32, ray index major in both paths

    def recording(self, origins, directions, max_distance):
        chunks.append((np.asarray(origins, np.float32), np.asarray(directions, np.float32)))
        return occluded(self, origins, directions, max_distance)

    monkeypatch.setattr(RayCaster, "occluded", recording)
    rays_of = {}
    for key, run in (("fast", lambda: ray_traced_ao(scene.mesh, K, h, w, scene.radius, rays=rays, pose=scene.pose,
                                                     seed=5, normals=normals, threads=1)),
                     ("slow", lambda: _slow_ray_traced_ao(scene.mesh, K, h, w, scene.radius, rays, scene.pose, 5,
                                                          normals))):
        chunks.clear()
        run()
        rays_of[key] = len(chunks), [np.concatenate([chunk[i] for chunk in chunks]) for i in (0, 1)]
    assert rays_of["fast"][0] > 2 and rays_of["slow"][0] == 1
    assert np.array_equal(rays_of["fast"][1][0], rays_of["slow"][1][0])  # origins
    assert np.array_equal(rays_of["fast"][1][1], rays_of["slow"][1][1])  # directions


def test_speed_benchmark_measures_both_throughputs():
    """``python -m benchmarks.reference_speed`` on a tiny view: the replayed rays are the
    traced ones, and both rates come out in the report."""
    from benchmarks import reference_speed

    got = reference_speed.measure("corner", 12, 16, 8, threads=2, repeats=1)
    assert got["rays"] % 8 == 0 and 0 < got["rays"] <= 12 * 16 * 8
    assert got["end_to_end"] > 0 and got["embree"] > 0
    text = reference_speed.report([("corner", 2, got)], 12, 16, 8, 1, (0.0, 0.0, 0.0), 1.0)
    assert "python -m benchmarks.reference_speed --out docs/REFERENCE_SPEED.md" in text and "| corner | 2 |" in text
    assert "- Memory: filling 64 MiB takes" in text  # the machine state the rates were measured in
