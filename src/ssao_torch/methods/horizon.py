"""Slices, steps and horizons: the screen-space sampling that ``"gtao"`` and ``"bitmask"`` share.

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

This module computes, per slice, everything the two methods share: the slice frame, the
screen direction and search radius, the taps and their weights (falloff, screen edge,
background), the horizon angle of a view-space offset, and the closed-form arc integral.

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
from functools import cached_property
from typing import ClassVar, Iterator

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import interleaved_gradient_noise, pixel_noise
from ..ops import Ops
from ..sampling import fast_row_chunks, get_memory_budget, row_chunks, sample_lines, sample_offsets
from ..settings import setting
from .common import DENOISE_RANGE, SEED_RANGE, CommonSettings

__all__ = [
    "QUALITY_PRESETS",
    "HorizonSettings",
    "Slice",
    "SliceTaps",
    "slices",
    "slice_taps",
    "horizon_angle",
    "arc_integral",
    "falloff_weight",
    "tap_weight",
    "COUNT_RANGE",
    "tap_image",
    "step_jitter",
    "view_vectors",
    "over_bands",
    "band_bytes",
    "GRAPH_FACTOR",
    "occluder_in_ball",
    "OccluderSpan",
    "projections",
]

#: ``quality`` name -> (slices, steps per side). ``"low"`` to ``"ultra"`` are XeGTAO's
#: presets (XeGTAO.h, Strugar & McCalla 2021), meant for a spatio-temporal denoiser after
#: them; ``"fast"`` (the default of ``"gtao"``) and ``"accurate"`` (the default of
#: ``"bitmask"``) are this library's, chosen against the references (see the settings
#: classes).
QUALITY_PRESETS: dict[str, tuple[int, int]] = {
    "low": (1, 2),
    "medium": (2, 2),
    "high": (3, 3),
    "ultra": (9, 3),
    "fast": (1, 4),
    "accurate": (8, 8),
}

#: accepted slice and step counts
COUNT_RANGE = (1, 1024)

_GOLDEN = 0.6180339887498949  # R1 sequence step (Roberts 2018), decorrelates step jitter
#: An autograd graph up to this many times the memory budget is kept whole (the fastest
#: backward); a larger one is cut into checkpointed bands (:func:`over_bands`).
GRAPH_FACTOR = 16
_SLICE_FLOATS = 48  # floats per pixel a slice keeps besides its taps (frame, angles, screen)
_TAP_FLOATS = 16  # floats per tap candidate inside slice_taps (screen offsets, reads, rays, view-space offsets, masks)
_EDGE_GAP = 0.5  # radii: candidates further apart straddle a depth edge (0.1: -0.3 dB, 0.25: -0.15 dB on 4 scenes)
_ON_TEXEL = 1e-6  # pixels: a tap exactly on an outermost texel centre is on screen
_MIN_REACH = 0.01  # pixels: a tap nearer to the pixel is ignored (its float32 offset is rounding noise)


def _is_plain(x, value: float) -> bool:
    """``x`` is the plain number ``value`` (a tensor setting is never skipped)."""
    return not isinstance(x, Tensor) and float(x) == value


@dataclass(frozen=True)
class HorizonSettings(CommonSettings):
    """Sampling settings shared by ``"gtao"`` and ``"bitmask"`` (plus :class:`CommonSettings`).

    Each method's class re-declares the fields whose tuned default differs. How each default
    was chosen, and the alternatives measured, are in docs/TUNING.md.

    Attributes:
        quality: a key of :data:`QUALITY_PRESETS` giving (slices, steps); XeGTAO's
            ``"low"`` 1x2, ``"medium"`` 2x2, ``"high"`` 3x3, ``"ultra"`` 9x3, and this
            library's ``"fast"`` 1x4 and ``"accurate"`` 8x8 (default here).
        slices: number of slices, an int in [1, 1024], overriding the preset; None = the preset's.
        steps: taps per side of a slice, an int in [1, 1024], overriding the preset; None =
            the preset's.
        falloff: fraction of the radius over which a tap's weight fades linearly from 1 (at
            ``(1 - falloff) * radius``) to 0 (at ``radius``); in [0, 1], 0 = a hard cutoff
            (a tensor must be > 0). Learnable. Default 0: the reference's rays stop at the
            radius (XeGTAO's 0.615 suits its denoiser).
        search_scale: screen search radius in units of the radius projected at the pixel; in
            (0, 8]. Default 1 (XeGTAO's choice before its radius multiplier; larger values
            thin the taps out).
        sample_power: tap distribution exponent: step ``j`` of ``steps`` lies at
            ``((j + jitter) / steps) ** sample_power`` of the search radius; in (0, 8].
            Learnable. Default 1 (XeGTAO's "SampleDistributionPower" is 2).
        intensity: visibility = 1 - intensity * estimated occlusion; in [0, 100], 1 = the
            physical estimate. Learnable.
        max_radius_fraction: largest screen search radius as a fraction of the larger image
            side; in (0, 4]. Default 0.5 (a sanity bound).
        seed: seed of the per-pixel slice rotation and step jitter, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, but default 2 (XeGTAO also follows its
            slices with a spatial denoiser; ``python benchmarks/denoise_defaults.py``
            compares radii). ``"gtao"`` redeclares it.
        nearest_texel: True (default here): each tap also reads the depth at its nearest
            texel and, across a depth edge, keeps the candidate that occludes less (see
            :class:`SliceTaps`); False: the bilinear depth only, about half the time
            (``python benchmarks/gtao_defaults.py``).

    Soft-mode temperature (``DEFAULT_TEMPERATURE`` 0.02): dimensionless; angles are compared
    in radians, distances in units of ``radius``, screen margins in units of the screen
    search radius, texel snapping in pixels, the background mask as a fraction.
    """

    quality: str = setting("accurate", kind=str, choices=tuple(QUALITY_PRESETS), doc="(slices, steps) preset")
    slices: int | None = setting(None, kind=int, range=COUNT_RANGE, optional=True, doc="slices per pixel")
    steps: int | None = setting(None, kind=int, range=COUNT_RANGE, optional=True, doc="taps per side of a slice")
    falloff: float | Tensor = setting(0.0, kind=float, range=(0.0, 1.0), learnable=True,
                                      doc="fraction of the radius of the linear fade")
    search_scale: float = setting(1.0, kind=float, range=(0.0, 8.0), open_low=True,
                                  doc="screen search radius, projected radii")
    sample_power: float | Tensor = setting(1.0, kind=float, range=(0.0, 8.0), open_low=True, learnable=True,
                                           doc="tap distribution exponent")
    intensity: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                        doc="occlusion multiplier")
    max_radius_fraction: float = setting(0.5, kind=float, range=(0.0, 4.0), open_low=True,
                                         doc="largest screen radius, fraction of the larger image side")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")
    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    nearest_texel: bool = setting(True, kind=bool, doc="also read each tap's nearest texel")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.falloff, Tensor) and not bool((self.falloff > 0).all()):
            # the linear fade divides by a tensor falloff; a plain 0 selects the hard cut
            raise ValueError(f"falloff given as a tensor must be in (0, 1], got {self.falloff.detach().min().item()!r}")

    @property
    def slice_count(self) -> int:
        """Slices used: ``slices`` or the preset's."""
        return self.slices if self.slices is not None else QUALITY_PRESETS[self.quality][0]

    @property
    def candidate_count(self) -> int:
        """Depth candidates per tap: 2 with ``nearest_texel``, else 1."""
        return 2 if self.nearest_texel else 1

    @property
    def step_count(self) -> int:
        """Taps per side used: ``steps`` or the preset's."""
        return self.steps if self.steps is not None else QUALITY_PRESETS[self.quality][1]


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


def slices(frame: Frame, radius: Tensor, settings: HorizonSettings, ops: Ops,
           rows: tuple[int, int] | None = None) -> Iterator[tuple[int, Slice]]:
    """The ``settings.slice_count`` slices of every pixel of a band, one at a time (memory: one slice).

    Slice ``s`` of ``S`` is rotated by ``psi = pi (s + xi) / S`` about ``v`` from a per-pixel
    frame, with ``xi`` the pixel's interleaved gradient noise (Jimenez 2014) for ``seed``: the
    slices are stratified over the half turn (a slice covers both sides).

    Args:
        frame: the views; radius: ``(B,)`` world radius; ops: the operator set.
        rows: ``(start, stop)`` output rows (one of :func:`over_bands`' bands); None = all.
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
    xi = interleaved_gradient_noise(h, w, seed=settings.seed, dtype=dtype, device=device, rows=(r0, r1))  # (1, h', W)
    radius = radius.view(-1, 1, 1, 1)
    max_px = settings.max_radius_fraction * max(h, w)
    count = settings.slice_count
    for s in range(count):
        psi = (s + xi.unsqueeze(0)) * (math.pi / count)  # (1, 1, h', W)
        c, sn = torch.cos(psi), torch.sin(psi)
        d = (c * t1[0], torch.addcmul(c * t1[1], sn, t2[0]), torch.addcmul(c * t1[2], sn, t2[1]))  # (B, 1, h', W) each
        velocity = _screen_velocity(points, d, (rx, ry), frame.K, frame.orthographic)  # (B, 2, h', W)
        gu, gv = velocity[:, 0:1], velocity[:, 1:2]
        speed = torch.sqrt(torch.addcmul(gu * gu, gv, gv)).clamp_min(1e-12)  # (B, 1, h', W) px per unit
        wanted_px = settings.search_scale * radius * speed  # (B, 1, h', W)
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


def band_bytes(frame: Frame, settings: HorizonSettings, per_pixel: int = 3, graph: bool = False) -> int:
    """Estimated bytes per output row of one band: a slice and all its taps (forward), or
    every slice's (``graph``: what autograd keeps for the backward pass).

    Args:
        frame: the views; settings: the sampling; per_pixel: as :func:`slice_taps`'.
    """
    b, _, _, w = frame.shape
    candidates = settings.candidate_count
    floats = _SLICE_FLOATS + 2 * candidates * settings.step_count * (_TAP_FLOATS + per_pixel)
    if graph:
        floats *= settings.slice_count
    return b * w * floats * frame.depth.element_size()


def over_bands(frame: Frame, radius: Tensor, settings: HorizonSettings, ops: Ops, band, per_pixel: int = 3):
    """Run ``band(rows)`` over bands of output rows sized to the memory budget and join them.

    The bands' results are those of the whole image (every band reads the whole frame), so
    this changes memory, not values. When autograd records the call and the whole image's
    graph would exceed :data:`GRAPH_FACTOR` times the budget
    (:func:`~ssao_torch.sampling.get_memory_budget`; 4 GiB at the default), bands whose
    graph fits the budget are each checkpointed (``torch.utils.checkpoint``): their
    intermediates are recomputed during the backward pass instead of kept, so backward memory grows with the budget, not with the
    image, for about one more forward pass of time. Measured with
    ``python -m benchmarks.probe --method gtao --height 192 --width 256 --backward
    --memory-budget MIB`` (soft forward + backward, peak resident memory, torch included):
    3204 MiB with the whole graph kept (MIB = 1048576), 747 MiB with checkpointed bands at
    64, 781 at 16 (the rest is the frame and allocator noise of about 20 %). Checkpointing
    every graph over the default 256 MiB raised soft forward + backward from about 2.9 to
    4.7 times the soft forward (``ssao-torch bench``, row 6), hence the factor: a graph of
    a few GiB is kept whole, a larger one is bounded.

    Args:
        frame, radius, settings, ops: the method's (read to see whether autograd records);
        per_pixel: as :func:`slice_taps`'.
        band: ``rows -> Tensor`` or a tuple of tensors, each ``(B, C, stop - start, W)``.

    Returns:
        ``band``'s results for all rows, joined along the rows: ``(B, C, H, W)`` each.
    """
    h = frame.shape[2]
    inputs = (frame.points, frame.normals, frame.K, radius, ops.temperature, *vars(settings).values())
    recorded = torch.is_grad_enabled() and any(isinstance(t, Tensor) and t.requires_grad for t in inputs)
    graph_rows = band_bytes(frame, settings, per_pixel, graph=True)
    budget = get_memory_budget()
    if recorded and graph_rows * h > GRAPH_FACTOR * budget:
        chunks = row_chunks(h, graph_rows, budget)
        parts = [torch.utils.checkpoint.checkpoint(band, rows, use_reentrant=False) for rows in chunks]
    else:
        chunks = fast_row_chunks(h, band_bytes(frame, settings, per_pixel))
        parts = [band(rows) for rows in chunks]
    if isinstance(parts[0], Tensor):
        return torch.cat(parts, dim=2)
    return tuple(torch.cat(p, dim=2) for p in zip(*parts))


@dataclass(frozen=True)
class SliceTaps:
    """A chunk of taps of one slice: ``T = 2 k`` taps, the ``k`` steps on the positive side
    (towards ``d``) first, then the same steps on the negative side. A tap is a point of the
    slice's screen line; its surface point lies on that position's eye ray at the depth read
    there, so it lies on the slice plane. Each tap has ``C`` candidates (index 0: the
    bilinear depth; with ``nearest_texel``, index 1: the nearest texel's depth across a depth
    edge, the bilinear one again elsewhere). A method takes, per tap, the candidate that
    occludes less: across a depth edge the bilinear depth is a fictitious blend of the two
    surfaces, in front of the far one, while on a smooth surface it is exact and the nearest
    texel's depth (a staircase) errs towards occlusion.

    ``H`` below is the height of the slice's band of rows.

    Attributes:
        parts: ``(dx, dy, dz)``, each ``(C, B, T, H, W)``: the view-space offset from the
            point to each candidate's surface point, by components.
        dist2: ``(C, B, T, H, W)`` its squared length (> 0).
        terms: the factors of the taps' weight, ``(a, b, scale)`` terms whose ``ops.step(a -
            b, scale)`` is 1 on screen and on a foreground pixel (:attr:`weight`).
        ops: the operator set the weight is made with.
        rays: ``(rx, ry)``, each ``(B, T, H, W)``: the x and y components of the tap's eye
            ray ``K^-1 (u, v, 1)`` (every candidate of a tap lies on it), or None for an
            orthographic camera (whose rays are ``+z``).
    """

    parts: tuple[Tensor, Tensor, Tensor]
    dist2: Tensor
    terms: tuple[tuple[Tensor | float, Tensor | float, Tensor | float], ...]
    ops: Ops
    rays: tuple[Tensor, Tensor] | None

    @cached_property
    def weight(self) -> Tensor:
        """``(C, B, T, H, W)`` in [0, 1]: on screen, on a foreground pixel (no falloff)."""
        return self.ops.steps(*self.terms)

    def weight_with(self, *terms: tuple[Tensor | float, Tensor | float, Tensor | float]) -> Tensor:
        """:attr:`weight` times ``ops.step(a - b, scale)`` of more ``(a, b, scale)`` terms; in
        hard mode one mask (:meth:`~ssao_torch.ops.Ops.steps`)."""
        return self.ops.steps(*self.terms, *terms)

    @cached_property
    def ray_length(self) -> Tensor | float:
        """``(B, T, H, W)``: distance along the tap's eye ray per unit of view-space z,
        ``|(rx, ry, 1)|`` (1.0 orthographic)."""
        if self.rays is None:
            return 1.0
        rx, ry = self.rays
        return torch.sqrt(torch.addcmul(rx * rx, ry, ry) + 1.0)

    @cached_property
    def ray(self) -> tuple[Tensor | float, Tensor | float, Tensor | float]:
        """``(ux, uy, uz)``, each ``(B, T, H, W)``: the unit direction of the tap's eye ray,
        away from the camera (``(0, 0, 1)`` orthographic)."""
        if self.rays is None:
            return 0.0, 0.0, 1.0
        inv = 1.0 / self.ray_length
        return self.rays[0] * inv, self.rays[1] * inv, inv

    @property
    def half(self) -> int:
        """``k``: taps per side in this chunk."""
        return self.dist2.shape[2] // 2

    @property
    def side(self) -> Tensor:
        """``(1, T, 1, 1)``: +1 for the first ``k`` taps, -1 for the others."""
        k = self.half
        return torch.cat((torch.ones(k), -torch.ones(k))).to(self.dist2).view(1, 2 * k, 1, 1)


def _step_fractions(settings: HorizonSettings, s: int, steps: range, jitter: Tensor) -> Tensor:
    """``(1, k, H, W)`` stratified tap positions ``(j + frac(jitter + R1(j, s))) / steps`` in (0, 1)."""
    count = settings.step_count
    j = torch.tensor(list(steps), dtype=jitter.dtype, device=jitter.device).view(1, -1, 1, 1)
    offset = torch.frac(jitter.unsqueeze(0) + _GOLDEN * (s + count * j))  # (1, k, H, W)
    return (j + offset) / count


def _exits(u: Tensor, su: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """Pixels along ``+su`` and ``-su`` (a screen direction component) from texel coordinate
    ``u`` to the outermost texel centre, ``0`` or ``size - 1``, each moves towards, plus
    :data:`_ON_TEXEL`; about 1e6 px or more where ``su = 0``."""
    scale = 1.0 / su.abs().clamp_min(1e-12)
    up, down = ((size - 1) - u + _ON_TEXEL) * scale, (u + _ON_TEXEL) * scale  # towards size - 1, towards 0
    forward = su > 0
    return torch.where(forward, up, down), torch.where(forward, down, up)


def line_geometry(frame: Frame, sl: Slice) -> tuple[Tensor, ...]:
    """Per pixel of a slice's band, what every tap along its screen line shares.

    A tap ``t`` pixels along the unit screen direction ``(su, sv)`` has the pixel's ray
    ``K^-1 (u, v, 1)`` plus ``t`` times its derivative (the ray is affine in the pixel).

    Returns:
        ``drx, dry``: ``(B, 1, H, W)`` the change of the ray's x and y components
        (:attr:`Slice.rays`) per pixel along the line (perspective: the point is ``z (rx, ry,
        1)``; orthographic: ``(rx, ry, z)``); ``exit_pos, exit_neg``: ``(B, 1, H, W)`` pixels from the pixel to
        the rectangle of texel centres along ``+-(su, sv)``; ``centre``: ``(B, 1, H, W)``
        pixels after which a tap's nearest texel is no longer the pixel itself.
    """
    _, _, h, w = frame.shape
    r0, r1 = sl.rows
    dtype, device = frame.points.dtype, frame.points.device
    u = torch.arange(w, dtype=dtype, device=device).view(1, 1, 1, w)
    v = torch.arange(r0, r1, dtype=dtype, device=device).view(1, 1, r1 - r0, 1)
    su, sv = sl.screen[..., 0].unsqueeze(1), sl.screen[..., 1].unsqueeze(1)  # (B, 1, H, W)
    kinv = frame.k_inv.view(-1, 3, 3, 1, 1, 1)  # (B, 3, 3, 1, 1, 1)
    drx = kinv[:, 0, 0] * su + kinv[:, 0, 1] * sv
    dry = kinv[:, 1, 0] * su + kinv[:, 1, 1] * sv
    (u_pos, u_neg), (v_pos, v_neg) = _exits(u, su, w), _exits(v, sv, h)
    exit_pos, exit_neg = torch.minimum(u_pos, v_pos), torch.minimum(u_neg, v_neg)
    centre = 0.5 / torch.maximum(su.abs(), sv.abs())  # max(|su|, |sv|) >= 1/sqrt(2)
    return drx, dry, exit_pos, exit_neg, centre


def slice_taps(frame: Frame, sl: Slice, s: int, radius: Tensor, settings: HorizonSettings, ops: Ops,
               image: Tensor, jitter: Tensor, per_pixel: int = 3) -> Iterator[SliceTaps]:
    """The taps of slice ``s`` along its screen line, for the slice's band of rows, in
    chunks of steps that fit the memory budget.

    Step ``j`` lies ``((j + jitter_j) / steps) ** sample_power * radius_px`` pixels from the
    pixel on both sides (bilinear taps below a pixel still see the neighbouring texels).
    Each tap reads the depth and the foreground mask there (:func:`tap_image`), bilinearly
    and, with ``nearest_texel``, at the nearest texel, and places its surface point on its
    own eye ray at that depth. Taps read the whole image, whatever the band.

    Args:
        frame: the views; sl: the slice (its ``rows`` are the band); s: its index;
        radius: ``(B,)`` world radius; settings, ops: as the method's.
        image: ``(B, 2, H, W)`` depth and foreground mask (:func:`tap_image`).
        jitter: ``(1, h, W)`` per-pixel step jitter in [0, 1) of the band's rows
            (:func:`step_jitter` with the slice's ``rows``).
        per_pixel: how many tensors of a tap candidate's size the caller keeps per tap
            candidate (chunk sizing).

    Yields:
        :class:`SliceTaps` chunks covering every step, tensors over the band's rows.
    """
    b, _, h, w = frame.shape
    r0, r1 = sl.rows
    count = settings.step_count
    candidates = settings.candidate_count
    radius = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    per_step = 2 * candidates * b * (r1 - r0) * w * (_TAP_FLOATS + per_pixel) * image.element_size()
    chunk = max(1, get_memory_budget() // per_step)
    rx0, ry0 = sl.rays
    drx, dry, exit_pos, exit_neg, centre = line_geometry(frame, sl)
    neg_px, neg_py, neg_pz = (-c.unsqueeze(1) for c in sl.points.unbind(1))  # (B, 1, h, W) each
    line = (sl.screen[..., 0].unsqueeze(1), sl.screen[..., 1].unsqueeze(1))  # (B, 1, h, W) each
    exits = torch.cat((exit_pos, exit_neg), dim=1).unsqueeze(2)  # (B, 2, 1, h, W): per side
    sides = torch.tensor([1.0, -1.0], dtype=image.dtype, device=image.device).view(1, 2, 1, 1, 1)
    for start in range(0, count, chunk):
        steps = range(start, min(count, start + chunk))
        frac = _step_fractions(settings, s, steps, jitter)  # (1, k, h, W)
        reach = (frac if _is_plain(settings.sample_power, 1.0) else frac ** settings.sample_power) * sl.radius_px  # (B, k, h, W)
        dist = (sides * reach.unsqueeze(1)).flatten(1, 2)  # (B, T, h, W) signed pixels along the line
        taps = sample_lines(image, line, dist, rows=(r0, r1), reach=sl.radius_px)  # (B, T, 2, h, W)
        rx = torch.addcmul(rx0, dist, drx)  # (B, T, h, W): the tap's ray
        ry = torch.addcmul(ry0, dist, dry)
        z, fg = taps[:, :, 0], taps[:, :, 1]  # (B, T, h, W)
        # A tap (almost) on the pixel itself tells nothing, and its offset is rounding noise
        # (about 1e-7 |p| in float32, the pixel's point and the tap's ray being computed
        # differently), or 0, where norms and angles have no derivative: its surface point is
        # moved along its ray 2 radii behind the pixel's depth, without a gradient to the
        # depth read (it cannot occlude: it lies beyond the radius).
        near = (reach < _MIN_REACH).unsqueeze(1)  # (B, 1, k, h, W): on both sides
        z = torch.where(near, (2.0 * radius - neg_pz).detach().unsqueeze(1), z.unflatten(1, (2, -1))).flatten(1, 2)
        if candidates == 2:
            # The nearest texel: floor + [frac > 1/2], read at its centre; in soft mode a smooth
            # step of the fraction (pixels), rescaled to go exactly from 0 to 1 so that it is
            # continuous at integers (and the read moves smoothly between texels).
            offsets = dist.unsqueeze(-1) * sl.screen.unsqueeze(1)  # (B, T, h, W, 2)
            whole = torch.floor(offsets)
            ends = ops.step(torch.tensor([-0.5, 0.5], dtype=offsets.dtype, device=offsets.device))
            nearest = whole + (ops.step(offsets - whole - 0.5) - ends[0]) / (ends[1] - ends[0])  # (B, T, h, W, 2)
            snapped = sample_offsets(image, nearest, rows=(r0, r1))  # (B, T, 2, h, W)
            zn, fgn = snapped[:, :, 0], snapped[:, :, 1]
            # The nearest texel counts only when it is not the pixel itself (it tells nothing)
            # and across a depth edge: its surface point further than EDGE_GAP radii from the
            # bilinear one (both on the tap's ray).
            away = ops.step(reach - centre)  # (B, k, h, W), in pixels
            away = torch.cat((away, away), dim=1)  # (B, T, h, W)
            ray2 = 1.0 if frame.orthographic else torch.addcmul(rx * rx, ry, ry) + 1.0
            gap = torch.sqrt((zn - z) ** 2 * ray2 + (1e-12 * radius) ** 2)  # no infinite slope at gap 0
            use = away * ops.step(gap - _EDGE_GAP * radius, scale=radius)  # (B, T, h, W)
            z = torch.stack((z, z + use * (zn - z)))  # (2, B, T, h, W)
            fg = torch.stack((fg, fg + use * (fgn - fg)))
        else:
            z, fg = z.unsqueeze(0), fg.unsqueeze(0)  # (1, B, T, h, W)
        if frame.orthographic:
            dx, dy = (rx + neg_px).expand_as(z), (ry + neg_py).expand_as(z)
        else:
            dx, dy = torch.addcmul(neg_px, z, rx), torch.addcmul(neg_py, z, ry)  # (C, B, T, h, W)
        dz = z + neg_pz
        dist2 = torch.addcmul(torch.addcmul(dx * dx, dy, dy), dz, dz)  # (C, B, T, h, W)
        # On screen: not beyond the outermost texel centres along the line (there the
        # clamped lookup reads the border's surface, off the slice).
        margin = (exits - reach.unsqueeze(1)).flatten(1, 2)  # (B, T, h, W) pixels
        terms = ((margin, 0.0, sl.radius_px), (fg, 0.5, 1.0))  # on screen, on a foreground pixel
        yield SliceTaps(parts=(dx, dy, dz), dist2=dist2, terms=terms, ops=ops,
                        rays=None if frame.orthographic else (rx, ry))


def _smooth_min(a: Tensor, b: Tensor, ops: Ops, scale: Tensor) -> Tensor:
    """``min(a, b) = a - relu(a - b)``: smooth in soft mode (``scale`` in scene units)."""
    return a - ops.relu(a - b, scale=scale)


@dataclass(frozen=True)
class OccluderSpan:
    """The part inside the ball of each tap's occluder (:func:`occluder_in_ball`), by its
    projections on the slice's ``d`` and ``v``; every tensor ``(C, B, T, H, W)``.

    Attributes:
        front_d, front_v: ``front . d`` and ``front . v``, with ``front`` the offset from the
            point to the first point of the occluder inside the ball (outside it: near the
            occluder's nearest point).
        back_d, back_v: the same for the last point inside the ball.
        front_dist2: ``|front|^2``.
        near: the distance from the point to the occluder (``>= radius``: it misses the ball).
    """

    front_d: Tensor
    front_v: Tensor
    back_d: Tensor
    back_v: Tensor
    front_dist2: Tensor
    near: Tensor


def projections(parts, sl: Slice) -> tuple[Tensor, Tensor]:
    """``x . d`` and ``x . v`` of view-space vectors ``x`` given by components.

    Args:
        parts: ``(x, y, z)``, tensors ``(..., B, T, H, W)``; sl: the slice.

    Returns:
        ``(..., B, T, H, W)`` each.
    """
    x, y, z = parts
    d, v = sl.direction, sl.view  # (B, 3, H, W)
    along_d = torch.addcmul(torch.addcmul(x * d[:, 0:1], y, d[:, 1:2]), z, d[:, 2:3])
    along_v = torch.addcmul(torch.addcmul(x * v[:, 0:1], y, v[:, 1:2]), z, v[:, 2:3])
    return along_d, along_v


def occluder_in_ball(sl: Slice, taps: SliceTaps, radius: Tensor, ops: Ops,
                     thickness: Tensor | None) -> OccluderSpan:
    """The part inside the ball of ``radius`` of each tap's occluder: the segment from the
    tap's surface point along its own eye ray, ``thickness`` deep in view-space z (the solid
    a depth buffer with that thickness describes), or unbounded (``thickness=None``, the
    infinite-thickness height field's solid).

    With the segment ``surface + t ray`` (``ray`` the unit eye ray, :attr:`SliceTaps.ray`),
    ``t`` in ``[0, length]``, and ``entry, exit = -along -+ root`` where it crosses the
    sphere, the part inside is ``t`` in ``[max(0, entry), min(length, exit)]``; the nearest
    point to the pixel's point is at ``t = clamp(-along, 0, length)``. Minima and maxima are
    smooth in soft mode. Everything is computed from projections (``delta . ray``,
    ``delta . d``, ``ray . d``, ...), not from the 3-vectors.

    Args:
        sl: the slice (its band's frame); taps: a chunk of its taps; radius: ``(B,)``; ops:
            the operator set.
        thickness: ``(B, 1, 1, 1)`` scene units of view-space z, or None (unbounded).

    Returns:
        An :class:`OccluderSpan`.
    """
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    dx, dy, dz = taps.parts  # (C, B, T, H, W) each
    ux, uy, uz = taps.ray  # (B, T, H, W) each, or numbers
    along = dz if taps.rays is None else torch.addcmul(torch.addcmul(dx * ux, dy, uy), dz, uz)  # delta . ray
    dist2 = taps.dist2  # (C, B, T, H, W)
    disc = ops.relu(along * along - dist2 + r * r, scale=r * r)
    root = torch.sqrt(disc.clamp_min(1e-30))  # (C, B, T, H, W)
    end_t = ops.relu(root - along, scale=r)  # the exit, >= 0
    near_t = ops.relu(-along, scale=r)
    if thickness is not None:
        length = thickness * taps.ray_length  # (B, T, H, W): the segment's length along the ray
        end_t = _smooth_min(length, end_t, ops, r)  # min(length, exit)
        near_t = _smooth_min(length, near_t, ops, r)
    begin_t = _smooth_min(end_t, ops.relu(-along - root, scale=r), ops, r)  # max(0, entry), <= end
    delta_d, delta_v = projections(taps.parts, sl)  # (C, B, T, H, W)
    if taps.rays is None:  # orthographic: the ray is +z
        ray_d, ray_v = sl.direction[:, 2:3], sl.view[:, 2:3]  # (B, 1, H, W)
    else:
        ray_d, ray_v = projections(taps.ray, sl)  # (B, T, H, W)
    return OccluderSpan(
        front_d=torch.addcmul(delta_d, begin_t, ray_d), front_v=torch.addcmul(delta_v, begin_t, ray_v),
        back_d=torch.addcmul(delta_d, end_t, ray_d), back_v=torch.addcmul(delta_v, end_t, ray_v),
        front_dist2=dist2 + begin_t * (2.0 * along + begin_t),
        near=torch.sqrt((dist2 + near_t * (2.0 * along + near_t)).clamp_min(1e-30)),
    )


def tap_image(frame: Frame) -> Tensor:
    """``(B, 2, H, W)``: the depth and the foreground mask, sampled together."""
    return torch.cat((frame.depth, frame.valid.to(frame.depth.dtype)), dim=1)


def step_jitter(frame: Frame, settings: HorizonSettings, rows: tuple[int, int] | None = None) -> Tensor:
    """``(1, H, W)`` white per-pixel noise in [0, 1) for the step jitter (``seed``); with
    ``rows = (start, stop)`` those rows only, ``(1, stop - start, W)``."""
    _, _, h, w = frame.shape
    return pixel_noise(h, w, seed=settings.seed, dtype=frame.depth.dtype, device=frame.depth.device, rows=rows)


def horizon_angle(along_d: Tensor, along_v: Tensor, side: Tensor | float) -> Tensor:
    """Signed angle (radians) from ``v`` of view-space offsets on a given side of the slice.

    The angle is ``side * atan2(|delta . d|, delta . v)``: a tap belongs to the side it was
    taken on, so that the angle is continuous (no branch cut at ``-v``) even for a tap off
    the slice plane or clamped at the screen's border.

    Args:
        along_d, along_v: ``(..., B, T, H, W)`` the offsets' ``delta . d`` and ``delta . v``
            (:func:`projections`; their component off the slice plane is ignored);
        side: ``(1, T, 1, 1)`` +1 or -1 per tap (:attr:`SliceTaps.side`), or a number.

    Returns:
        ``(..., B, T, H, W)`` in [-pi, pi].
    """
    return side * torch.atan2(along_d.abs(), along_v)


def falloff_weight(distance: Tensor, radius: Tensor, settings: HorizonSettings, ops: Ops) -> Tensor:
    """Weight of a tap at view-space ``distance``: 1 within ``(1 - falloff) radius``, linear to
    0 at ``radius`` (XeGTAO's "EffectFalloffRange"), a step at ``radius`` for falloff 0.

    Args:
        distance: ``(..., B, T, H, W)`` scene units; radius: ``(B,)``.

    Returns:
        ``(..., B, T, H, W)`` in [0, 1] (soft mode: smooth, about it).
    """
    inside = 1.0 - distance / radius.view(-1, 1, 1, 1)  # (..., B, T, H, W): 1 at the point, 0 at radius
    f = settings.falloff
    if _is_plain(f, 0.0):
        return ops.step(inside)
    return ops.clamp(inside, 0.0, f) / f


def tap_weight(taps: SliceTaps, distance: Tensor, radius: Tensor, settings: HorizonSettings, ops: Ops) -> Tensor:
    """``falloff_weight(distance, ...) * taps.weight``: ``(C, B, T, H, W)``.

    With ``falloff`` 0 the falloff is the step ``[distance < radius]`` (soft:
    ``sigmoid((radius - distance) / (tau radius))``, the same function as
    :func:`falloff_weight`'s), made in hard mode with the taps' own steps as one mask.
    """
    if _is_plain(settings.falloff, 0.0):
        r = radius.view(-1, 1, 1, 1)
        return taps.weight_with((r, distance, r))
    return falloff_weight(distance, radius, settings, ops) * taps.weight


def arc_integral(h: Tensor, n: Tensor) -> Tensor:
    """``int_0^h cos(theta - n) |sin theta| dtheta`` for ``h >= 0``, and the same integral
    from ``h`` to 0 for ``h <= 0`` (Jimenez et al. 2016, eq. 10): ``(cos n + 2 h sin n -
    cos(2 h - n)) / 4``. Both halves of an open hemisphere sum to 1 at ``n = 0``.

    Args:
        h, n: broadcastable tensors of angles in radians.
    """
    return (torch.cos(n) + 2.0 * h * torch.sin(n) - torch.cos(2.0 * h - n)) * 0.25
