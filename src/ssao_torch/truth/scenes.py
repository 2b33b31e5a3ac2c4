"""Procedural scenes (built-in and held-out), mesh loading, camera placement and depth rendering.

Spaces (the camera ones are those of docs/CONVENTIONS.md and :mod:`ssao_torch.camera`):

* world space of the built-in scenes: z up, floors at ``z = 0``, units of about a metre;
* view space: OpenCV camera, x right, y down, z forward;
* ``pose``: the ``(4, 4)`` camera-to-world matrix, ``X_world = R X_view + t``;
  ``pose=None`` means the mesh is already in view space.

Two sets of procedural scenes, built alike (radius 0.5, z up, OpenCV cameras from :func:`look_at`):

* :data:`SCENES`, the built-in scenes: the tuning set. Defaults of the methods were chosen,
  and :mod:`ssao_torch.evaluation.fit` fits, on these (``fit``'s own "held-out" scenes are a split of them).
* :data:`HELD_OUT`, the held-out scenes: other shapes of the same kinds (contacts, thin legs,
  overhangs, cavities, a height-field terrain, random clutter). They are for scoring only
  (``ssao-torch eval --scenes held-out``) and must never be used to choose or fit a default;
  otherwise they stop measuring how the methods do on scenes they were not tuned on.

Rendering casts one ray per pixel centre, ``d = K^-1 [u, v, 1]`` (so ``d_z = 1`` and the hit
parameter *is* the linear depth along the optical axis, not the ray length), with Embree
(I. Wald et al., "Embree: a kernel framework for efficient CPU ray tracing", 2014) through
``embreex`` when it is installed, else with trimesh's pure numpy ray/triangle intersector.

Example:
    >>> scene = load_scene("contact")
    >>> depth, K, normals = scene_views(scene, 24, 32)
    >>> tuple(depth.shape), tuple(normals.shape), bool((depth > 0).float().mean() > 0.9)
    ((1, 1, 24, 32), (1, 3, 24, 32), True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import trimesh
from torch import Tensor

from ..camera import intrinsics_from_fov

__all__ = [
    "height_field_solid",
    "open_box",
    "SCENES",
    "HELD_OUT",
    "Scene",
    "load_scene",
    "load_mesh",
    "look_at",
    "RayCaster",
    "camera_rays",
    "primary_hits",
    "render_depth",
    "render_normals",
    "scene_views",
    "smooth_normals",
    "vertex_normals",
    "NORMAL_MODES",
    # building blocks of the scenes, shared with the training-scene generator
    "box_mesh",
    "placed_on",
    "rotated",
    "floor_slab",
    "merge_parts",
    "revolved",
    "arc_points",
]

#: rays per call of the ray engine (bounds the memory of one query to some 100 MB)
CHUNK_RAYS = 1 << 20


# --------------------------------------------------------------------------- rays


class RayCaster:
    """Ray queries against one triangle mesh.

    Args:
        mesh: a ``trimesh.Trimesh`` in the space of the rays.
        backend: ``"embree"`` (embreex, float32 BVH; vertices are shifted to their bounding
            box centre first so that float32 keeps its precision far from the origin),
            ``"triangle"`` (trimesh's ``ray_triangle.RayMeshIntersector``: exact float64,
            slow, independent of Embree; for tests) or ``"auto"`` (embree if installed).

    Directions need not be unit: hit parameters ``t`` are in units of the direction's
    length (``hit = origin + t * direction``).
    """

    BACKENDS = ("auto", "embree", "triangle")

    def __init__(self, mesh: trimesh.Trimesh, backend: str = "auto") -> None:
        if backend not in self.BACKENDS:
            raise ValueError(f"backend must be one of {self.BACKENDS}, got {backend!r}")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"mesh must be a trimesh.Trimesh with at least one face, got {mesh!r}")
        self.mesh = mesh
        if backend == "auto":
            try:
                import embreex  # noqa: F401

                backend = "embree"
            except ImportError:
                backend = "triangle"
        self.backend = backend
        if backend == "embree":
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._shift = mesh.bounds.mean(axis=0)  # (3,)
            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(
                scene=self._scene,
                vertices=np.asarray(mesh.vertices - self._shift, dtype=np.float32),
                indices=np.asarray(mesh.faces, dtype=np.int32),
            )
        else:
            self._intersector = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def _embree(self, origins: np.ndarray, directions: np.ndarray, **query) -> np.ndarray | dict:
        """One Embree query in the BVH's shifted float32 coordinates."""
        return self._scene.run(np.asarray(origins - self._shift, dtype=np.float32),
                               np.asarray(directions, dtype=np.float32), **query)

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest hit of each ray.

        Args:
            origins, directions: ``(N, 3)`` float arrays.

        Returns:
            ``t`` ``(N,)`` float64 (``inf`` on a miss) and ``face`` ``(N,)`` int64 (``-1``).
        """
        t = np.full(len(origins), np.inf)
        face = np.full(len(origins), -1, dtype=np.int64)
        for sl in _chunks(len(origins)):
            if self.backend == "embree":
                out = self._embree(origins[sl], directions[sl], output=1)
                hit = out["primID"] >= 0
                t[sl][hit] = out["tfar"][hit]
                face[sl][hit] = out["primID"][hit]
            else:
                length = np.linalg.norm(directions[sl], axis=1)
                loc, ray, tri = self._intersector.intersects_location(
                    origins[sl], directions[sl] / length[:, None], multiple_hits=False
                )
                t[sl][ray] = np.linalg.norm(loc - origins[sl][ray], axis=1) / length[ray]
                face[sl][ray] = tri
        return t, face

    def occluded(self, origins: np.ndarray, directions: np.ndarray, max_distance: float) -> np.ndarray:
        """Whether each ray hits anything within ``max_distance`` (Embree's shadow-ray query).

        Args:
            origins, directions: ``(N, 3)``; max_distance: in units of the direction's length.

        Returns:
            ``(N,)`` bool.
        """
        out = np.zeros(len(origins), dtype=bool)
        for sl in _chunks(len(origins)):
            if self.backend == "embree":
                tfar = np.full(sl.stop - sl.start, max_distance, dtype=np.float32)
                out[sl] = self._embree(origins[sl], directions[sl], dists=tfar, query="OCCLUDED") != -1
            else:
                out[sl] = self.first_hit(origins[sl], directions[sl])[0] <= max_distance
        return out


def _chunks(n: int):
    """Slices of at most :data:`CHUNK_RAYS` covering ``range(n)``."""
    for lo in range(0, n, CHUNK_RAYS):
        yield slice(lo, min(n, lo + CHUNK_RAYS))


def _as_matrix(name: str, x, shape: tuple[int, int]) -> np.ndarray:
    """A float64 numpy matrix of ``shape`` from a tensor or array, or a ValueError naming ``name``."""
    arr = x.detach().cpu().double().numpy() if isinstance(x, Tensor) else np.asarray(x, dtype=np.float64)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a finite {shape} matrix, got shape {arr.shape}")
    return arr


def camera_rays(K, height: int, width: int, pose=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-space rays through every pixel centre, scaled so that their view-space z is 1.

    Args:
        K: ``(3, 3)`` intrinsics in pixels (tensor or array); height, width: pixels.
        pose: ``(4, 4)`` camera-to-world, or None (identity: view space).

    Returns:
        ``origins`` ``(H*W, 3)``, ``directions`` ``(H*W, 3)`` in world space (row-major
        pixels, ``v * W + u``), and ``R`` ``(3, 3)`` the camera-to-world rotation.
    """
    if int(height) < 1 or int(width) < 1:
        raise ValueError(f"height and width must be >= 1, got {height} x {width}")
    K = _as_matrix("K", K, (3, 3))
    pose = np.eye(4) if pose is None else _as_matrix("pose", pose, (4, 4))
    v, u = np.mgrid[0:height, 0:width]
    pix = np.stack((u.ravel(), v.ravel(), np.ones(height * width)), axis=0).astype(np.float64)  # (3, N)
    d_view = np.linalg.solve(K, pix)  # (3, N)
    d_view = d_view / d_view[2:3]  # z = 1 exactly (K's last row is [0, 0, 1])
    R = pose[:3, :3]
    directions = (R @ d_view).T  # (N, 3)
    origins = np.broadcast_to(pose[:3, 3], directions.shape).copy()
    return origins, directions, R


def primary_hits(mesh: trimesh.Trimesh, K, height: int, width: int, pose, caster: RayCaster | None):
    """Depth, hit faces and view-space camera-facing face normals of every pixel (numpy)."""
    caster = RayCaster(mesh) if caster is None else caster
    origins, directions, R = camera_rays(K, height, width, pose)
    t, face = caster.first_hit(origins, directions)
    hit = face >= 0
    depth = np.where(hit, t, 0.0)  # (N,): the ray's z is 1, so t is the view-space z
    n_view = np.zeros((len(t), 3))
    n_view[hit] = caster.mesh.face_normals[face[hit]] @ R  # R^T n for each row
    d_view = directions @ R  # (N, 3) view-space directions
    flip = (n_view * d_view).sum(axis=1) > 0
    n_view[flip] *= -1.0
    return depth, face, n_view, origins, directions, R


#: the kinds of surface normal a render or a reference can use (``normals=``)
NORMAL_MODES = ("face", "smooth")


def check_normal_mode(normals) -> str:
    """``normals`` if it is one of :data:`NORMAL_MODES`, else a ValueError naming it."""
    if not isinstance(normals, str) or normals not in NORMAL_MODES:
        raise ValueError(f"normals must be one of {NORMAL_MODES}, got {normals!r}")
    return normals


def vertex_normals(mesh: trimesh.Trimesh) -> np.ndarray:
    """The mesh's own vertex normals, or its face normals averaged at each vertex by angle.

    A mesh loaded with normals (an OBJ's ``vn``, a PLY's ``nx ny nz``) or built with
    ``vertex_normals=`` keeps them. Otherwise each vertex gets the sum of the normals of the
    faces around it, each weighted by the face's angle at that vertex (G. Thuermer, C. A.
    Wuethrich, "Computing vertex normals from polygonal facets", 1998; trimesh's own rule,
    computed here without its scipy dependency).

    Returns:
        ``(V, 3)`` float64 unit normals (0 for a vertex of no face or of cancelling faces).
    """
    if "vertex_normals" in mesh._cache:  # supplied with the mesh; trimesh keeps them only there
        return np.asarray(mesh.vertex_normals, dtype=np.float64)
    tri = mesh.triangles  # (F, 3, 3)
    summed = np.zeros((len(mesh.vertices), 3))
    for k in range(3):
        e1, e2 = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]  # (F, 3) edges from corner k
        cos = (e1 * e2).sum(axis=1) / np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))  # (F,) the corner's angle in radians
        np.add.at(summed, mesh.faces[:, k], mesh.face_normals * angle[:, None])
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    return np.divide(summed, length, out=np.zeros_like(summed), where=length > 1e-12)


