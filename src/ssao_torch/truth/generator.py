"""Random training scenes: arrangements of primitives, random cameras and radii, from a seed.

A learned method needs many scenes that are neither the built-in ones (the tuning set) nor
the held-out ones (the scoring set) of :mod:`ssao_torch.truth.scenes`; this module draws them
and never builds either set. Each scene is a floor (0.2 thick, like the built-in ones), with
probability a back wall and a side wall (a room corner), and 4 to 12 parts of these kinds
(:data:`KINDS`), placed in the square ``[-2, 2]^2`` on the floor or stacked on another part:

* ``box``, ``sphere``, ``cylinder`` (standing or lying), ``torus`` (lying or on edge):
  contacts and creases of every curvature;
* ``pole``: a thin cylinder, standing or leaning, and ``clutter``: a heap of small boxes
  and cylinders: geometry thinner than the radius, what the depth buffer shows worst;
* ``slab``: a plate over a gap, on two blocks or four legs (a bridge, a table, a shelf):
  the overhangs and the space under them that the depth buffer hides;
* ``stairs``: repeated concave and convex edges.

The camera looks at a random point among the parts from a random azimuth, distance and
height (so its pitch varies from grazing to steeply down), with a random horizontal field of
view. The whole scene (mesh, camera, radius) is then scaled by a log-uniform factor, so
the same shapes come at many scales in scene units; the AO radius is a log-uniform
fraction of the layout too. A view is kept only when enough of its pixels see a surface,
those surfaces face the camera (the eye is not inside a part) and some of them are
occluded (:func:`view_is_usable`); otherwise the camera, then the arrangement, is drawn
again from the same random stream, so the scene is still a function of the seed.

A second draw, ``draw="wide"`` (:data:`DRAWS`), widens this for training only (the
validation split keeps the ``"base"`` draw, so its scenes never change): a long floor, or
with probability a rolling height field of random mounds and hollows (:func:`_ground`); two
concave kinds more, ``pit`` (an open box), ``room`` (three walls, sometimes half roofed) and
``vessel`` (a bowl or a cup, a solid of revolution, sometimes with a ball in it: curved
cavities, darker inside than any box);
and cameras from grazing (a few centimetres above the ground) to high, from near to far
(:func:`_wide_camera`), so that long floors, large depth ranges and steep slopes are seen.

Everything comes from one ``numpy.random.Generator`` seeded with ``(SALT, seed)`` (the
``"wide"`` draw: ``(SALT, seed, 1)``, another stream): the same
seed gives the same mesh, camera and radius (trimesh's primitives and
:func:`~ssao_torch.truth.scenes.look_at` are deterministic, and so is the usability check
for one build of Embree; a view whose coarse check falls right on a threshold could be
judged otherwise by another build, or by trimesh's own intersector without embreex). A scene's name is
``"generated-<seed>"``, which no built-in or held-out scene can have.

:func:`generated_sample` renders a scene (depth, intrinsics and normals through
:func:`~ssao_torch.truth.scenes.scene_views`, the reference through
:func:`~ssao_torch.truth.reference.ray_traced_ao`) and keeps it in an ``.npz`` file keyed
by the seed, the image size, the rays and the versions of this generator and of the
reference, so that a training set is traced once.

Example:
    >>> scene = random_scene(3)
    >>> scene.name, scene.radius > 0, len(scene.mesh.faces) > 100
    ('generated-3', True, True)
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from torch import Tensor

from .scenes import (RayCaster, Scene, arc_points, box_mesh, floor_slab, height_field_solid, look_at, merge_parts, open_box,
                     placed_on, revolved, rotated, scene_views)

__all__ = ["KINDS", "WIDE_KINDS", "DRAWS", "DRAW_VERSIONS", "Sample", "random_scene", "view_is_usable", "generated_sample"]

#: the version of each draw (:data:`DRAWS`), bumped whenever that draw's scene for a seed changes:
#: the cache keys of a draw's samples (and of the features computed from them) hold it, so that
#: widening the training draw leaves the validation split's files as they are
DRAW_VERSIONS = {"base": 1, "wide": 2}
#: mixed into every seed, so that the generator's streams differ from any other use of a seed
SALT = 0x5CE9E5
#: the kinds of part a scene is made of
KINDS = ("box", "sphere", "cylinder", "torus", "pole", "clutter", "slab", "stairs")
#: the kinds of the ``"wide"`` draw: :data:`KINDS` and three concave ones
WIDE_KINDS = KINDS + ("pit", "room", "vessel")
#: the scene distributions (module docstring): ``"base"`` (training and validation) and ``"wide"`` (training only)
DRAWS = ("base", "wide")
#: parts per scene (inclusive range)
PARTS = (4, 12)
#: a usable view: at least this fraction of pixels see a surface ...
MIN_VALID = 0.5
#: ... at least this fraction of those face the camera (front faces: the eye is outside every part) ...
MIN_FRONT = 0.98
#: ... and their mean visibility is below this (some occlusion), by a coarse trace of the view
MAX_MEAN_VISIBILITY = 0.97
#: the coarse trace that checks a view: image size (rows, columns) and rays per pixel
CHECK_SIZE, CHECK_RAYS = (12, 16), 32
#: camera draws per arrangement, and arrangements per seed, before giving up
CAMERA_TRIES, ARRANGEMENT_TRIES = 40, 20

_LAYOUT = 2.0  # parts lie in [-_LAYOUT, _LAYOUT]^2 (unit scale)
_WALL = 2.6  # the walls' inner faces: y = _WALL (back), x = -_WALL (side)
_FAR = 20.0  # the "wide" draw's floor and height field reach [-_FAR, _FAR]^2


# --------------------------------------------------------------------------- parts


def _spot(rng: np.random.Generator, placed: list) -> tuple[float, float, float]:
    """Where the next part rests: ``(x, y, z)`` on the floor, or on top of a piece placed before."""
    if placed and rng.random() < 0.25:  # stacked
        below = placed[int(rng.integers(len(placed)))]
        cx, cy = below.bounds.mean(axis=0)[:2] + rng.uniform(-0.05, 0.05, 2)
        return float(cx), float(cy), float(below.bounds[1, 2])
    x, y = rng.uniform(-_LAYOUT, _LAYOUT, 2)
    return float(x), float(y), 0.0


def _cylinder(radius: float, height: float, sections: int = 24) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, height=height, sections=sections)


def _part(kind: str, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """One part of ``kind`` about the origin, resting on ``z = 0``, turned about z (unit scale)."""
    if kind == "box":
        pieces = [box_mesh(rng.uniform(0.1, 1.0, 3), (0, 0, 0))]
    elif kind == "sphere":
        pieces = [trimesh.creation.icosphere(subdivisions=int(rng.integers(2, 4)), radius=rng.uniform(0.1, 0.5))]
    elif kind == "cylinder":
        piece = _cylinder(rng.uniform(0.05, 0.35), rng.uniform(0.2, 1.2))
        pieces = [rotated(piece, 90, (1, 0, 0)) if rng.random() < 0.5 else piece]  # lying or standing
    elif kind == "torus":
        major = rng.uniform(0.2, 0.5)
        piece = trimesh.creation.torus(major, major * rng.uniform(0.15, 0.45), major_sections=32, minor_sections=16)
        pieces = [rotated(piece, 90, (1, 0, 0)) if rng.random() < 0.3 else piece]  # on edge or lying
    elif kind == "pole":
        piece = _cylinder(rng.uniform(0.01, 0.05), rng.uniform(0.6, 2.0), sections=12)
        pieces = [rotated(piece, rng.uniform(0, 30), (1, 0, 0))]  # up to 30 degrees off vertical
    elif kind == "clutter":
        pieces = []
        for _ in range(int(rng.integers(4, 11))):
            piece = box_mesh(rng.uniform(0.04, 0.25, 3), (0, 0, 0)) if rng.random() < 0.6 else \
                _cylinder(rng.uniform(0.02, 0.1), rng.uniform(0.05, 0.3), sections=16)
            pieces.append(placed_on(rotated(piece, rng.uniform(0, 180), (0, 0, 1)), *rng.uniform(-0.4, 0.4, 2)))
    elif kind == "slab":
        pieces = _slab(rng)
    elif kind == "stairs":
        pieces = _stairs(rng)
    elif kind == "pit":
        extents = (*rng.uniform(0.3, 1.4, 2), rng.uniform(0.15, 0.8))
        pieces = [open_box(extents, rng.uniform(0.03, 0.12), (0, 0))]
    elif kind == "room":
        pieces = _room(rng)
    elif kind == "vessel":
        pieces = _vessel(rng)
    else:
        raise ValueError(f"kind must be one of {WIDE_KINDS}, got {kind!r}")
    turn = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * math.pi), (0, 0, 1))
    for piece in pieces:
        piece.apply_transform(turn)
    low = min(piece.bounds[0, 2] for piece in pieces)
    for piece in pieces:
        piece.apply_translation((0, 0, -low))
    return pieces


def _slab(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """A plate over a gap: on two blocks (a bridge) or four thin legs (a table)."""
    w, d, t = rng.uniform(0.5, 1.6), rng.uniform(0.3, 1.0), rng.uniform(0.02, 0.1)
    lift = rng.uniform(0.08, 0.9)  # the gap under the plate
    pieces = [box_mesh((w, d, t), (0, 0, lift + t / 2))]
    if rng.random() < 0.5:
        block = rng.uniform(0.08, 0.3)
        pieces += [box_mesh((block, d, lift), (s * (w - block) / 2, 0, lift / 2)) for s in (-1, 1)]
    else:
        leg = rng.uniform(0.02, 0.06)
        pieces += [box_mesh((leg, leg, lift), (sx * (w - leg) / 2, sy * (d - leg) / 2, lift / 2))
                   for sx in (-1, 1) for sy in (-1, 1)]
    return pieces


def _stairs(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """3 to 7 steps, each a block from the floor to its tread."""
    steps, tread, riser, width = int(rng.integers(3, 8)), rng.uniform(0.2, 0.45), rng.uniform(0.1, 0.25), rng.uniform(0.6, 2.0)
    return [box_mesh((width, tread, riser * (i + 1)), (0, tread * i, riser * (i + 1) / 2)) for i in range(steps)]


def _room(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """Three walls about a floor (a concave corner on either side), half the time with a roof over the back half."""
    w, d, h, t = rng.uniform(0.6, 2.0), rng.uniform(0.6, 2.0), rng.uniform(0.3, 1.2), rng.uniform(0.04, 0.15)
    pieces = [box_mesh((w, t, h), (0, d / 2, h / 2))]
    pieces += [box_mesh((t, d, h), (s * (w - t) / 2, 0, h / 2)) for s in (-1, 1)]
    if rng.random() < 0.5:
        pieces.append(box_mesh((w, d / 2, t), (0, d / 4, h + t / 2)))
    return pieces


def _vessel(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """An open bowl (a spherical shell 0.25 to 0.9 in radius, cut 45 to 85 degrees from its bottom)
    or cup (a round wall 0.1 to 0.5 in radius on a floor, 0.2 to 1 high: up to five times as deep as
    it is wide), walls 0.02 to 0.08 thick; half the time a ball rests on its inner bottom."""
    wall = rng.uniform(0.02, 0.08)
    if rng.random() < 0.5:
        shell, rim = rng.uniform(0.25, 0.9), rng.uniform(45.0, 85.0)  # outer radius, rim's angle from the bottom
        inside = shell - wall
        profile = np.concatenate((arc_points(shell, shell, (0.0, rim)), arc_points(inside, shell, (rim, 0.0))))
    else:
        outer, deep = rng.uniform(0.1, 0.5), rng.uniform(0.2, 1.0)
        inside = outer - wall
        profile = [(0.0, 0.0), (outer, 0.0), (outer, deep), (inside, deep), (inside, wall), (0.0, wall)]
    pieces = [revolved(profile)]
    if rng.random() < 0.5:  # on the inner bottom, on the axis: it touches the inside there
        ball = trimesh.creation.icosphere(subdivisions=2, radius=inside * rng.uniform(0.2, 0.6))
        pieces.append(placed_on(ball, 0.0, 0.0, wall))
    return pieces


def _flat(x, y) -> np.ndarray:
    """The height of a flat ground (0) at world ``(x, y)``, arrays of one shape."""
    return np.zeros_like(np.asarray(x, dtype=np.float64))


def _ground(rng: np.random.Generator):
    """The ``"wide"`` draw's ground: ``(mesh, height)``, ``height(x, y)`` its top at world ``(x, y)`` (unit scale).

    Flat (a floor over ``[-_FAR, _FAR]^2``) or, with probability 0.4, a height field of 6 to 20
    random Gaussian mounds and hollows (0.25 to 1.5 wide, up to 0.8 high or deep) and a
    rolling wave, on a grid of 0.2-unit cells near the parts and 1 beyond.
    """
    if rng.random() >= 0.4:
        return floor_slab(-_FAR, _FAR, -_FAR, _FAR), _flat
    n = int(rng.integers(6, 21))
    centres = rng.uniform(-1.5 * _LAYOUT, 1.5 * _LAYOUT, (n, 2))
    widths, heights = rng.uniform(0.25, 1.5, n), rng.uniform(-0.8, 0.8, n)
    wave, freq, phase = rng.uniform(0.0, 0.15), rng.uniform(0.5, 3.0, 2), rng.uniform(0, 2 * math.pi, 2)

    def height(x, y):
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        z = wave * np.sin(freq[0] * x + phase[0]) * np.sin(freq[1] * y + phase[1])
        for (cx, cy), w, h in zip(centres, widths, heights):
            z = z + h * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * w * w))
        return z

    near = 1.8 * _LAYOUT
    grid = np.concatenate((np.arange(-_FAR, -near, 1.0), np.arange(-near, near, 0.2), np.arange(near, _FAR + 1e-9, 1.0)))
    return height_field_solid(grid, grid, height(*np.meshgrid(grid, grid)), bottom=-1.5), height


def _arrangement(rng: np.random.Generator, wide: bool = False) -> tuple[list, tuple[str, ...], tuple[bool, bool], object]:
    """The ground, the walls drawn and the parts: ``(meshes, kinds of the parts, (back, side), height)``.

    ``height(x, y)`` is the ground's top (0 but in the ``"wide"`` draw's height fields).
    """
    if wide:
        ground, height = _ground(rng)
    else:
        ground, height = floor_slab(-8, 8, -8, 8), _flat
    parts = [ground]
    walls = (bool(rng.random() < 0.4), bool(rng.random() < 0.3))
    if walls[0]:
        parts.append(box_mesh((16, 0.3, 3), (0, _WALL + 0.15, 1.5)))
    if walls[1]:
        parts.append(box_mesh((0.3, 16, 3), (-_WALL - 0.15, 0, 1.5)))
    kinds = tuple(str(k) for k in rng.choice(WIDE_KINDS if wide else KINDS, size=int(rng.integers(PARTS[0], PARTS[1] + 1))))
    placed = []  # the parts' pieces, that later parts may stand on
    for kind in kinds:
        pieces = _part(kind, rng)
        x, y, z = _spot(rng, placed)
        if z == 0.0 and wide:  # on the ground: sunk 0.05 into it at its centre
            z = float(height(x, y)) - 0.05
        centre = np.mean([p.bounds.mean(axis=0) for p in pieces], axis=0)
        for piece in pieces:
            piece.apply_translation((x - centre[0], y - centre[1], z))
        placed += pieces
    return parts + placed, kinds, walls, height


def _camera(rng: np.random.Generator, walls: tuple[bool, bool]) -> tuple[np.ndarray, float] | None:
    """A pose looking at a point among the parts and a field of view, or None (behind a wall)."""
    target = np.array([*rng.uniform(-0.8 * _LAYOUT, 0.8 * _LAYOUT, 2), rng.uniform(0.0, 0.6)])
    azimuth, distance, height = rng.uniform(0, 2 * math.pi), rng.uniform(1.5, 5.0), rng.uniform(0.3, 3.5)
    eye = target + np.array([distance * math.cos(azimuth), distance * math.sin(azimuth), 0.0])
    eye[2] = height
    fov = float(rng.uniform(40.0, 90.0))
    if (walls[0] and eye[1] > _WALL - 0.2) or (walls[1] and eye[0] < -_WALL + 0.2):
        return None
    return look_at(eye, target), fov


def _wide_camera(rng: np.random.Generator, walls: tuple[bool, bool], height) -> tuple[np.ndarray, float] | None:
    """:func:`_camera` of the ``"wide"`` draw: distance 1 to 12 and height 0.03 to 5 above the
    ground (both log-uniform), field of view 30 to 100 degrees."""
    target = np.array([*rng.uniform(-0.8 * _LAYOUT, 0.8 * _LAYOUT, 2), rng.uniform(0.0, 0.6)])
    target[2] += float(height(target[0], target[1]))
    azimuth = rng.uniform(0, 2 * math.pi)
    distance, above = (float(math.exp(rng.uniform(math.log(a), math.log(b)))) for a, b in ((1.0, 12.0), (0.03, 5.0)))
    eye = target + np.array([distance * math.cos(azimuth), distance * math.sin(azimuth), 0.0])
    eye[2] = float(height(eye[0], eye[1])) + above
    fov = float(rng.uniform(30.0, 100.0))
    if (walls[0] and eye[1] > _WALL - 0.2) or (walls[1] and eye[0] < -_WALL + 0.2):
        return None
    return look_at(eye, target), fov


# --------------------------------------------------------------------------- scenes


def view_is_usable(scene: Scene) -> bool:
    """Whether a scene's camera sees a sensible view, by a coarse look at it.

    At :data:`CHECK_SIZE` pixels: at least :data:`MIN_VALID` of them see a surface, at least
    :data:`MIN_FRONT` of those see a front face (a camera inside a closed part sees only
    back faces) and their mean ray-traced visibility (:data:`CHECK_RAYS` rays) is below
    :data:`MAX_MEAN_VISIBILITY`: the view holds some occlusion to learn from.
    """
    from .reference import ray_traced_ao
    from .scenes import camera_rays

    h, w = CHECK_SIZE
    K = scene.intrinsics(h, w)
    origins, directions, _ = camera_rays(K, h, w, scene.pose)
    caster = RayCaster(scene.mesh)
    _, face = caster.first_hit(origins, directions)
    hit = face >= 0
    if hit.mean() < MIN_VALID:
        return False
    front = (scene.mesh.face_normals[face[hit]] * directions[hit]).sum(axis=1) < 0
    if front.mean() < MIN_FRONT:
        return False
    vis = ray_traced_ao(scene.mesh, K, h, w, scene.radius, rays=CHECK_RAYS, pose=scene.pose)
    return float(vis.flatten()[torch.from_numpy(hit)].mean()) < MAX_MEAN_VISIBILITY


def _scene_name(seed: int, draw: str) -> str:
    return f"generated-{seed}" if draw == "base" else f"generated-{draw}-{seed}"


def _check_draw(draw: str) -> None:
    if draw not in DRAWS:
        raise ValueError(f"draw must be one of {DRAWS}, got {draw!r}")


def random_scene(seed: int, draw: str = "base") -> Scene:
    """The training scene of ``seed``: random parts, camera, scale and radius (module docstring).

    Args:
        seed: an int >= 0; the same seed gives the same scene.
        draw: one of :data:`DRAWS`; ``"base"`` (the default) gives the scenes this function
            has always given for a seed, ``"wide"`` the wider distribution (module docstring).

    Returns:
        a :class:`~ssao_torch.truth.scenes.Scene` named ``"generated-<seed>"`` (the ``"wide"``
        draw: ``"generated-wide-<seed>"``), its mesh in world space (z up, the floor at
        ``z = 0`` or a height field about it), a usable view (:func:`view_is_usable`).

    Raises:
        ValueError: ``seed`` is not an int >= 0, or ``draw`` is not one of :data:`DRAWS`.
        RuntimeError: no usable view after :data:`ARRANGEMENT_TRIES` arrangements of
            :data:`CAMERA_TRIES` cameras each.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    _check_draw(draw)
    wide = draw == "wide"
    rng = np.random.default_rng([SALT, seed, 1] if wide else [SALT, seed])
    for _ in range(ARRANGEMENT_TRIES):
        parts, kinds, walls, height = _arrangement(rng, wide)
        mesh = merge_parts(parts)
        scale = float(math.exp(rng.uniform(math.log(0.25), math.log(4.0))))  # scene units per layout unit
        radius = float(math.exp(rng.uniform(math.log(0.15), math.log(1.0))))  # layout units
        mesh.apply_scale(scale)
        description = f"{len(kinds)} parts ({', '.join(sorted(set(kinds)))}), walls {walls}, scale {scale:.3g}"
        for _ in range(CAMERA_TRIES):
            camera = _wide_camera(rng, walls, height) if wide else _camera(rng, walls)
            if camera is None:
                continue
            pose, fov = camera
            pose[:3, 3] *= scale
            scene = Scene(name=_scene_name(seed, draw), mesh=mesh, pose=pose, fov_degrees=fov, radius=radius * scale,
                          description=description)
            if view_is_usable(scene):
                return scene
    raise RuntimeError(f"no usable view for seed {seed} after {ARRANGEMENT_TRIES} arrangements")


