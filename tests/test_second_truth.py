"""A second ground truth: ray_traced_ao against ray casters this project did not write.

The peers: libigl's Embree intersector (``igl.embree.EmbreeIntersector``, from the ``libigl``
wheel; its own Embree build and ray set-up, not ``embreex``) and trimesh's pure numpy float64
ray/triangle intersector (no Embree at all). Everything the reference computes before the
intersection is written out again here, from the camera's definition (CONVENTIONS.md): the
pixel rays ``K^-1 [u, v, 1]``, the first hit, its face normal turned to the camera, the
ray origins offset along it, and the ray length ``R``. Two checks on the built-in scenes:

* matched rays (the reference's own cosine-weighted directions about the peer's normals):
  then only the intersection code differs, and the two must agree far below the Monte
  Carlo noise (a ray grazing an edge may go either way in float32);
* independent rays (cosine-weighted by Malley's method from numpy's generator, in a basis
  built here): two unbiased estimates of one integral, whose difference must be the noise
  of the ray count: per pixel, a binomial of ``n`` rays has variance ``p (1 - p) / n`` (the
  reference's stratified rays have less), so the mean of the squared differences is at
  most about ``2 p (1 - p) / n`` and their mean is within 3 standard errors of 0.

libigl's own ``igl.embree.ambient_occlusion`` is not used as is: it draws uniform (not
cosine-weighted) directions of unbounded length, another integral than CONVENTIONS.md's.
"""

import functools

import numpy as np
import pytest
import torch
import trimesh

from ssao_torch.truth.reference import _OFFSET, cosine_directions, ray_traced_ao
from ssao_torch.truth.scenes import SCENES, load_scene

H, W, RAYS, SEED = 12, 16, 64, 5


class LibiglPeer:
    """First hits and occlusion through libigl's Embree, one ray per call (float32)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        embree = pytest.importorskip("igl.embree", reason="libigl is not installed (pip install libigl, part of the dev extra)")
        self._ei = embree.EmbreeIntersector()
        self._ei.init(np.asfortranarray(mesh.vertices, dtype=np.float32), np.asfortranarray(mesh.faces, dtype=np.int32))

    def first(self, origins: np.ndarray, directions: np.ndarray, far: float = np.inf):
        t, face = np.full(len(origins), np.inf), np.full(len(origins), -1)
        o32, d32 = origins.astype(np.float32), directions.astype(np.float32)
        for i in range(len(origins)):
            f, dist, _, _ = self._ei.intersectRay_first(o32[i], d32[i], 0.0, far)
            if f >= 0:
                t[i], face[i] = dist, f
        return t, face


class TrianglePeer:
    """trimesh's float64 ray/triangle intersector (rtree candidates, exact tests)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self._rmi = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def first(self, origins: np.ndarray, directions: np.ndarray, far: float = np.inf):
        t, face = np.full(len(origins), np.inf), np.full(len(origins), -1)
        length = np.linalg.norm(directions, axis=1)
        tri, ray, loc = self._rmi.intersects_id(origins, directions / length[:, None], multiple_hits=False,
                                                return_locations=True)
        dist = np.linalg.norm(loc - origins[ray], axis=1) / length[ray]
        keep = dist <= far
        t[ray[keep]], face[ray[keep]] = dist[keep], tri[keep]
        return t, face


def primary(scene, peer):
    """World hit points, camera-facing face normals (world and view), hit mask: from scratch."""
    K = scene.intrinsics(H, W).double().numpy()
    v, u = np.mgrid[0:H, 0:W]
    d_view = np.linalg.inv(K) @ np.stack((u.ravel(), v.ravel(), np.ones(H * W)))  # (3, N), z = 1
    R, eye = scene.pose[:3, :3], scene.pose[:3, 3]
    d_world = (R @ d_view).T  # (N, 3)
    origins = np.tile(eye, (H * W, 1))
    t, face = peer.first(origins, d_world)
    hit = face >= 0
    n = np.zeros((H * W, 3))
    n[hit] = scene.mesh.face_normals[face[hit]]
    n[(n * d_world).sum(1) > 0] *= -1.0  # towards the camera
    points = origins + np.where(hit, t, 0.0)[:, None] * d_world
    return points, n, n @ R, hit  # n @ R: R^T n per row, view space