def smooth_normals(mesh: trimesh.Trimesh, face: np.ndarray, points: np.ndarray, n_face: np.ndarray,
                   R: np.ndarray) -> np.ndarray:
    """Shading normals: the mesh's vertex normals interpolated barycentrically at each hit.

    This is what a renderer's smooth shading traces about (Phong, "Illumination for computer
    generated pictures", 1975, interpolates normals the same way). The vertex normals are
    :func:`vertex_normals` (a file's own normals when it has them, else the face normals
    averaged at each vertex); a vertex shared by the faces of a sharp edge (trimesh's
    8-vertex boxes) gets a normal bent between them, as a smooth-shaded renderer draws it.

    Args:
        mesh: the scene; face: ``(N,)`` hit faces (``-1`` = no hit); points: ``(N, 3)`` hit
            points in the mesh's space; n_face: ``(N, 3)`` view-space face normals facing the
            camera (from :func:`primary_hits`); R: ``(3, 3)`` camera-to-world rotation.

    Returns:
        ``(N, 3)`` float64 unit view-space normals on the camera's side of the hit face
        (flipped with it), 0 where there is no hit; the face normal where the interpolated
        one vanishes (opposite vertex normals).
    """
    out = np.zeros_like(n_face)
    hit = face >= 0
    f = face[hit]
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[f], points[hit])  # (M, 3)
    bary = np.clip(bary, 0.0, None)  # float rounding just outside the triangle
    bary /= bary.sum(axis=1, keepdims=True)
    shading = np.einsum("mk,mkj->mj", bary, vertex_normals(mesh)[mesh.faces[f]]) @ R  # (M, 3) view
    facing = np.sign((n_face[hit] * (mesh.face_normals[f] @ R)).sum(axis=1))  # -1 where the face was flipped
    shading *= facing[:, None]
    length = np.linalg.norm(shading, axis=1)
    ok = length > 1e-9
    shading[ok] /= length[ok, None]
    shading[~ok] = n_face[hit][~ok]
    out[hit] = shading
    return out


