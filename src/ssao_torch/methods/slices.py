"""Slices: the per-pixel slice frames that ``"gtao"``, ``"bitmask"`` and ``"hbao"`` share.

Both methods (Jimenez, Wu, Pesce, Jarabo 2016, "Practical Realtime Strategies for Accurate
Indirect Occlusion"; Therrien, Levesque, Gilet 2023, "Screen Space Indirect Lighting with
Visibility Bitmask") write the cosine-weighted hemisphere integral in *slice* coordinates.
A slice is a plane through the point ``p`` that contains the view vector ``v`` (from ``p``
towards the eye); in it a direction is its signed angle ``theta`` from ``v`` (positive towards
the slice direction ``d``, ``d`` perpendicular to ``v``), and with the slices' rotation ``psi``
about ``v``::

    V(p) = 1/pi * int_0^pi dpsi  |pn| int cos(theta - n) |sin theta| visible(theta, psi) dtheta

where ``pn`` is the normal projected into the slice (length ``|pn|``, signed angle ``n`` from
``v``) and ``theta`` runs over the hemisphere ``[n - pi/2, n + pi/2]``. Because the plane
contains the eye, its trace on the screen is a line through the pixel: the depth buffer is
sampled at *steps* along that line, on both sides, within the radius.

This module computes the slice frames: per slice and pixel the view vector, the slice
direction, its screen direction and search radius, and the projected normal. The taps along
a slice's screen line are in :mod:`~ssao_torch.methods.taps`, their weights in
:mod:`~ssao_torch.methods.falloff`, the occluder geometry in
:mod:`~ssao_torch.methods.occluders`, the arc integrals in
:mod:`~ssao_torch.methods.slice_integrals`, the row bands and checkpointing in
:mod:`~ssao_torch.methods.bands`.

Departures from XeGTAO (Strugar, McCalla 2021, the structure followed here), with reasons:

* slice rotations are uniform about ``v`` in view space (and the screen direction follows
  from the projection), not uniform in screen space: the integral above assumes the former;
  the two agree at the image centre and differ off axis with a wide field of view;
* a tap reads the depth (and the foreground mask) at its position on the slice's screen
  line and places its surface point on that position's eye ray, so it lies exactly on the
  slice plane (XeGTAO reconstructs a tap's position from its depth the same way, at the
  texel it snaps to). The bilinear depth is exact on smooth surfaces and differentiable in
  the tap position, but across a depth edge it blends the two surfaces: a fictitious skirt
  in front of the far one, which darkens the wall behind a thin pole. With
  ``nearest_texel`` the tap also reads the nearest texel's depth (a real surface, as
  XeGTAO snaps, but a staircase on tilted planes, which darkens them); where the two
  points are more than half a radius apart (a depth edge) the method keeps the one that
  occludes less, elsewhere the bilinear one. In soft mode that test is a smooth step;
* a tap beyond the outermost texel centres, or on a background pixel, gets weight 0: it
  never occludes (clamp-to-edge addressing would repeat the border's surface, off the
  slice plane);
* the screen search radius is the world radius projected along the slice direction times
  ``search_scale`` (a point within ``radius`` but nearer to the camera projects further out
  than ``radius * f / z``), clamped to ``max_radius_fraction`` of the image; taps whose
  view-space distance exceeds ``radius`` are then faded out by the falloff.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import interleaved_gradient_noise
from ..ops import Ops

__all__ = ["SliceSampling", "Slice", "slices", "view_vectors", "projections"]


@dataclass(frozen=True)
class SliceSampling:
    """How the slices and their taps are laid out: what :func:`slices`,
    :func:`~ssao_torch.methods.taps.slice_taps` and :mod:`~ssao_torch.methods.bands` need,
    given explicitly by each method (``"gtao"`` and ``"bitmask"`` from their settings,
    ``"hbao"`` from its own).

    Attributes:
        slice_count: slices per pixel (>= 1); step_count: taps per side of a slice (>= 1).
        search_scale: screen search radius in units of the radius projected at the pixel (> 0).
        max_radius_fraction: largest screen search radius, a fraction of the larger image side.
        seed: seed of the slice rotation and step jitter noise.
        sample_power: tap distribution exponent (float or ``(B, 1, 1, 1)`` / ``()`` tensor).
        nearest_texel: each tap also reads its nearest texel (two candidates per tap).
        mip: far taps read coarser levels of the depth (:mod:`~ssao_torch.methods.depth_mip`);
            the tap image is then its :func:`~ssao_torch.methods.depth_mip.depth_atlas`.
        mip_levels: highest MIP level (>= 1); mip_offset: octaves subtracted from a tap's
            ``log2`` distance in pixels to give its level (>= 0).
    """

    slice_count: int
    step_count: int
    search_scale: float = 1.0
    max_radius_fraction: float = 0.5
    seed: int = 0
    sample_power: float | Tensor = 1.0
    nearest_texel: bool = True
    mip: bool = False
    mip_levels: int = 4
    mip_offset: float = 3.3

    @property
    def candidate_count(self) -> int:
        """Depth candidates per tap: 2 with ``nearest_texel``, else 1."""
        return 2 if self.nearest_texel else 1


@dataclass(frozen=True)
class Slice:
    """One slice at every pixel of a band of rows (tensors ``(B, ., h, W)``, view space).

    Attributes:
        rows: ``(start, stop)``: the band of output rows, ``h = stop - start``.
        points: ``(B, 3, h, W)`` the band's view-space positions.
        view: ``(B, 3, H, W)`` unit vector ``v`` from the point towards the eye.
        direction: ``(B, 3, H, W)`` unit slice direction ``d``, perpendicular to ``v``.
        screen: ``(B, H, W, 2)`` unit screen direction (pixels) in which ``d`` projects.
        radius_px: ``(B, 1, H, W)`` screen search radius in pixels along ``screen``.
        normal_angle: ``(B, 1, H, W)`` signed angle ``n`` (radians) from ``v`` to the
            projected normal, in (-pi/2, pi/2).
        normal_length: ``(B, 1, H, W)`` length ``|pn|`` of the projected normal, in [0, 1].
        rays: ``(rx, ry)``, each ``(B, 1, H, W)``: the x and y components of the pixel's ray
            ``K^-1 (u, v, 1)`` (the same for every slice of the band).
        read_back: whether the taps' samplers may read values back to the host (the band
            of input rows, ``read_back`` of :func:`~ssao_torch.sampling.sample_lines`):
            True eager, False for a slice run through a compiled graph
            (:func:`~ssao_torch.methods.bands.over_slice`).
    """

    rows: tuple[int, int]
    points: Tensor
    view: Tensor
    direction: Tensor
    screen: Tensor
    radius_px: Tensor
    normal_angle: Tensor
    normal_length: Tensor
    rays: tuple[Tensor, Tensor]
    read_back: bool = True


def view_vectors(rays: tuple[Tensor, Tensor], orthographic: bool) -> tuple[Tensor, Tensor, Tensor]:
    """Unit vectors ``v`` from each pixel's point towards the eye, by components.

    Args:
        rays: ``(rx, ry)``, each ``(B, 1, H, W)``: the pixels' rays ``K^-1 (u, v, 1)``. A
            perspective point is ``z (rx, ry, 1)`` (K's last row is ``(0, 0, 1)``, api's
            check of K), so ``v = -(rx, ry, 1) / |(rx, ry, 1)|`` whatever the depth.

    Returns:
        ``(vx, vy, vz)``, each ``(B, 1, H, W)`` (``(0, 0, -1)`` orthographic).
    """
    rx, ry = rays
    if orthographic:
        zero = torch.zeros_like(rx)
        return zero, zero, torch.full_like(rx, -1.0)
    neg_inv = -torch.rsqrt(torch.addcmul(rx * rx + 1.0, ry, ry))  # (B, 1, H, W)
    return rx * neg_inv, ry * neg_inv, neg_inv


def _screen_velocity(points: Tensor, direction: tuple[Tensor, Tensor, Tensor], rays: tuple[Tensor, Tensor],
                     K: Tensor, orthographic: bool) -> Tensor:
    """Pixels moved per scene unit of motion along ``direction`` at ``points``.

    Args:
        points: ``(B, 3, H, W)``; direction: its ``(dx, dy, dz)``, each ``(B, 1, H, W)``;
        rays: the points' rays ``(x / z, y / z)``, each ``(B, 1, H, W)`` (unused orthographic);
        K: ``(B, 3, 3)``.

    Returns:
        ``(B, 2, H, W)`` screen velocity ``(du, dv)`` of the projection ``u = K X / Z``:
        ``d(X / Z) = (dx - (x / z) dz) / z`` and the same in ``y``.
    """
    fx, skew, fy = (K[:, i, j].view(-1, 1, 1, 1) for i, j in ((0, 0), (0, 1), (1, 1)))
    dx, dy, dz = direction
    if orthographic:
        gx, gy = dx, dy
    else:
        inv_z = 1.0 / points[:, 2:3]
        gx = torch.addcmul(dx, rays[0], dz, value=-1.0) * inv_z  # d(X/Z)
        gy = torch.addcmul(dy, rays[1], dz, value=-1.0) * inv_z  # d(Y/Z)
    return torch.cat((torch.addcmul(fx * gx, skew, gy), fy * gy), dim=1)


def slices(frame: Frame, radius: Tensor, sampling: SliceSampling, ops: Ops,
           rows: tuple[int, int] | None = None) -> Iterator[tuple[int, Slice]]:
    """The ``sampling.slice_count`` slices of every pixel of a band, one at a time (memory: one slice).

    Slice ``s`` of ``S`` is rotated by ``psi = pi (s + xi) / S`` about ``v`` from a per-pixel
    frame, with ``xi`` the pixel's interleaved gradient noise (Jimenez 2014) for ``seed``: the
    slices are stratified over the half turn (a slice covers both sides).

    Args:
        frame: the views; radius: ``(B,)`` world radius; ops: the operator set.
        rows: ``(start, stop)`` output rows (one of :func:`~ssao_torch.methods.bands.over_bands`' bands); None = all.
            The noise is that of the whole image, so bands give the image's own values.

    Yields:
        ``(s, Slice)`` with tensors ``(B, ., stop - start, W)``.
    """
    b, _, h, w = frame.shape
    r0, r1 = (0, h) if rows is None else rows
    dtype, device = frame.depth.dtype, frame.depth.device
    points = frame.points[:, :, r0:r1]  # (B, 3, h', W)
    # The pixel's ray K^-1 (u, v, 1), affine in the pixel: the taps of every slice step along it.
    k_inv = frame.k_inv.view(-1, 3, 3, 1, 1, 1)  # (B, 3, 3, 1, 1, 1)
    u = torch.arange(w, dtype=dtype, device=device).view(1, 1, 1, w)
    v = torch.arange(r0, r1, dtype=dtype, device=device).view(1, 1, r1 - r0, 1)
    rx, ry = (k_inv[:, i, 0] * u + k_inv[:, i, 1] * v + k_inv[:, i, 2] for i in (0, 1))  # (B, 1, h', W) each
    vx, vy, vz = view_vectors((rx, ry), frame.orthographic)  # (B, 1, h', W) each
    view = torch.cat((vx, vy, vz), dim=1)  # (B, 3, h', W)
    # A right-handed orthonormal frame (t1, t2, v): t1 is the x axis made perpendicular to v,
    # x - (x . v) v = (1 - vx^2, -vx vy, -vx vz) of length sqrt(1 - vx^2), and t2 = v x t1 =
    # (0, vz, -vy) / sqrt(1 - vx^2) (v is never parallel to x for a point in front of a
    # camera with a finite field of view).
    q = 1.0 - vx * vx
    inv = torch.rsqrt(q.clamp_min(1e-30))
    neg_vx = -vx * inv
    t1 = (q * inv, neg_vx * vy, neg_vx * vz)
    t2 = (vz * inv, -vy * inv)  # its y and z (its x is 0)
    nx, ny, nz = (c.unsqueeze(1) for c in frame.normals[:, :, r0:r1].unbind(1))  # (B, 1, h', W) each
    # The normal in the frame: N . v, and N . t1 = (nx - vx (N . v)) / |.|, N . t2 = (ny vz - nz vy) / |.|.
    n_v = torch.addcmul(torch.addcmul(nx * vx, ny, vy), nz, vz)  # (B, 1, h', W)
    n_t1 = torch.addcmul(nx, vx, n_v, value=-1.0) * inv
    n_t2 = torch.addcmul(ny * vz, nz, vy, value=-1.0) * inv
    xi = interleaved_gradient_noise(h, w, seed=sampling.seed, dtype=dtype, device=device, rows=(r0, r1))  # (1, h', W)
    radius = radius.view(-1, 1, 1, 1)
    max_px = sampling.max_radius_fraction * max(h, w)
    count = sampling.slice_count
    for s in range(count):
        psi = (s + xi.unsqueeze(0)) * (math.pi / count)  # (1, 1, h', W)
        c, sn = torch.cos(psi), torch.sin(psi)
        d = (c * t1[0], torch.addcmul(c * t1[1], sn, t2[0]), torch.addcmul(c * t1[2], sn, t2[1]))  # (B, 1, h', W) each
        velocity = _screen_velocity(points, d, (rx, ry), frame.K, frame.orthographic)  # (B, 2, h', W)
        gu, gv = velocity[:, 0:1], velocity[:, 1:2]
        speed = torch.sqrt(torch.addcmul(gu * gu, gv, gv)).clamp_min(1e-12)  # (B, 1, h', W) px per unit
        wanted_px = sampling.search_scale * radius * speed  # (B, 1, h', W)
        # min(wanted, max_px) = max_px - relu(max_px - wanted): smooth in soft mode.
        radius_px = max_px - ops.relu(max_px - wanted_px, scale=max_px)
        # The normal projected into the slice plane (spanned by the orthonormal d and v) has
        # components N . d and N . v: its angle from v and its length follow directly.
        n_d = torch.addcmul(c * n_t1, sn, n_t2)  # (B, 1, h', W)
        # pn . v = N . v > 0 for a normal facing the camera, so n lies in (-pi/2, pi/2).
        n = torch.atan2(n_d, n_v)  # (B, 1, h', W)
        length = torch.sqrt(torch.addcmul(n_v * n_v, n_d, n_d).clamp_min(1e-30))  # (B, 1, h', W)
        yield s, Slice(rows=(r0, r1), points=points, view=view, direction=torch.cat(d, dim=1),
                       screen=(velocity / speed).permute(0, 2, 3, 1), radius_px=radius_px, normal_angle=n,
                       normal_length=length, rays=(rx, ry))


def projections(parts, d: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
    """``x . d`` and ``x . v`` of view-space vectors ``x`` given by components.

    Args:
        parts: ``(x, y, z)``, tensors ``(..., B, T, H, W)``; d, v: ``(B, 3, H, W)`` a
            slice's :attr:`Slice.direction` and :attr:`Slice.view`.

    Returns:
        ``(..., B, T, H, W)`` each.
    """
    x, y, z = parts
    along_d = torch.addcmul(torch.addcmul(x * d[:, 0:1], y, d[:, 1:2]), z, d[:, 2:3])
    along_v = torch.addcmul(torch.addcmul(x * v[:, 0:1], y, v[:, 1:2]), z, v[:, 2:3])
    return along_d, along_v