# --------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class Sample:
    """One rendered training view.

    Attributes:
        name: the scene's name, ``"generated-<seed>"``.
        depth: ``(1, 1, H, W)`` float32 linear depth (0 = background).
        K: ``(3, 3)`` float32 intrinsics in pixels.
        normals: ``(1, 3, H, W)`` float32 true view-space face normals (0 on background).
        visibility: ``(1, 1, H, W)`` float32 ray-traced reference in [0, 1] (1 on background).
        radius: the AO radius in scene units.
    """

    name: str
    depth: Tensor
    K: Tensor
    normals: Tensor
    visibility: Tensor
    radius: float


def _render(seed: int, height: int, width: int, rays: int, ray_seed: int, draw: str = "base") -> Sample:
    from .reference import ray_traced_ao

    scene = random_scene(seed, draw)
    depth, K, normals = scene_views(scene, height, width)
    visibility = ray_traced_ao(scene.mesh, K, height, width, scene.radius, rays=rays, pose=scene.pose, seed=ray_seed)
    return Sample(scene.name, depth, K, normals, visibility, scene.radius)


def generated_sample(seed: int, height: int, width: int, *, rays: int = 256, ray_seed: int = 0,
                     cache_dir: str | Path | None = None, draw: str = "base") -> Sample:
    """The rendered view of :func:`random_scene` ``(seed)`` and its ray-traced reference.

    Args:
        seed: the scene's seed (an int >= 0).
        height, width: image size in pixels.
        rays, ray_seed: rays per pixel and seed of :func:`~ssao_torch.truth.reference.ray_traced_ao`.
        cache_dir: a folder of ``.npz`` files (created if missing), or None: no cache. A
            file's name holds the seed and a hash of every argument and of
            the draw's :data:`DRAW_VERSIONS` and ``REFERENCE_VERSION`` (and of ``draw`` but for
            ``"base"``, whose files keep their names); it is written atomically.
        draw: the scene distribution of :func:`random_scene`.

    Returns:
        a :class:`Sample`; read from the cache when it holds it (then the same arrays).
    """
    from .reference import REFERENCE_VERSION

    _check_draw(draw)
    if cache_dir is None:
        return _render(seed, height, width, rays, ray_seed, draw)
    key = {"seed": seed, "height": height, "width": width, "rays": rays, "ray_seed": ray_seed,
           "generator": DRAW_VERSIONS[draw], "reference": REFERENCE_VERSION, **({} if draw == "base" else {"draw": draw})}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]
    path = Path(cache_dir) / f"{_scene_name(seed, draw)}-{digest}.npz"
    if path.is_file():
        with np.load(path) as data:
            arrays = {name: torch.from_numpy(data[name]) for name in ("depth", "K", "normals", "visibility")}
            return Sample(str(data["name"]), radius=float(data["radius"]), **arrays)
    sample = _render(seed, height, width, rays, ray_seed, draw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, name=sample.name, radius=sample.radius, depth=sample.depth.numpy(), K=sample.K.numpy(),
                        normals=sample.normals.numpy(), visibility=sample.visibility.numpy())
    tmp.replace(path)  # a killed run never leaves a truncated file
    return sample
