"""Scenes, mesh loading, look-at and depth/normal rendering against closed forms and an
independent intersector (trimesh's float64 ray/triangle code instead of Embree)."""

import hashlib
import math

import numpy as np
import pytest
import torch
import trimesh

from analytic import planes_depth, rays
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.truth.reference import ray_traced_ao
from ssao_torch.truth.scenes import (
    HELD_OUT,
    SCENES,
    RayCaster,
    Scene,
    camera_rays,
    load_mesh,
    load_scene,
    look_at,
    render_depth,
    render_normals,
    scene_views,
    vertex_normals,
)

H, W = 24, 32


def _quad(normal_axis_value: float) -> trimesh.Trimesh:
    """A large square in the plane z = value (view space)."""
    z = normal_axis_value
    return trimesh.Trimesh([[-50, -50, z], [50, -50, z], [50, 50, z], [-50, 50, z]], [[0, 1, 2], [0, 2, 3]])


class TestRenderDepth:
    def test_fronto_plane_is_constant_z_not_ray_length(self):
        K = intrinsics_from_fov(90.0, H, W)
        depth = render_depth(_quad(3.0), K, H, W)
        assert depth.shape == (1, 1, H, W) and depth.dtype == torch.float32
        assert torch.allclose(depth, torch.full_like(depth, 3.0), atol=1e-5)

    def test_tilted_plane_matches_closed_form(self):
        K = intrinsics_from_fov(70.0, H, W, dtype=torch.float64)
        # the floor y = 1 (view space), as a thin closed slab
        slab = trimesh.creation.box((40.0, 0.1, 40.0))
        slab.apply_translation((0.0, 1.05, 20.0))
        expected = planes_depth([((0.0, 1.0, 0.0), 1.0)], K, H, W).float()
        depth = render_depth(slab, K, H, W)
        seen = (expected > 0) & (expected < 25.0)  # the slab spans z in [0, 40], x in [-20, 20]
        assert seen.float().mean() > 0.3
        assert torch.allclose(depth[seen], expected[seen], rtol=1e-5, atol=1e-5)
        assert bool((depth[expected == 0] == 0).all())  # above the horizon: background

    def test_sphere_matches_analytic_z_along_the_axis(self):
        K = intrinsics_from_fov(60.0, H, W, dtype=torch.float64)
        centre, r = np.array([0.3, -0.2, 5.0]), 1.5
        sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
        sphere.apply_translation(centre)
        d = rays(K, H, W).reshape(3, -1).T.numpy()  # (N, 3), z = 1
        # |t d - c|^2 = r^2, smaller root
        a, b, c = (d * d).sum(1), -2 * d @ centre, centre @ centre - r * r
        disc = b * b - 4 * a * c
        t = np.where(disc > 0, (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a), 0.0).reshape(H, W)
        depth = render_depth(sphere, K, H, W)[0, 0].double().numpy()
        inside = disc.reshape(H, W) > 0.05 * 4 * a.reshape(H, W) * r * r  # away from the silhouette
        assert inside.sum() > 50
        assert np.abs(depth[inside] - t[inside]).max() < 2e-3 * r
        # ray length would differ from z by far more than that
        length = t * np.sqrt(a.reshape(H, W))
        assert np.abs(length[inside] - t[inside]).max() > 0.02

    def test_pose_equals_mesh_moved_into_view_space(self):
        mesh = trimesh.creation.capsule(height=1.0, radius=0.4)
        pose = look_at((2.0, -3.0, 1.5), (0.0, 0.0, 0.2))
        K = intrinsics_from_fov(50.0, H, W)
        world = render_depth(mesh, K, H, W, pose=pose)
        view_mesh = mesh.copy()
        view_mesh.apply_transform(np.linalg.inv(pose))
        view = render_depth(view_mesh, K, H, W)
        assert (world > 0).float().mean() > 0.1
        assert torch.allclose(world, view, atol=1e-4)