def _view_normals(mesh: trimesh.Trimesh, K, height: int, width: int, pose, normals: str):
    """Depth ``(N,)`` and view-space normals ``(N, 3)`` of the kind ``normals`` (numpy)."""
    normals = check_normal_mode(normals)
    depth, face, n_view, origins, directions, R = primary_hits(mesh, K, height, width, pose, None)
    if normals == "smooth":
        n_view = smooth_normals(mesh, face, origins + depth[:, None] * directions, n_view, R)
    return depth, n_view


def render_depth(mesh: trimesh.Trimesh, K, height: int, width: int, pose=None) -> Tensor:
    """Linear view-space depth of a mesh, one ray per pixel centre.

    Args:
        mesh: the scene in world space (or view space when ``pose`` is None).
        K: ``(3, 3)`` intrinsics in pixels; height, width: image size.
        pose: ``(4, 4)`` camera-to-world (OpenCV camera axes), or None.

    Returns:
        ``(1, 1, H, W)`` float32 z along the optical axis; 0 where no surface is hit.

    Example:
        >>> plane = trimesh.Trimesh([[-9, -9, 2], [9, -9, 2], [9, 9, 2], [-9, 9, 2]], [[0, 1, 2], [0, 2, 3]])
        >>> float(render_depth(plane, intrinsics_from_fov(90.0, 8, 8), 8, 8).max())
        2.0
    """
    depth = primary_hits(mesh, K, height, width, pose, None)[0]
    return torch.from_numpy(depth.reshape(1, 1, height, width).astype(np.float32))


def render_normals(mesh: trimesh.Trimesh, K, height: int, width: int, pose=None, normals: str = "face") -> Tensor:
    """Unit view-space normals of each pixel's first hit, on the camera's side of the surface.

    Args:
        mesh, K, height, width, pose: as :func:`render_depth`.
        normals: ``"face"`` (the hit triangle's geometric normal) or ``"smooth"`` (the mesh's
            vertex normals interpolated at the hit point, :func:`smooth_normals`).

    Returns:
        ``(1, 3, H, W)`` float32; 0 on background. Face normals satisfy ``n . d < 0`` for the
        pixel's ray ``d``; a smooth normal lies on the same side of its face as the face
        normal, and near a silhouette it may still turn slightly away from the camera.
    """
    n_view = _view_normals(mesh, K, height, width, pose, normals)[1]
    return torch.from_numpy(n_view.T.reshape(1, 3, height, width).astype(np.float32))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose of an OpenCV camera at ``eye`` looking at ``target``.

    ``up`` is the world direction that appears upwards in the image (the camera's ``-y``);
    the default ``+z`` is the up axis of the built-in scenes (and of trimesh's primitives).

    Returns:
        ``(4, 4)`` float64: columns x (right), y (down), z (forward) and the eye.

    Example:
        >>> look_at((0, -5, 0), (0, 0, 0))[:3, :3].round(6).tolist()
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    forward = target - eye
    if np.linalg.norm(forward) == 0:
        raise ValueError(f"target must differ from eye, got eye = target = {eye.tolist()}")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"up {up.tolist()} must not be parallel to the view direction {forward.tolist()}")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)  # x = y cross z for a right-handed x, y, z
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Any mesh file trimesh reads (OBJ, PLY, STL, GLB, OFF, ...), scenes merged into one mesh.

    Raises:
        ValueError: missing file, unreadable format, or no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path must be an existing mesh file, got {str(path)!r}")
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as error:  # trimesh raises many types for unreadable files
        raise ValueError(f"could not read a mesh from {str(path)!r}: {error}") from error
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{str(path)!r} holds no triangles (got {type(loaded).__name__})")
    return loaded


