"""Reference ambient visibility: ray traced against the mesh, and against the depth buffer.

Both estimate the ground truth of docs/CONVENTIONS.md,

``V(p) = 1/pi * integral over the hemisphere around n of [nothing within R along w] (n . w) dw``,

by Monte Carlo with the *same* cosine-weighted rays (so that ``pdf = (n . w) / pi`` cancels
and ``V`` is the fraction of unoccluded rays):

* :func:`ray_traced_ao` casts them against the full mesh with Embree shadow-ray queries
  (``tfar = R``), from each pixel's first hit, about the hit triangle's geometric normal
  (or, with ``normals="smooth"``, about the mesh's interpolated vertex normal);
* :func:`height_field_ao` marches them through the depth buffer seen as a height field of
  a given thickness: what a screen-space method could know at best. The gap between the
  two is what no screen-space method can recover.

Rays: pixel ``(u, v)``'s ray ``i`` of ``S`` is the point ``((i + 1/2) / S, frac(i / phi))`` of
a Kronecker (golden-ratio) lattice, shifted modulo 1 by a hashed per-pixel random vector
(a Cranley-Patterson rotation: R. Cranley, T. Patterson, 1976), mapped to the cosine
hemisphere by Malley's method (``r = sqrt(x), phi = 2 pi y``; Pharr, Jakob, Humphreys, PBRT
13.6.3) in the tangent frame of Duff et al. ("Building an orthonormal basis, revisited",
JCGT 2017). Each pixel's estimate is unbiased and, the lattice being stratified, of lower
variance than independent rays. Same seed, same pixel: same rays, in both references.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from torch import Tensor

from .._extras import require
from ..checks import check_depth, check_image, check_K
from ..camera import orthonormal_basis
from ..frame import build_frame
from ..noise import pixel_noise
from .scenes import RayCaster, primary_hits, check_normal_mode, smooth_normals

__all__ = ["ray_traced_ao", "height_field_ao", "cosine_directions", "REFERENCE_VERSION"]

#: bumped whenever a reference's numbers change for the same arguments (cache keys use it)
REFERENCE_VERSION = 3  # 2: the height field's normals pick their side from two neighbours; 3: not next to background

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # 1 / phi
#: self-hit offset of ray origins along the normal, as a fraction of the mesh's bounding
#: box diagonal (Embree works in float32: some 1e-7 relative error per coordinate)
_OFFSET = 2e-5
#: a height-field step counts as occluded only beyond this relative depth margin
#: (float rounding of the interpolated inverse depth of a plane is ~1e-7)
_DEPTH_MARGIN = 1e-5
#: elements per component of one height-field chunk (rays x steps x pixels)
_CHUNK_ELEMENTS = 1 << 22
#: rays traced per chunk of :func:`ray_traced_ao`: a chunk's temporaries (directions,
#: origins, their float32 copies for Embree: a few MB) stay in the caches and are reused
#: by the allocator; much larger chunks page-fault many times more (``getrusage`` minor faults)
_TRACE_CHUNK_RAYS = 1 << 16
#: ray-traced references with more rays than this show a progress bar by default
_PROGRESS_RAYS = 1 << 23


def cosine_directions(normals: Tensor, first: int, count: int, rays: int, seed: int) -> Tensor:
    """Rays ``first .. first + count - 1`` of the ``rays`` cosine-weighted rays of each pixel.

    Args:
        normals: ``(B, 3, H, W)`` unit normals (any space; the rays are in the same space).
        first, count: the slice of ray indices; rays: the total number per pixel.
        seed: the per-pixel rotation's seed (same seed, same pixel: same rays).

    Returns:
        ``(B, count, 3, H, W)`` unit directions with ``w . n >= 0``, normals' dtype.

    Example:
        >>> n = torch.tensor([0.0, 0.0, -1.0]).view(1, 3, 1, 1)
        >>> w = cosine_directions(n, 0, 64, 64, seed=0)
        >>> bool(((w * n.unsqueeze(1)).sum(2) >= 0).all()), round(float(-w[:, :, 2].mean()), 2)
        (True, 0.67)
    """
    _, _, h, w = normals.shape
    shift = pixel_noise(h, w, channels=2, seed=seed, dtype=torch.float64, device=normals.device)  # (2, H, W)
    t, b = orthonormal_basis(normals)
    x, y, z = (c.to(normals.dtype)[None, :, None] for c in _lattice(shift, first, count, rays))  # (1, count, 1, H, W)
    return x * t.unsqueeze(1) + y * b.unsqueeze(1) + z * normals.unsqueeze(1)


def _lattice(shift: Tensor, first: int, count: int, rays: int) -> tuple[Tensor, Tensor, Tensor]:
    """Rays ``first .. first + count - 1`` of the rotated lattice in the tangent frame.

    Args:
        shift: ``(2, *P)`` float64 per-pixel rotations in [0, 1) for any pixel layout ``P``
            (an image ``(H, W)``, or the flat list of the pixels that are traced).

    Returns:
        the components ``x, y, z`` along the tangent, the bitangent and the normal, each
        ``(count, *P)`` float64: cosine-weighted unit directions (Malley's method).
    """
    i = torch.arange(first, first + count, dtype=torch.float64, device=shift.device)
    i = i.view(-1, *([1] * (shift.dim() - 1)))  # (count, 1, ...)
    x = torch.frac((i + 0.5) / rays + shift[0])  # (count, *P) in [0, 1)
    y = torch.frac(i * _GOLDEN + shift[1])
    r, phi = torch.sqrt(x), 2.0 * math.pi * y
    return r * torch.cos(phi), r * torch.sin(phi), torch.sqrt(1.0 - x)


def _world_directions(local, frame: np.ndarray, R_t: np.ndarray) -> np.ndarray:
    """World-space ray directions of pixel-list lattice components in their tangent frames.

    The arithmetic is that of :func:`cosine_directions` (``x t + y b + z n`` summed left to
    right, then the one matrix product by ``R^T``), so the rays are the same bit for bit.

    Args:
        local: ``x, y, z`` ``(c, N)`` float64 tensors from :func:`_lattice`.
        frame: ``(3, 3, N)`` float64 view-space ``t, b, n`` of the N pixels.
        R_t: ``(3, 3)`` the transposed camera-to-world rotation.

    Returns:
        ``(c * N, 3)`` float64 directions, ray index major.
    """
    x, y, z = (v.numpy() for v in local)
    view = np.empty((x.shape[0], 3, x.shape[1]))  # (c, 3, N)
    for k in range(3):
        out = view[:, k]
        np.multiply(x, frame[0, k], out=out)
        out += y * frame[1, k]
        out += z * frame[2, k]
    return (view.transpose(0, 2, 1) @ R_t).reshape(-1, 3)


def _check_count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _check_positive(name: str, value, allow_inf: bool = False) -> float:
    value = float(value)
    if not (value > 0 and (allow_inf or math.isfinite(value))):
        raise ValueError(f"{name} must be {'> 0' if allow_inf else 'finite and > 0'}, got {value}")
    return value


def ray_traced_ao(mesh: trimesh.Trimesh, K, height: int, width: int, radius: float, rays: int = 256,
                  pose=None, seed: int = 0, progress: bool | None = None, normals: str = "face",
                  threads: int | None = None) -> Tensor:
    """Ambient visibility of each pixel's first hit, ray traced against the full mesh.

    Every valid pixel casts ``rays`` cosine-weighted rays (see the module docstring) about
    its normal, from the hit point offset along the geometric normal of the triangle it sees
    (flipped to face the camera) by ``2e-5`` times the mesh's bounding-box diagonal (no
    self-hits in float32), and counts those that hit nothing within ``radius``.

    ``normals`` picks the normal the hemisphere is drawn about:

    * ``"face"`` (default): the geometric normal, the ground truth of CONVENTIONS.md;
    * ``"smooth"``: the mesh's vertex normals interpolated at the hit
      (:func:`~ssao_torch.truth.scenes.smooth_normals`), what a renderer's AO pass of a
      smooth-shaded mesh traces about, so that such a render is matched. The origin is still
      offset along the geometric normal; a ray of the shading hemisphere that points below
      the hit triangle's plane meets that triangle (or its neighbours) and counts as
      occluded, as it does in a renderer tracing the same faceted mesh.

    Args:
        mesh: the scene (world space; view space when ``pose`` is None).
        K: ``(3, 3)`` intrinsics in pixels; height, width: image size.
        radius: ray length R in scene units, > 0.
        rays: rays per pixel (the standard error is at most ``0.5 / sqrt(rays)``).
        pose: ``(4, 4)`` camera-to-world (OpenCV camera axes), or None.
        seed: the rays' seed; the result is deterministic for a seed.
        progress: a tqdm bar over ray chunks; None = on when more than 8M rays are cast.
        normals: ``"face"`` or ``"smooth"`` (above).
        threads: how many threads trace chunks of rays at once (embreex releases the GIL
            while Embree traces); None = ``torch.get_num_threads()``. The result is the
            same for every count: each chunk's unoccluded rays are counted exactly.

    Returns:
        ``(1, 1, H, W)`` float32 visibility in [0, 1]; 1 on background.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> at = trimesh.transformations.translation_matrix((0, 0, 3.5))
        >>> wall = trimesh.creation.box((20.0, 20.0, 1.0), transform=at)
        >>> vis = ray_traced_ao(wall, intrinsics_from_fov(60.0, 4, 4), 4, 4, radius=0.5, rays=16)
        >>> bool((vis == 1).all())
        True
    """
    radius = _check_positive("radius", radius)
    rays = _check_count("rays", rays)
    normals = check_normal_mode(normals)
    threads = torch.get_num_threads() if threads is None else _check_count("threads", threads)
    caster = RayCaster(mesh)
    depth, face, n_view, origins, directions, R = primary_hits(mesh, K, height, width, pose, caster)
    hit = face >= 0  # (H*W,)
    vis = np.ones(height * width)
    count = int(hit.sum())
    if count == 0:
        return torch.ones(1, 1, height, width)
    points = origins[hit] + depth[hit, None] * directions[hit]  # (N, 3) world
    normals_world = n_view[hit] @ R.T  # (N, 3)
    start = points + (_OFFSET * float(mesh.scale)) * normals_world
    n_rays = n_view
    if normals == "smooth":
        n_rays = smooth_normals(mesh, face, origins + depth[:, None] * directions, n_view, R)  # (H*W, 3)
    # the hemisphere of every traced pixel, as a flat list of N pixels (background is not
    # traced): its lattice rotation and its tangent frame, computed once for all the rays
    hit_index = torch.from_numpy(np.flatnonzero(hit))
    shift = pixel_noise(height, width, channels=2, seed=seed, dtype=torch.float64).flatten(1)[:, hit_index]  # (2, N)
    n_hit = torch.from_numpy(np.ascontiguousarray(n_rays[hit].T)).view(1, 3, count, 1)  # float64
    frame = torch.stack((*orthonormal_basis(n_hit), n_hit)).view(3, 3, count).numpy()  # (t b n, xyz, N)
    R_t = R.T

    # chunks of a few ray indices for all N pixels, each small enough for the directions,
    # the origins and Embree's float32 copies of both to stay in the CPU's caches
    per_chunk = max(1, _TRACE_CHUNK_RAYS // count)

    def trace(first: int) -> np.ndarray:
        """``(N,)`` how many of rays ``first .. first + c - 1`` of each pixel are unoccluded."""
        c = min(per_chunk, rays - first)
        w_world = _world_directions(_lattice(shift, first, c, rays), frame, R_t)  # (c * N, 3)
        o = np.broadcast_to(start, (c, count, 3)).reshape(-1, 3)
        return (~caster.occluded(o, w_world, radius)).reshape(c, count).sum(axis=0)

    if progress is None:
        progress = count * rays > _PROGRESS_RAYS
    starts = range(0, rays, per_chunk)
    parallel = threads > 1 and len(starts) > 1 and caster.backend == "embree"  # embreex releases the GIL in queries
    with ThreadPoolExecutor(threads if parallel else 1) as pool:
        counts = pool.map(trace, starts) if parallel else map(trace, starts)
        if progress:
            tqdm = require("tqdm", "truth").tqdm

            counts = tqdm(counts, total=len(starts), desc="ray-traced AO", unit="chunk")
        unoccluded = sum(counts, np.zeros(count))  # integer counts: exact in any order
    vis[hit] = unoccluded / rays
    return torch.from_numpy(vis.reshape(1, 1, height, width).astype(np.float32))


def _patches(frame) -> Tensor:
    """Each pixel's surface as a small planar patch: its tangent plane and depth range.

    The tangent plane ``n . X = c`` of pixel ``P`` (``c = n . P < 0``: it faces the camera)
    has an inverse depth affine in pixel coordinates, ``1/z = m . [u, v, 1]`` with
    ``m = K^-T n / c``, since ``X = z K^-1 [u, v, 1]``.

    Returns:
        ``(B, 5, H*W)``: ``m`` (3), and the inverse depth range of the pixel's 3 x 3
        neighbourhood (``[0, inf]`` where it touches the background: a silhouette patch is
        not bounded by what lies behind it). Background pixels are all 0: empty.
    """
    depth, valid = frame.depth, frame.valid  # (B, 1, H, W)
    b, _, h, w = depth.shape
    plane = (frame.normals * frame.points).sum(dim=1, keepdim=True).clamp(max=-1e-12)  # (B, 1, H, W)
    m = torch.linalg.solve(frame.K.transpose(1, 2), frame.normals.flatten(2)).view(b, 3, h, w) / plane
    inner = -F.max_pool2d(-valid.to(depth.dtype), 3, stride=1, padding=1) > 0  # all 3 x 3 valid
    near = torch.where(inner, 1.0 / -F.max_pool2d(-depth, 3, stride=1, padding=1), torch.full_like(depth, math.inf))
    far = torch.where(inner, 1.0 / F.max_pool2d(depth, 3, stride=1, padding=1), torch.zeros_like(depth))
    patches = torch.cat((m, far, near), dim=1)
    return torch.where(valid, patches, torch.zeros_like(patches)).flatten(2)


def _buffer_inverse_depth(patches: Tensor, a: Tensor, b: Tensor, z: Tensor, height: int, width: int) -> Tensor:
    """The depth buffer's inverse surface depth along the pixel ray through each point ``Q``.

    ``Q`` projects to pixel coordinates ``(u, v) = (a / z, b / z)`` with ``(a, b, z) = K Q``;
    the nearest pixel's patch (its tangent plane, exact for planes) gives the inverse depth
    ``m . [u, v, 1]`` there, clamped to the patch's neighbourhood range (against edge-on
    patches; a ray that misses the plane gets the range's far end). Nearest rather than
    bilinear lookups keep depth edges sharp: interpolating across a silhouette would build
    a curtain between the two surfaces that occludes whatever thickness is assumed.

    Args:
        patches: ``(B, 5, H*W)`` from :func:`_patches`.
        a, b, z: ``(B, c, S, H, W)`` the homogeneous pixel coordinates ``K Q`` of the points.

    Returns:
        ``(B, c, S, H, W)`` inverse depth ``1/d``; 0 = no surface (off screen, behind the
        camera, background).
    """
    batch = z.shape[0]
    in_front = z > 0
    safe_z = torch.where(in_front, z, torch.ones_like(z))
    u, v = a / safe_z, b / safe_z  # (B, c, S, H, W)
    ui, vi = torch.round(u), torch.round(v)
    on_screen = in_front & (ui >= 0) & (ui <= width - 1) & (vi >= 0) & (vi <= height - 1)
    index = torch.where(on_screen, vi * width + ui, torch.zeros_like(u)).long()  # (B, c, S, H, W)
    patch = torch.gather(patches, 2, index.reshape(batch, 1, -1).expand(batch, patches.shape[1], -1))
    patch = patch.view(batch, patches.shape[1], *index.shape[1:])  # (B, 5, c, S, H, W)
    inverse = (patch[:, 0] * u + patch[:, 1] * v + patch[:, 2]).clamp(min=patch[:, 3], max=patch[:, 4])
    return torch.where(on_screen, inverse, torch.zeros_like(inverse))


def height_field_ao(depth: Tensor, K: Tensor, radius: float, *, thickness: float = math.inf, rays: int = 64,
                    steps: int = 16, seed: int = 0, normals: Tensor | None = None) -> Tensor:
    """Ambient visibility traced against the depth buffer as a height field of ``thickness``.

    From each pixel's view-space point the same cosine-weighted rays as
    :func:`ray_traced_ao` (same seed, same pixel) are marched in ``steps`` equal steps of
    length ``radius / steps``, the last one at ``radius``. A step point ``Q`` projecting to pixel
    coordinates ``(u, v)`` is occluded when the buffer's depth ``d`` there satisfies
    ``d < Q.z < d + thickness``; a ray is occluded when any of its steps is. ``1/d`` comes
    from the nearest pixel's tangent plane along the ray through ``(u, v)`` (exact on
    planes, so a plane sees no occluders; sharp at depth edges); background, off-screen
    points and points behind the camera are empty.

    Args:
        depth: ``(B, 1, H, W)`` linear depth (background: ``<= 0``, NaN, inf); float32 or
            float64 (others computed in float32).
        K: ``(3, 3)`` or ``(B, 3, 3)`` intrinsics in pixels.
        radius: ray length R in scene units, > 0.
        thickness: assumed thickness of every surface in scene units; ``math.inf`` (the
            model of GTAO) or > 0.
        rays, steps: rays per pixel and steps per ray.
        seed: the rays' seed (the result is deterministic).
        normals: ``(B, 3, H, W)`` view-space normals; None = reconstructed from depth
            (:func:`ssao_torch.frame.build_frame`).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] in depth's dtype; 1 on background.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> vis = height_field_ao(torch.full((1, 1, 8, 8), 2.0), intrinsics_from_fov(60.0, 8, 8), 0.5, rays=8)
        >>> bool((vis == 1).all())
        True
    """
    dtype = check_depth(depth)
    radius = _check_positive("radius", radius)
    thickness = _check_positive("thickness", thickness, allow_inf=True)
    rays, steps = _check_count("rays", rays), _check_count("steps", steps)
    b, _, h, w = depth.shape
    K3 = check_K(K, b, dtype, depth.device)
    if normals is not None:
        check_image("normals", normals, 3)
        if normals.shape[0] != b or normals.shape[2:] != depth.shape[2:]:
            raise ValueError(f"normals must have shape ({b}, 3, {h}, {w}), got {tuple(normals.shape)}")
        normals = normals.to(dtype)
    with torch.no_grad():
        x = depth.detach().to(dtype)
        frame = build_frame(x, K3, normals)
        valid = frame.valid  # (B, 1, H, W)
        patches = _patches(frame)  # (B, 5, H*W)
        per_chunk = max(1, _CHUNK_ELEMENTS // (steps * h * w))
        # steps at R/S, 2R/S, ..., R: the last one at the ray's end, so that a ray that
        # enters an infinitely thick surface within R is always caught
        t = radius * torch.arange(1, steps + 1, dtype=dtype, device=depth.device).view(1, 1, steps, 1, 1) / steps
        k_points = torch.einsum("bij,bjhw->bihw", K3, frame.points)  # (B, 3, H, W)
        unoccluded = torch.zeros_like(x)
        for first in range(0, rays, per_chunk):
            c = min(per_chunk, rays - first)
            dirs = cosine_directions(frame.normals, first, c, rays, seed)  # (B, c, 3, H, W)
            k_dirs = torch.einsum("bij,bcjhw->bcihw", K3, dirs).unsqueeze(2)  # (B, c, 1, 3, H, W)
            # K Q = K P + t K w, componentwise; K's last row is [0, 0, 1], so the third is Q.z
            ka, kb, z = (k_points[:, None, None, i] + t * k_dirs[:, :, :, i] for i in range(3))  # (B, c, S, H, W)
            s = _buffer_inverse_depth(patches, ka, kb, z, h, w)  # (B, c, S, H, W): 1 / d
            behind = (s > 0) & (z * s > 1.0 + _DEPTH_MARGIN)  # Q.z > d
            if math.isfinite(thickness):
                behind = behind & (z * s < 1.0 + thickness * s)  # Q.z < d + thickness
            blocked = behind.any(dim=2)  # (B, c, H, W)
            unoccluded += (~blocked).sum(dim=1, keepdim=True).to(dtype)
        vis = torch.where(valid, unoccluded / rays, torch.ones_like(x))
    return vis.to(depth.dtype)