def independent_directions(n: np.ndarray, rays: int, rng: np.random.Generator) -> np.ndarray:
    """(rays, N, 3) cosine-weighted unit directions about unit normals n (N, 3): Malley's method."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(n, helper)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    x, y = rng.random((2, rays, len(n), 1))
    r, phi = np.sqrt(x), 2 * np.pi * y
    return r * np.cos(phi) * t + r * np.sin(phi) * b + np.sqrt(1 - x) * n


def peer_visibility(scene, peer, directions_world, points, n, hit):
    """Fraction of each hit pixel's rays that hit nothing within the scene's radius."""
    start = points[hit] + (_OFFSET * float(scene.mesh.scale)) * n[hit]  # the reference's origin offset
    rays = directions_world.shape[0]
    o = np.broadcast_to(start, (rays,) + start.shape).reshape(-1, 3)
    blocked = peer.first(o, directions_world.reshape(-1, 3), far=scene.radius)[1] >= 0
    vis = np.ones(H * W)
    vis[hit] = 1.0 - blocked.reshape(rays, -1).mean(axis=0)
    return vis


def reference(scene, rays: int = RAYS):
    K = scene.intrinsics(H, W)
    return ray_traced_ao(scene.mesh, K, H, W, scene.radius, rays=rays, pose=scene.pose, seed=SEED)[0, 0].double()


def matched(scene, peer, rays: int):
    """Per-pixel visibility (ours, peer's) with the reference's own rays about the peer's normals."""
    points, n, n_view, hit = primary(scene, peer)
    image = torch.from_numpy(n_view.T.reshape(1, 3, H, W).copy())
    w_view = cosine_directions(image, 0, rays, rays, SEED)[0].flatten(2).permute(0, 2, 1).numpy()  # (rays, N, 3)
    w_world = (w_view @ scene.pose[:3, :3].T)[:, hit]
    ours = reference(scene, rays).flatten().numpy()
    return ours, peer_visibility(scene, peer, w_world, points, n, hit), hit


PEERS = {"libigl-embree": LibiglPeer, "trimesh-triangle": TrianglePeer}
# trimesh's intersector is slow (numpy, rtree): two scenes and 16 rays for it, every built-in scene for libigl
CASES = [("libigl-embree", s, RAYS) for s in SCENES] + [("trimesh-triangle", s, 16) for s in ("stairs", "thin")]


@pytest.mark.parametrize("peer_name, name, rays", CASES)
def test_matched_rays_agree_far_below_the_noise(peer_name, name, rays):
    scene = load_scene(name)
    peer = PEERS[peer_name](scene.mesh)
    ours, theirs, hit = matched(scene, peer, rays)
    _, _, fresh_n, fresh_hit = primary(scene, peer)
    assert (hit == fresh_hit).all() and hit.mean() > 0.9
    assert np.array_equal(ours[~hit], theirs[~hit]) and (ours[~hit] == 1).all()  # background: 1 in both
    diff = np.abs(ours - theirs)[hit]
    noise = 0.5 / np.sqrt(rays)  # the largest standard error of one pixel's estimate
    assert diff.mean() < 0.05 * noise
    assert (diff == 0).mean() > 0.98  # identical on nearly every pixel: the same rays hit the same things


@functools.lru_cache(maxsize=None)
def independent(name: str):
    """(ours - peer's, bound on the variance of that difference) per hit pixel, independent rays."""
    scene = load_scene(name)
    peer = LibiglPeer(scene.mesh)
    points, n, _, hit = primary(scene, peer)
    w = independent_directions(n[hit], RAYS, np.random.default_rng(7))  # (rays, M, 3) world
    theirs = peer_visibility(scene, peer, w, points, n, hit)[hit]
    ours = reference(scene).flatten().numpy()[hit]
    p = np.clip((ours + theirs) / 2, 1.0 / RAYS, 1 - 1.0 / RAYS)
    assert (ours < 0.9).mean() > 0.05  # the scene is occluded, so the check has teeth
    return ours - theirs, 2 * p * (1 - p) / RAYS  # two independent binomial estimates (a bound)


@pytest.mark.parametrize("name", SCENES)
def test_independent_rays_agree_to_the_noise_of_the_ray_count(name):
    d, var = independent(name)
    assert abs(d.mean()) < 3 * np.sqrt(var.sum()) / len(d)  # no bias
    assert (d ** 2).mean() < 1.5 * var.mean()  # the spread is the rays' noise, no more


def test_independent_rays_agree_on_all_scenes_together():
    """Pooled, the bias bound is sqrt(7) times tighter: tight enough to see a ray length 5 % off."""
    pairs = [independent(name) for name in SCENES]
    d, var = np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])
    assert abs(d.mean()) < 3 * np.sqrt(var.sum()) / len(d)