# --------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class Scene:
    """A built-in or held-out scene: a mesh, a camera and the AO radius the harness scores it at.

    Attributes:
        name: one of :data:`SCENES` or :data:`HELD_OUT`.
        mesh: closed, consistently wound ``trimesh.Trimesh`` in world space (z up).
        pose: ``(4, 4)`` camera-to-world (OpenCV camera axes).
        fov_degrees: horizontal field of view in degrees.
        radius: AO radius in scene units (0.5 for these scenes of a few units).
        description: what the scene stresses.
    """

    name: str
    mesh: trimesh.Trimesh
    pose: np.ndarray
    fov_degrees: float
    radius: float
    description: str

    def intrinsics(self, height: int, width: int) -> Tensor:
        """``(3, 3)`` float32 K of this scene's camera at ``height`` x ``width``."""
        return intrinsics_from_fov(self.fov_degrees, height, width)


def box_mesh(extents, centre, angle_degrees: float = 0.0) -> trimesh.Trimesh:
    """A box of ``extents`` at ``centre``, rotated about z by ``angle_degrees``."""
    m = trimesh.creation.box(extents=extents)
    m.apply_transform(trimesh.transformations.rotation_matrix(math.radians(angle_degrees), (0, 0, 1)))
    m.apply_translation(centre)
    return m


def placed_on(mesh: trimesh.Trimesh, x: float, y: float, z: float = 0.0) -> trimesh.Trimesh:
    """``mesh`` moved so that its lowest point rests at height ``z`` above ``(x, y)``."""
    low = mesh.bounds[0]
    centre = mesh.bounds.mean(axis=0)
    mesh.apply_translation((x - centre[0], y - centre[1], z - low[2]))
    return mesh


def rotated(mesh: trimesh.Trimesh, angle_degrees: float, axis) -> trimesh.Trimesh:
    """``mesh`` rotated in place by ``angle_degrees`` about ``axis`` through the origin."""
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.radians(angle_degrees), axis))
    return mesh


def floor_slab(x0: float, x1: float, y0: float, y1: float) -> trimesh.Trimesh:
    """A 0.2-thick slab whose top face is the floor ``z = 0``."""
    return box_mesh((x1 - x0, y1 - y0, 0.2), ((x0 + x1) / 2, (y0 + y1) / 2, -0.1))


def merge_parts(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    mesh = trimesh.util.concatenate(parts)
    mesh.fix_normals(multibody=True)  # consistent outward winding per closed part
    return mesh


def _contact() -> tuple[list, np.ndarray, float]:
    parts = [
        floor_slab(-4, 4, -5, 3),
        box_mesh((8, 0.3, 3), (0, 1.6, 1.5)),  # back wall
        placed_on(trimesh.creation.torus(0.45, 0.15), -1.0, 0.4),
        placed_on(box_mesh((0.7, 0.7, 0.7), (0, 0, 0), 25.0), 0.55, 0.7),
        placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.4), -0.15, -0.35),
        placed_on(rotated(trimesh.creation.cylinder(radius=0.2, height=1.2, sections=48), 90, (1, 0, 0)), 1.45, -0.5),
        placed_on(box_mesh((0.9, 0.5, 0.25), (0, 0, 0), -10.0), -0.55, 1.15),  # a low box against the wall
    ]
    return parts, look_at((0.3, -3.6, 2.3), (0.1, 0.35, 0.25)), 55.0


def _stairs() -> tuple[list, np.ndarray, float]:
    parts = [floor_slab(-4, 4, -4, 4), box_mesh((0.4, 6.0, 3.0), (-1.45, 0.5, 1.5))]  # floor, side wall
    for i in range(7):  # treads 0.35 deep, risers 0.2 high
        parts.append(box_mesh((2.5, 0.35 * (7 - i), 0.2), (0.0, 0.35 * i + 0.35 * (7 - i) / 2, 0.1 + 0.2 * i)))
    parts.append(box_mesh((2.5, 0.3, 1.0), (0.0, 2.6, 1.9)))  # wall above the top step
    parts.append(placed_on(box_mesh((0.45, 0.45, 0.45), (0, 0, 0), 15.0), 0.7, -0.5))  # a crate at the foot
    return parts, look_at((2.6, -2.6, 2.2), (0.0, 0.9, 0.5)), 60.0