class TestRenderNormals:
    def test_plane_normal_faces_the_camera(self):
        K = intrinsics_from_fov(90.0, H, W)
        n = render_normals(_quad(3.0), K, H, W)
        assert n.shape == (1, 3, H, W)
        expected = torch.tensor([0.0, 0.0, -1.0]).view(1, 3, 1, 1).expand_as(n)
        assert torch.allclose(n, expected, atol=1e-6)

    def test_sphere_normals_are_radial(self):
        K = intrinsics_from_fov(60.0, H, W)
        centre = torch.tensor([0.0, 0.0, 4.0]).view(1, 3, 1, 1)
        sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
        sphere.apply_translation(centre.flatten().numpy())
        depth = render_depth(sphere, K, H, W)
        n = render_normals(sphere, K, H, W)
        points = rays(K.double(), H, W).float().unsqueeze(0) * depth
        radial = points - centre
        radial = radial / radial.norm(dim=1, keepdim=True)
        seen = (depth > 0).expand_as(n)
        assert (depth > 0).sum() > 50
        cos = (n * radial).sum(1)[seen[:, 0]]
        assert cos.min() > 0.995  # facets of a 5120-triangle sphere
        assert bool(((n * points).sum(1)[seen[:, 0]] < 0).all())
        assert bool((n[~seen] == 0).all())


class TestSmoothNormals:
    """normals="smooth": the vertex normals interpolated at the hit point (Phong 1975)."""

    def _sphere(self, subdivisions: int = 1):
        sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
        sphere.apply_translation((0.0, 0.0, 4.0))
        return sphere

    def _radial(self, depth, K):
        points = rays(K.double(), H, W).unsqueeze(0) * depth.double()
        radial = points - torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64).view(1, 3, 1, 1)
        return radial / radial.norm(dim=1, keepdim=True), (depth > 0)[:, 0]

    def test_sphere_smooth_normals_are_far_closer_to_the_analytic_normal(self):
        K = intrinsics_from_fov(60.0, H, W)
        sphere = self._sphere()  # 80 facets: face normals off by several degrees
        depth = render_depth(sphere, K, H, W)
        radial, seen = self._radial(depth, K)
        face = render_normals(sphere, K, H, W).double()
        smooth = render_normals(sphere, K, H, W, normals="smooth").double()
        assert seen.sum() > 100
        err_face = torch.acos((face * radial).sum(1)[seen].clamp(max=1.0))
        err_smooth = torch.acos((smooth * radial).sum(1)[seen].clamp(max=1.0))
        assert torch.allclose(smooth.norm(dim=1)[seen], torch.ones(()).double(), atol=1e-6)
        assert err_smooth.mean() < 0.25 * err_face.mean()
        assert err_smooth.max() < 0.5 * err_face.max()
        assert bool((smooth[(~seen).unsqueeze(1).expand_as(smooth)] == 0).all())

    def test_matches_a_per_pixel_loop(self):
        h, w = 12, 16
        K = intrinsics_from_fov(40.0, h, w)
        sphere = self._sphere(0)
        smooth = render_normals(sphere, K, h, w, normals="smooth").double()[0]
        origins, directions, _ = camera_rays(K, h, w)
        t, face = RayCaster(sphere, "triangle").first_hit(origins, directions)

        def area(x, y, z):
            return np.linalg.norm(np.cross(y - x, z - x))

        for i in np.flatnonzero(face >= 0):
            p = origins[i] + t[i] * directions[i]
            a, b, c = sphere.triangles[face[i]]
            weights = np.array([area(p, b, c), area(a, p, c), area(a, b, p)]) / area(a, b, c)  # barycentric
            n = weights @ vertex_normals(sphere)[sphere.faces[face[i]]]
            n = n / np.linalg.norm(n)
            n = -n if sphere.face_normals[face[i]] @ directions[i] > 0 else n  # flipped with its face
            np.testing.assert_allclose(smooth[:, i // w, i % w].numpy(), n, atol=1e-5)
        assert (face >= 0).sum() > 40

    def test_vertex_normals_by_angle_and_supplied(self):
        # a unit cube's corner: three faces meet at right angles, so the normal is the diagonal
        cube = trimesh.creation.box((1.0, 1.0, 1.0))
        n = vertex_normals(cube)
        np.testing.assert_allclose(np.abs(n), np.full((8, 3), 1 / math.sqrt(3)), atol=1e-12)
        np.testing.assert_allclose(np.sign(n), np.sign(cube.vertices))  # outwards
        # an icosphere's vertex normals are radial (symmetric fan of faces)
        sphere = trimesh.creation.icosphere(subdivisions=1)
        radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
        assert (vertex_normals(sphere) * radial).sum(1).min() > 0.9999
        given = np.tile([0.0, 0.6, 0.8], (3, 1))
        tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], vertex_normals=given, process=False)
        np.testing.assert_allclose(vertex_normals(tri), given)

    def test_vertex_normals_follow_trimesh_rule(self):
        pytest.importorskip("scipy", reason="trimesh computes its own vertex normals with scipy.sparse")
        mesh = load_scene("terrain").mesh
        bare = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)  # no cached normals
        np.testing.assert_allclose(vertex_normals(bare), bare.vertex_normals, atol=1e-12)

    def test_flat_mesh_smooth_equals_face_and_default_is_face(self):
        K = intrinsics_from_fov(90.0, H, W)
        quad = _quad(3.0)
        face = render_normals(quad, K, H, W)
        assert torch.equal(face, render_normals(quad, K, H, W, normals="face"))
        assert torch.allclose(render_normals(quad, K, H, W, normals="smooth"), face, atol=1e-7)
        scene = load_scene("corner")
        depth, K, n = scene_views(scene, 12, 16)
        assert torch.equal(n, render_normals(scene.mesh, K, 12, 16, scene.pose))
        d2, _, smooth = scene_views(scene, 12, 16, normals="smooth")
        assert torch.equal(d2, depth) and not torch.equal(smooth, n)  # the boxes' shared corners bend them

    def test_bad_mode(self):
        K = intrinsics_from_fov(90.0, 4, 4)
        with pytest.raises(ValueError, match=r"normals must be one of \('face', 'smooth'\), got 'vertex'"):
            render_normals(_quad(3.0), K, 4, 4, normals="vertex")
        with pytest.raises(ValueError, match="normals must be one of"):
            scene_views(load_scene("corner"), 4, 4, normals=None)


