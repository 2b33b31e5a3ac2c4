"""Taps: the points of a slice's screen line where the depth buffer is read, and their candidates.

Step ``j`` of a slice lies at a stratified, jittered fraction of the screen search radius on
both sides of the pixel; each tap reads the depth and the foreground mask there (bilinearly,
and with ``nearest_texel`` also at the nearest texel, XeGTAO's snapping; Strugar and McCalla
2021) and places its surface point on its own eye ray at that depth (see
:mod:`~ssao_torch.methods.slices` for why). Shared by ``"gtao"``, ``"bitmask"`` and
``"hbao"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator, TypeVar

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import pixel_noise
from ..ops import Ops
from ..sampling import get_memory_budget, sample_lines, sample_offsets
from ..settings import is_plain
from .depth_mip import depth_atlas, read_levels, snap_weight
from . import taps_native
from .slices import Slice, SliceSampling

__all__ = ["SliceTaps", "slice_taps", "line_geometry", "tap_image", "step_jitter", "TAP_FLOATS", "NATIVE_TAP_FLOATS", "recorded", "dot_view",
           "squared_length", "tap_source", "tap_floats", "MIP_FLOATS"]

_GOLDEN = 0.6180339887498949  # R1 sequence step (Roberts 2018), decorrelates step jitter
#: floats per tap candidate inside slice_taps (screen offsets, reads, rays, view-space offsets, masks)
TAP_FLOATS = 16
#: floats per tap candidate that the native kernel's outputs hold (:mod:`~ssao_torch.methods.taps_native`:
#: the offsets and the mask read per candidate, the margin and the ray per tap)
NATIVE_TAP_FLOATS = 6
#: floats more per tap candidate with ``mip`` (the taps' pixel coordinates, level, level
#: geometry and texel coordinates, and the second level's read in soft mode)
MIP_FLOATS = 12
_EDGE_GAP = 0.5  # radii: candidates further apart straddle a depth edge (docs/TUNING.md)
_ON_TEXEL = 1e-6  # pixels: a tap exactly on an outermost texel centre is on screen
_MIN_REACH = 0.01  # pixels: a tap nearer to the pixel is ignored (its float32 offset is rounding noise)


_T = TypeVar("_T")


def _cached(method: Callable[..., _T]) -> property:
    """A read-only attribute computed on first use and kept on the (frozen) instance:
    ``functools.cached_property`` without its lock, a lock being what ``torch.compile``
    cannot trace (Python 3.11's ``cached_property`` takes one)."""
    slot = "_cached_" + method.__name__

    def get(self) -> _T:
        kept = self.__dict__  # written directly: the instance is frozen
        if slot not in kept:
            kept[slot] = method(self)
        return kept[slot]

    get.__doc__ = method.__doc__
    return property(get)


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
        terms: the factors of the taps' weight, ``(a, b, scale)`` terms whose ``ops.step(a -
            b, scale)`` is 1 on screen and on a foreground pixel (:attr:`weight`).
        ops: the operator set the weight is made with.
        rays: ``(rx, ry)``, each ``(B, T, H, W)``: the x and y components of the tap's eye
            ray ``K^-1 (u, v, 1)`` (every candidate of a tap lies on it), or None for an
            orthographic camera (whose rays are ``+z``).
        extra: ``(C, B, T, E, H, W)``: the channels of the tap image after depth and mask
            (a per-pixel setting map), read where each candidate's depth is read; None when
            the image has only those two.
    """

    parts: tuple[Tensor, Tensor, Tensor]
    terms: tuple[tuple[Tensor | float, Tensor | float, Tensor | float], ...]
    ops: Ops
    rays: tuple[Tensor, Tensor] | None
    extra: Tensor | None = None

    @_cached
    def dist2(self) -> Tensor:
        """``(C, B, T, H, W)`` the offsets' squared length (> 0), computed on first use (a
        method that differentiates it by hand never records it)."""
        return squared_length(*self.parts)

    @_cached
    def weight(self) -> Tensor:
        """``(C, B, T, H, W)`` in [0, 1]: on screen, on a foreground pixel (no falloff)."""
        return self.ops.steps(*self.terms)

    def weight_with(self, *terms: tuple[Tensor | float, Tensor | float, Tensor | float]) -> Tensor:
        """:attr:`weight` times ``ops.step(a - b, scale)`` of more ``(a, b, scale)`` terms; in
        hard mode one mask (:meth:`~ssao_torch.ops.Ops.steps`)."""
        return self.ops.steps(*self.terms, *terms)

    @_cached
    def ray_length(self) -> Tensor | float:
        """``(B, T, H, W)``: distance along the tap's eye ray per unit of view-space z,
        ``|(rx, ry, 1)|`` (1.0 orthographic)."""
        if self.rays is None:
            return 1.0
        rx, ry = self.rays
        return torch.sqrt(torch.addcmul(rx * rx, ry, ry) + 1.0)

    @_cached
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
        return self.parts[0].shape[2] // 2

    @property
    def side(self) -> Tensor:
        """``(1, T, 1, 1)``: +1 for the first ``k`` taps, -1 for the others."""
        k = self.half
        return torch.cat((torch.ones(k), -torch.ones(k))).to(self.parts[0]).view(1, 2 * k, 1, 1)


def _step_fractions(sampling: SliceSampling, s: int, steps: range, jitter: Tensor) -> Tensor:
    """``(1, k, H, W)`` stratified tap positions ``(j + frac(jitter + R1(j, s))) / steps`` in (0, 1)."""
    count = sampling.step_count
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


def slice_taps(frame: Frame, sl: Slice, s: int, radius: Tensor, sampling: SliceSampling, ops: Ops,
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
        radius: ``(B,)`` world radius; sampling: the slice layout; ops: the operator set.
        image: ``(B, 2 + E, H, W)`` depth and foreground mask (:func:`tap_image`), then
            ``E >= 0`` channels more that the taps carry as :attr:`SliceTaps.extra`; with
            ``sampling.mip`` its :func:`~ssao_torch.methods.depth_mip.depth_atlas`
            (:func:`tap_source`), ``(B, 2 + E, H', W')``, from which each tap reads the
            level its distance picks.
        jitter: ``(1, h, W)`` per-pixel step jitter in [0, 1) of the band's rows
            (:func:`step_jitter` with the slice's ``rows``).
        per_pixel: how many tensors of a tap candidate's size the caller keeps per tap
            candidate (chunk sizing).

    Yields:
        :class:`SliceTaps` chunks covering every step, tensors over the band's rows.
    """
    b, _, h, w = frame.shape
    r0, r1 = sl.rows
    count = sampling.step_count
    candidates = sampling.candidate_count
    radius = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    native_taps = taps_native.applies(frame, sampling, ops, image)  # the chunks by the native kernel (taps_native)
    held = tap_floats(sampling, taps_native.sizes_native(frame, sampling, ops, image))
    per_step = 2 * candidates * b * (r1 - r0) * w * (held + per_pixel) * image.element_size()
    chunk = max(1, get_memory_budget() // per_step)
    rx0, ry0 = sl.rays
    drx, dry, exit_pos, exit_neg, centre = line_geometry(frame, sl)
    neg_px, neg_py, neg_pz = (-c.unsqueeze(1) for c in sl.points.unbind(1))  # (B, 1, h, W) each
    line = (sl.screen[..., 0].unsqueeze(1), sl.screen[..., 1].unsqueeze(1))  # (B, 1, h, W) each
    exits = torch.cat((exit_pos, exit_neg), dim=1).unsqueeze(2)  # (B, 2, 1, h, W): per side
    sides = torch.tensor([1.0, -1.0], dtype=image.dtype, device=image.device).view(1, 2, 1, 1, 1)
    full = image
    native_planes = None
    if native_taps:
        native_planes = taps_native.pixel_planes(*line, sl.radius_px, (rx0, ry0), (drx, dry), (neg_px, neg_py, neg_pz),
                                                 (exit_pos, exit_neg), centre, b)
    if sampling.mip:  # level 0 of the atlas, and the band's pixel coordinates
        full = image[:, :, :h, :w]
        u = torch.arange(w, dtype=image.dtype, device=image.device).view(1, 1, 1, w)
        v = torch.arange(r0, r1, dtype=image.dtype, device=image.device).view(1, 1, r1 - r0, 1)
    for start in range(0, count, chunk):
        steps = range(start, min(count, start + chunk))
        frac = _step_fractions(sampling, s, steps, jitter)  # (1, k, h, W)
        fractions = frac if is_plain(sampling.sample_power, 1.0) else frac ** sampling.sample_power  # (1 or B, k, h, W)
        if native_planes is not None:
            out = taps_native.native_taps(image, native_planes, fractions, radius, (r0, r1), candidates, ops)
            if out is not None:
                dx, dy, dz, fg, margin, rx, ry = out
                yield SliceTaps(parts=(dx, dy, dz), terms=((margin, 0.0, sl.radius_px), (fg, 0.5, 1.0)), ops=ops,
                                rays=(rx, ry))
                continue
        reach = fractions * sl.radius_px  # (B, k, h, W)
        dist = (sides * reach.unsqueeze(1)).flatten(1, 2)  # (B, T, h, W) signed pixels along the line
        if sampling.mip:  # each tap from the level its distance picks
            taps = read_levels(image, (h, w), sampling.mip_levels, sampling.mip_offset, u + line[0] * dist,
                               v + line[1] * dist, torch.cat((reach, reach), dim=1), ops)  # (B, T, 2, h, W)
        else:
            taps = sample_lines(image, line, dist, rows=(r0, r1), reach=sl.radius_px,
                                read_back=sl.read_back)  # (B, T, 2, h, W)
        rx = torch.addcmul(rx0, dist, drx)  # (B, T, h, W): the tap's ray
        ry = torch.addcmul(ry0, dist, dry)
        z, fg, extra = _channels(taps)  # (B, T, h, W) each, and (B, T, E, h, W) or None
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
            nearest = whole + snap_weight(offsets - whole, ops)  # (B, T, h, W, 2)
            snapped = sample_offsets(full, nearest, rows=(r0, r1), read_back=sl.read_back)  # (B, T, 2, h, W): level 0
            zn, fgn, extra_n = _channels(snapped)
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
            if extra is not None:
                extra = torch.stack((extra, extra + use.unsqueeze(2) * (extra_n - extra)))
        else:
            z, fg = z.unsqueeze(0), fg.unsqueeze(0)  # (1, B, T, h, W)
            extra = None if extra is None else extra.unsqueeze(0)  # (1, B, T, E, h, W)
        if frame.orthographic:
            dx, dy = (rx + neg_px).expand_as(z), (ry + neg_py).expand_as(z)
        else:
            dx, dy = torch.addcmul(neg_px, z, rx), torch.addcmul(neg_py, z, ry)  # (C, B, T, h, W)
        dz = z + neg_pz
        # On screen: not beyond the outermost texel centres along the line (there the
        # clamped lookup reads the border's surface, off the slice).
        margin = (exits - reach.unsqueeze(1)).flatten(1, 2)  # (B, T, h, W) pixels
        terms = ((margin, 0.0, sl.radius_px), (fg, 0.5, 1.0))  # on screen, on a foreground pixel
        yield SliceTaps(parts=(dx, dy, dz), terms=terms, ops=ops,
                        rays=None if frame.orthographic else (rx, ry), extra=extra)


def _channels(taps: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
    """``(B, T, 2 + E, h, W)`` reads -> the depth and the foreground mask, ``(B, T, h, W)``
    each, and the ``E`` channels more, ``(B, T, E, h, W)`` (None when ``E = 0``).

    Views of the reads; without channels more by one ``unbind``, whose backward stacks the
    two gradients into one buffer, where two indexings would each zero a buffer of all the
    reads and then add them.
    """
    if taps.shape[2] == 2:
        z, fg = taps.unbind(2)
        return z, fg, None
    return taps[:, :, 0], taps[:, :, 1], taps[:, :, 2:]


def tap_floats(sampling: SliceSampling, native: bool = False) -> int:
    """Floats :func:`slice_taps` holds per tap candidate (chunk and band sizing):
    :data:`NATIVE_TAP_FLOATS` where the native kernel computes the taps (``native``: its
    :func:`~ssao_torch.methods.taps_native.applies`), else :data:`TAP_FLOATS`, plus
    :data:`MIP_FLOATS` with ``sampling.mip``."""
    if native:
        return NATIVE_TAP_FLOATS
    return TAP_FLOATS + (MIP_FLOATS if sampling.mip else 0)


def recorded(*tensors: Tensor | float) -> bool:
    """Whether autograd records an operation on ``tensors`` (grad mode on and one of them
    requires grad): where it does not, a tap-sized chain may run in place."""
    return torch.is_grad_enabled() and any(isinstance(t, Tensor) and t.requires_grad for t in tensors)


def dot_view(parts: tuple[Tensor, Tensor, Tensor], view: tuple[Tensor, Tensor, Tensor]) -> Tensor:
    """``offset . v`` from components: offsets ``(C, B, T, h, W)`` (or split by side,
    ``(C, B, 2, k, h, W)``) and a vector's components broadcastable against them (a slice's
    ``(B, 1, h, W)``); accumulated in place outside autograd (the same arithmetic)."""
    (dx, dy, dz), (vx, vy, vz) = parts, view
    out = dx * vx
    if recorded(dy, dz, vy, vz, out):
        return torch.addcmul(torch.addcmul(out, dy, vy), dz, vz)
    return out.addcmul_(dy, vy).addcmul_(dz, vz)


def squared_length(x: Tensor, y: Tensor, z: Tensor) -> Tensor:
    """``x^2 + y^2 + z^2`` (any broadcastable shapes), accumulated in place outside autograd
    (the same arithmetic, one tap-sized temporary instead of three)."""
    out = x * x
    if recorded(x, y, z):
        return torch.addcmul(torch.addcmul(out, y, y), z, z)
    return out.addcmul_(y, y).addcmul_(z, z)


def tap_image(frame: Frame) -> Tensor:
    """``(B, 2, H, W)``: the depth and the foreground mask, sampled together."""
    return torch.cat((frame.depth, frame.valid.to(frame.depth.dtype)), dim=1)


def tap_source(image: Tensor, radius: Tensor, sampling: SliceSampling) -> Tensor:
    """What :func:`slice_taps` reads: ``image`` itself, or with ``sampling.mip`` its MIP
    levels in one atlas (:func:`~ssao_torch.methods.depth_mip.depth_atlas`, built once per
    call: the prefilter's depth range is a fraction of ``radius``).

    Args:
        image: ``(B, 2 + E, H, W)`` (:func:`tap_image`, then any channels more);
        radius: ``(B,)`` world radius; sampling: the slice layout.
    """
    return depth_atlas(image, radius, sampling.mip_levels) if sampling.mip else image


def step_jitter(frame: Frame, sampling: SliceSampling, rows: tuple[int, int] | None = None) -> Tensor:
    """``(1, H, W)`` white per-pixel noise in [0, 1) for the step jitter (``seed``); with
    ``rows = (start, stop)`` those rows only, ``(1, stop - start, W)``."""
    _, _, h, w = frame.shape
    return pixel_noise(h, w, seed=sampling.seed, dtype=frame.depth.dtype, device=frame.depth.device, rows=rows)