def _corner() -> tuple[list, np.ndarray, float]:
    parts = [
        floor_slab(-2, 4, -4, 2),
        box_mesh((0.3, 6.0, 3.0), (-1.85, -1.0, 1.5)),  # left wall, inner face x = -1.7
        box_mesh((6.0, 0.3, 3.0), (1.0, 1.85, 1.5)),  # back wall, inner face y = 1.7
        placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.45), -1.25, 1.25),  # in the corner
        placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.3), -0.3, 1.4),  # against the back wall
        placed_on(trimesh.creation.icosphere(subdivisions=2, radius=0.2), -1.5, 0.2),  # against the left wall
        placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.35), 0.2, 0.4),  # free on the floor
        placed_on(box_mesh((0.5, 0.5, 1.2), (0, 0, 0)), 1.45, 1.45),  # a pillar against the back wall
    ]
    return parts, look_at((1.9, -2.2, 2.0), (-0.6, 0.9, 0.4)), 60.0


def _thin() -> tuple[list, np.ndarray, float]:
    parts = [floor_slab(-4, 4, -4, 3), box_mesh((8, 0.3, 3), (0, 1.65, 1.5))]
    for i in range(7):  # a row of thin poles in front of the wall
        parts.append(placed_on(trimesh.creation.cylinder(radius=0.035, height=1.4, sections=16), -1.5 + 0.3 * i, 0.6))
    for i in range(4):  # thin plates on edge, closely spaced
        parts.append(placed_on(box_mesh((0.6, 0.02, 0.5), (0, 0, 0)), 0.9, -0.3 + 0.12 * i))
    parts.append(placed_on(box_mesh((1.2, 0.8, 0.03), (0, 0, 0)), -0.9, -0.6, 0.06))  # a thin plate just above the floor
    for x, y in ((-1.45, -0.95), (-0.35, -0.95), (-1.45, -0.25), (-0.35, -0.25)):
        parts.append(placed_on(box_mesh((0.04, 0.04, 0.06), (0, 0, 0)), x, y))  # its four tiny feet
    parts.append(placed_on(box_mesh((0.03, 1.2, 0.9), (0, 0, 0)), 1.7, 0.9))  # a thin fin against the wall
    return parts, look_at((0.2, -3.0, 1.9), (0.0, 0.3, 0.35)), 60.0


def _overhang() -> tuple[list, np.ndarray, float]:
    parts = [floor_slab(-4, 4, -4, 3), box_mesh((8, 0.3, 3), (0, 1.65, 1.5))]
    parts.append(box_mesh((1.6, 1.0, 0.08), (-0.6, 0.3, 0.74)))  # a table top at 0.7 to 0.78
    for dx in (-0.72, 0.72):
        for dy in (-0.42, 0.42):
            parts.append(box_mesh((0.06, 0.06, 0.7), (-0.6 + dx, 0.3 + dy, 0.35)))
    parts.append(placed_on(box_mesh((0.5, 0.5, 0.35), (0, 0, 0), 10.0), -0.5, 0.35))  # a box under the table
    parts.append(box_mesh((1.4, 0.45, 0.05), (1.2, 1.27, 1.1)))  # a shelf from the wall
    parts.append(box_mesh((1.4, 0.45, 0.05), (1.2, 1.27, 0.55)))  # and one below it
    for dx in (-0.3, 0.3):  # a gate: two posts and a lintel, open below
        parts.append(box_mesh((0.12, 0.3, 0.45), (1.3 + dx, -0.4, 0.225)))
    parts.append(box_mesh((0.72, 0.3, 0.1), (1.3, -0.4, 0.5)))
    return parts, look_at((0.6, -2.9, 1.8), (0.2, 0.4, 0.5)), 60.0


def _grazing() -> tuple[list, np.ndarray, float]:
    parts = [floor_slab(-1.5, 1.5, -2, 24), box_mesh((3.0, 0.3, 3.0), (0, 24.0, 1.5))]  # floor, end wall
    for side in (-1, 1):
        parts.append(box_mesh((0.3, 26.0, 1.2), (side * 1.35, 11.0, 0.6)))  # corridor walls
    parts.append(box_mesh((3.0, 26.0, 0.2), (0.0, 11.0, 1.3)))  # a low ceiling: a tunnel
    for i in range(12):  # low ridges across the floor, every 1.6 units
        parts.append(box_mesh((2.4, 0.12, 0.08), (0.0, 0.8 + 1.6 * i, 0.04)))
    return parts, look_at((0.0, -1.5, 0.45), (0.0, 10.0, 0.1)), 60.0