class TestIndependentIntersector:
    """Embree against trimesh's float64 ray/triangle intersector on meshes not in the scenes."""

    @pytest.mark.parametrize("make", [
        lambda: trimesh.creation.capsule(height=1.2, radius=0.5),
        lambda: trimesh.creation.annulus(r_min=0.3, r_max=0.8, height=0.5, sections=24),
    ])
    def test_first_hits_agree(self, make):
        mesh = make()
        origins, directions, _ = camera_rays(intrinsics_from_fov(55.0, 12, 16), 12, 16,
                                             look_at((1.5, -2.5, 1.2), (0.0, 0.0, 0.0)))
        t_embree, f_embree = RayCaster(mesh, "embree").first_hit(origins, directions)
        t_exact, f_exact = RayCaster(mesh, "triangle").first_hit(origins, directions)
        hit = np.isfinite(t_exact)
        assert hit.sum() > 20
        np.testing.assert_array_equal(np.isfinite(t_embree), hit)
        np.testing.assert_allclose(t_embree[hit], t_exact[hit], rtol=1e-5, atol=1e-5)
        normals = mesh.face_normals
        cos = np.abs((normals[f_embree[hit]] * normals[f_exact[hit]]).sum(1))
        assert (cos > 0.999).mean() > 0.95  # only rays through a shared edge may pick the neighbour

    def test_occlusion_queries_agree(self):
        mesh = trimesh.creation.capsule(height=1.2, radius=0.5)
        rng = np.random.default_rng(1)
        origins = rng.uniform(-1.5, 1.5, (400, 3))
        directions = rng.normal(size=(400, 3))
        a = RayCaster(mesh, "embree").occluded(origins, directions, 0.7)
        b = RayCaster(mesh, "triangle").occluded(origins, directions, 0.7)
        assert 0.1 < b.mean() < 0.9
        assert (a == b).mean() > 0.99

    def test_bad_backend(self):
        with pytest.raises(ValueError, match="backend"):
            RayCaster(trimesh.creation.box(), "optix")