def _depth_range() -> tuple[list, np.ndarray, float]:
    parts = [floor_slab(-6, 6, -2, 42), box_mesh((12, 0.5, 16), (0, 41.25, 8))]  # floor, far wall at y = 41
    for side in (-1, 1):
        parts.append(box_mesh((0.5, 44.0, 6.0), (side * 5.25, 20.0, 3.0)))  # side walls of a long hall
    parts.append(placed_on(box_mesh((0.5, 0.5, 0.5), (0, 0, 0), 30.0), 0.2, 0.1))  # a crate at 1.5 units
    parts.append(placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.25), -0.45, 0.45))
    for i, y in enumerate((3.0, 6.0, 10.0, 15.0, 21.0, 28.0, 36.0)):  # rows of crates, growing with distance
        size = 0.4 + 0.04 * y
        for j in range(-3, 4):
            x = j * (size + 0.3) + 0.3 * math.sin(3 * i)
            if abs(x) + size / 2 < 4.9:
                height = size * (1.0 + (i + j) % 3)  # stacks of one to three
                parts.append(placed_on(box_mesh((size, size, height), (0, 0, 0), 7.0 * (i - j)), x, y))
        parts.append(placed_on(box_mesh((0.6, 0.6, 5.0), (0, 0, 0)), -4.7, y + 1.5))  # pillars against the walls
        parts.append(placed_on(box_mesh((0.6, 0.6, 5.0), (0, 0, 0)), 4.7, y + 1.5))
    return parts, look_at((0.0, -1.2, 1.3), (0.0, 8.0, 0.6)), 60.0


_BUILDERS: dict[str, tuple[Callable, str]] = {
    "contact": (_contact, "a torus, box, sphere and lying cylinder on a floor before a wall: contact shadows"),
    "stairs": (_stairs, "a staircase against a side wall: repeated concave creases and convex edges"),
    "corner": (_corner, "a room corner with spheres touching the walls and the floor: creases and corners"),
    "thin": (_thin, "thin poles, plates on edge and a thin plate just above the floor: thin geometry"),
    "overhang": (_overhang, "a table, shelves and an arch: overhangs, hidden contacts, depth discontinuities"),
    "grazing": (_grazing, "a long low tunnel with ridges across its floor seen at a shallow angle: grazing surfaces"),
    "depth_range": (_depth_range, "crates and pillars in a long hall, 1.5 to 41 units away: a large depth range"),
}

#: the names of the built-in scenes
SCENES: tuple[str, ...] = tuple(_BUILDERS)


# --------------------------------------------------------------------------- held-out scenes


def revolved(profile) -> trimesh.Trimesh:
    """A closed solid of revolution about z from a ``(N, 2)`` (radius, height) profile that
    starts and ends on the axis."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=64)


def arc_points(radius: float, centre_z: float, degrees: tuple[float, float], count: int = 12) -> np.ndarray:
    """``(count, 2)`` (r, z) points of a circle about ``(0, centre_z)``, angles from straight down."""
    a = np.radians(np.linspace(*degrees, count))
    return np.stack((radius * np.sin(a), centre_z - radius * np.cos(a)), axis=1)


def height_field_solid(x: np.ndarray, y: np.ndarray, z: np.ndarray, bottom: float) -> trimesh.Trimesh:
    """A closed solid whose top is the grid ``z[i, j]`` over ``(x[j], y[i])`` and whose sides and
    base drop to ``z = bottom`` (scene units); ``x`` ``(nx,)``, ``y`` ``(ny,)``, ``z`` ``(ny, nx)``."""
    ny, nx = z.shape
    gx, gy = np.meshgrid(x, y)  # (ny, nx)
    top = np.stack((gx, gy, z), axis=-1).reshape(-1, 3)
    base = np.stack((gx, gy, np.full_like(z, bottom)), axis=-1).reshape(-1, 3)
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]  # (ny-1, nx-1) quad corners
    quads = np.stack((a, b, c, d), axis=-1).reshape(-1, 4)
    faces = [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]  # top
    n = ny * nx
    faces += [quads[:, [0, 2, 1]] + n, quads[:, [0, 3, 2]] + n]  # base, reversed
    ring = np.concatenate((idx[0, :-1], idx[:-1, -1], idx[-1, ::-1][:-1], idx[::-1, 0][:-1]))  # boundary loop
    nxt = np.roll(ring, -1)
    faces += [np.stack((ring, nxt + n, nxt), axis=1), np.stack((ring, ring + n, nxt + n), axis=1)]  # sides
    return trimesh.Trimesh(np.concatenate((top, base)), np.concatenate(faces), process=True)


def open_box(extents, wall: float, centre_xy) -> trimesh.Trimesh:
    """An open-topped box (a pit) of outer ``extents`` with walls ``wall`` thick, standing on z = 0."""
    ex, ey, ez = extents
    x, y = centre_xy
    parts = [box_mesh((ex, ey, wall), (x, y, wall / 2))]
    for s in (-1, 1):
        parts.append(box_mesh((wall, ey, ez), (x + s * (ex - wall) / 2, y, ez / 2)))
        parts.append(box_mesh((ex - 2 * wall, wall, ez), (x, y + s * (ey - wall) / 2, ez / 2)))
    return trimesh.util.concatenate(parts)


def _tabletop() -> tuple[list, np.ndarray, float]:
    parts = [
        floor_slab(-4, 4, -4, 4),
        placed_on(trimesh.creation.torus(0.5, 0.17), -0.9, 0.4),  # lying flat
        placed_on(rotated(trimesh.creation.torus(0.35, 0.1), 90, (1, 0, 0)), 1.35, -0.45),  # standing on edge
        placed_on(box_mesh((0.65, 0.65, 0.65), (0, 0, 0), 20.0), 0.55, 0.55),
        placed_on(box_mesh((0.4, 0.4, 0.4), (0, 0, 0), -15.0), 0.6, 0.55, 0.65),  # stacked on the cube
        placed_on(box_mesh((0.3, 0.3, 0.3), (0, 0, 0), 40.0), 0.05, 0.1),  # in the gap between torus and cube
        placed_on(trimesh.creation.cone(radius=0.3, height=0.6, sections=48), -0.3, -0.75),
        placed_on(trimesh.creation.cylinder(radius=0.45, height=0.03, sections=48), 0.6, -0.9),  # a thin disc
    ]
    return parts, look_at((0.9, -2.3, 3.3), (0.1, 0.05, 0.2)), 55.0


def _lounge() -> tuple[list, np.ndarray, float]:
    parts = [
        floor_slab(-3, 4, -4, 2.2),
        box_mesh((7, 0.3, 3), (0.5, 2.15, 1.5)),  # back wall, inner face y = 2
        box_mesh((0.3, 6.5, 3), (2.65, -0.95, 1.5)),  # right wall, inner face x = 2.5
        box_mesh((1.6, 1.1, 0.012), (-0.3, 0.3, 0.006)),  # a rug: a 12 mm step on the floor
        box_mesh((1.0, 0.6, 0.05), (-0.3, 0.4, 0.425)),  # a low table top at 0.40 to 0.45
    ]
    parts += [box_mesh((0.05, 0.05, 0.4), (-0.3 + dx, 0.4 + dy, 0.2)) for dx in (-0.45, 0.45) for dy in (-0.25, 0.25)]
    parts.append(placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.15), -0.4, 0.45))  # a ball under it
    cx, cy = 1.25, 0.1  # a chair: seat, legs and a back, turned a little
    chair = [box_mesh((0.45, 0.45, 0.05), (0, 0, 0.45))]
    chair += [box_mesh((0.04, 0.04, 0.425), (dx, dy, 0.2125)) for dx in (-0.2, 0.2) for dy in (-0.2, 0.2)]
    chair.append(box_mesh((0.45, 0.04, 0.5), (0, 0.205, 0.725)))
    for part in chair:
        part.apply_transform(trimesh.transformations.rotation_matrix(math.radians(-25), (0, 0, 1)))
        part.apply_translation((cx, cy, 0))
    parts += chair
    parts.append(box_mesh((1.3, 0.3, 0.04), (0.2, 1.85, 1.0)))  # a shelf on the back wall
    parts.append(placed_on(box_mesh((0.25, 0.2, 0.3), (0, 0, 0)), -0.2, 1.88, 1.02))  # boxes on the shelf
    parts.append(placed_on(box_mesh((0.18, 0.18, 0.18), (0, 0, 0), 20.0), 0.5, 1.85, 1.02))
    parts.append(placed_on(box_mesh((0.5, 0.4, 0.9), (0, 0, 0)), 2.2, 1.75))  # a cabinet in the corner
    return parts, look_at((-1.3, -2.6, 1.8), (0.5, 0.8, 0.5)), 60.0


def _terrain_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground height of the ``terrain`` scene at world ``(x, y)`` (arrays of one shape)."""
    z = 0.12 * np.sin(2.1 * x + 0.7) * np.cos(1.7 * y)  # rolling ground
    for mx, my, h, w in ((-1.2, 1.0, 0.7, 0.4), (1.5, 2.0, 0.9, 0.5), (0.3, -0.9, -0.3, 0.3), (-2.2, 3.2, 1.4, 0.8)):
        z = z + h * np.exp(-((x - mx) ** 2 + (y - my) ** 2) / (2 * w * w))  # mounds and a pit
    r = np.hypot(x - 0.4, y - 0.9)
    z = z + 0.35 * np.exp(-((r - 0.45) ** 2) / (2 * 0.1 ** 2))  # the ring wall of a crater
    z = z + 0.15 * np.sign(np.sin(3.0 * (x + y))) * np.clip(y + 2.5, 0, 1.2) * (np.abs(x + 2.4) < 1.0)  # terraces
    z = z + 0.7 * np.clip(y - 3.5, 0.0, None) ** 1.5  # rising to a slope at the back
    return z + 0.2 * np.clip(1.0 - np.abs(x - 0.8 * y - 1.9) / 0.1, 0.0, None)  # a sharp ridge


def _terrain() -> tuple[list, np.ndarray, float]:
    x, y = np.linspace(-4.5, 4.5, 109), np.linspace(-3.5, 7.5, 133)  # 0.083-unit cells
    parts = [height_field_solid(x, y, _terrain_height(*np.meshgrid(x, y)), bottom=-0.5)]
    for bx, by, r in ((-0.3, 0.1, 0.28), (1.3, -0.4, 0.2), (0.9, 0.6, 0.12)):  # boulders half sunk
        ground = float(_terrain_height(np.array(bx), np.array(by)))
        parts.append(placed_on(trimesh.creation.icosphere(subdivisions=2, radius=r), bx, by, ground - 0.5 * r))
    return parts, look_at((0.3, -3.0, 2.1), (0.0, 1.3, 0.0)), 60.0