class TestLookAt:
    def test_axes(self):
        eye, target = np.array([3.0, -4.0, 2.0]), np.array([0.0, 1.0, 0.5])
        pose = look_at(eye, target)
        R = pose[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], (target - eye) / np.linalg.norm(target - eye))
        assert R[2, 1] < 0  # the camera's y (down) points against world +z (up)
        np.testing.assert_allclose(pose[:3, 3], eye)

    def test_up_appears_up(self):
        pose = look_at((0.0, -5.0, 1.0), (0.0, 0.0, 1.0))
        K = intrinsics_from_fov(60.0, H, W).double().numpy()
        above = np.linalg.inv(pose) @ np.array([0.0, 0.0, 2.0, 1.0])  # a point above the target
        right = np.linalg.inv(pose) @ np.array([1.0, 0.0, 1.0, 1.0])  # and one to its +x
        assert (K @ above[:3])[1] / above[2] < K[1, 2]
        assert (K @ right[:3])[0] / right[2] > K[0, 2]

    def test_parallel_up_raises(self):
        with pytest.raises(ValueError, match="up"):
            look_at((0, 0, 5), (0, 0, 0))


class TestLoadMesh:
    def test_round_trip(self, tmp_path):
        mesh = trimesh.creation.icosphere(subdivisions=2)
        for suffix in (".ply", ".obj", ".stl"):
            path = tmp_path / f"sphere{suffix}"
            mesh.export(path)
            loaded = load_mesh(path)
            assert len(loaded.faces) == len(mesh.faces)

    def test_errors(self, tmp_path):
        with pytest.raises(ValueError, match="existing"):
            load_mesh(tmp_path / "missing.obj")
        bad = tmp_path / "bad.ply"
        bad.write_text("not a mesh")
        with pytest.raises(ValueError, match="bad.ply"):
            load_mesh(bad)


class TestScenes:
    def test_names_and_unknown(self):
        assert 5 <= len(SCENES) <= 7
        with pytest.raises(ValueError, match="scene must be one of"):
            load_scene("moon")

    def test_held_out_set_is_disjoint_from_the_built_in_one(self):
        assert 4 <= len(HELD_OUT) <= 5 and not set(HELD_OUT) & set(SCENES)

        def digest(name):
            mesh = load_scene(name).mesh
            return hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()

        built_in = {digest(n) for n in SCENES}
        held_out = {digest(n) for n in HELD_OUT}
        assert len(held_out) == len(HELD_OUT) and not held_out & built_in

    @pytest.mark.parametrize("name", SCENES + HELD_OUT)
    def test_scene_is_closed_framed_and_occluded(self, name):
        scene = load_scene(name)
        assert isinstance(scene, Scene) and scene.radius == 0.5 and scene.description
        assert scene.mesh.is_watertight and scene.mesh.is_winding_consistent
        depth, K, normals = scene_views(scene, H, W)
        assert K.shape == (3, 3)
        valid = depth > 0
        assert bool(torch.isfinite(depth).all())
        assert valid.float().mean() > 0.9  # little background
        assert torch.allclose(normals.norm(dim=1, keepdim=True)[valid], torch.ones(()), atol=1e-5)
        vis = ray_traced_ao(scene.mesh, K, H, W, scene.radius, rays=32, pose=scene.pose)
        assert (vis[valid] < 0.8).float().mean() > 0.08  # a good share of clearly occluded pixels
        assert 0.75 < vis[valid].mean() < 0.97

    def test_scene_views_match_render_functions(self):
        scene = load_scene("contact")
        depth, K, normals = scene_views(scene, H, W)
        assert torch.equal(depth, render_depth(scene.mesh, K, H, W, scene.pose))
        assert torch.equal(normals, render_normals(scene.mesh, K, H, W, scene.pose))
        assert math.isclose(float(K[0, 0]), 0.5 * W / math.tan(math.radians(scene.fov_degrees) / 2), rel_tol=1e-6)