def _clutter() -> tuple[list, np.ndarray, float]:
    rng = np.random.default_rng(2024)
    parts = [floor_slab(-4, 4, -4, 2.2), box_mesh((8, 0.3, 3), (0, 2.15, 1.5))]
    top = None  # the previous object, to stack on
    for i in range(16):
        if rng.random() < 0.55:
            part = box_mesh(rng.uniform(0.12, 0.55, 3), (0, 0, 0), rng.uniform(0, 90))
        else:
            part = trimesh.creation.cylinder(radius=rng.uniform(0.06, 0.25), height=rng.uniform(0.2, 0.9), sections=32)
            if rng.random() < 0.5:  # lying down, turned about z
                rotated(rotated(part, 90, (1, 0, 0)), rng.uniform(0, 180), (0, 0, 1))
        if top is not None and rng.random() < 0.3:  # stacked on the previous one
            cx, cy = top.bounds.mean(axis=0)[:2]
            placed_on(part, cx + rng.uniform(-0.05, 0.05), cy + rng.uniform(-0.05, 0.05), top.bounds[1, 2])
        else:
            placed_on(part, rng.uniform(-1.7, 1.7), rng.uniform(-1.0, 1.8))
        parts.append(part)
        top = part
    return parts, look_at((0.5, -3.1, 2.1), (0.0, 0.4, 0.3)), 60.0


def _cavity() -> tuple[list, np.ndarray, float]:
    # a bowl 0.08 thick: outer and inner spherical caps about (0, 0.8); a ball rests in it
    bowl = revolved(np.concatenate((arc_points(0.8, 0.8, (0, 70)), arc_points(0.72, 0.8, (70, 0)))))
    cup = revolved([(0, 0), (0.2, 0), (0.2, 0.7), (0.17, 0.7), (0.17, 0.04), (0, 0.04)])  # deep and narrow
    parts = [
        floor_slab(-4, 4, -4, 4),
        placed_on(bowl, -0.7, 0.3),
        placed_on(trimesh.creation.icosphere(subdivisions=3, radius=0.3), -0.7, 0.3, 0.08),  # touching its inside
        placed_on(cup, 0.65, 0.9),
        placed_on(trimesh.creation.icosphere(subdivisions=2, radius=0.1), 0.65, 0.9, 0.04),
        open_box((0.8, 0.8, 0.5), 0.06, (0.8, -0.3)),  # a square pit
    ]
    for s in (-1, 1):  # a gutter: two rails with a cylinder lying between them
        parts.append(box_mesh((1.6, 0.08, 0.25), (-0.3, -1.05 + s * 0.2, 0.125)))
    log = rotated(trimesh.creation.cylinder(radius=0.12, height=1.2, sections=32), 90, (0, 1, 0))
    parts.append(placed_on(log, -0.3, -1.05))
    return parts, look_at((0.3, -2.4, 2.9), (0.0, 0.1, 0.1)), 55.0


_HELD_OUT_BUILDERS: dict[str, tuple[Callable, str]] = {
    "tabletop": (_tabletop, "a lying and a standing torus, stacked cubes, a cone and a thin disc, seen steeply "
                            "from above"),
    "lounge": (_lounge, "a room with a low table over a rug, a chair, a wall shelf and a cabinet: thin legs, "
                        "overhangs, a 12 mm step"),
    "terrain": (_terrain, "a bumpy height-field terrain with mounds, a crater, terraces, a ridge and half-sunk "
                          "boulders: smooth concavities and cliffs"),
    "clutter": (_clutter, "16 random boxes and cylinders, some lying or stacked (fixed seed), before a wall: contacts"),
    "cavity": (_cavity, "a ball in a bowl, a ball in a deep cup, a square pit and a gutter, seen from above: "
                        "concave cavities"),
}

#: the names of the held-out scenes: for scoring only, never for choosing a default
HELD_OUT: tuple[str, ...] = tuple(_HELD_OUT_BUILDERS)

_RADIUS = 0.5  # AO radius of every built-in and held-out scene, scene units (their objects are 0.1 to 2 units)


def load_scene(name: str) -> Scene:
    """A built-in or held-out scene by name (:data:`SCENES`, :data:`HELD_OUT`); procedural, nothing is
    downloaded.

    Raises:
        ValueError: unknown name.
    """
    builders = {**_BUILDERS, **_HELD_OUT_BUILDERS}
    if name not in builders:
        raise ValueError(f"scene must be one of {SCENES + HELD_OUT}, got {name!r}")
    build, description = builders[name]
    parts, pose, fov = build()
    return Scene(name=name, mesh=merge_parts(parts), pose=pose, fov_degrees=fov, radius=_RADIUS,
                 description=description)


def scene_views(scene: Scene, height: int, width: int, normals: str = "face") -> tuple[Tensor, Tensor, Tensor]:
    """Depth, intrinsics and true normals of a scene's camera.

    Args:
        scene: a :class:`Scene`; height, width: image size in pixels.
        normals: ``"face"`` or ``"smooth"``, as in :func:`render_normals`.

    Returns:
        depth ``(1, 1, H, W)`` float32 (0 = background), K ``(3, 3)`` float32 and normals
        ``(1, 3, H, W)`` float32 (unit, view space, facing the camera; 0 on background).
    """
    K = scene.intrinsics(height, width)
    depth, n_view = _view_normals(scene.mesh, K, height, width, scene.pose, normals)
    depth_t = torch.from_numpy(depth.reshape(1, 1, height, width).astype(np.float32))
    normals_t = torch.from_numpy(n_view.T.reshape(1, 3, height, width).astype(np.float32))
    return depth_t, K, normals_t
