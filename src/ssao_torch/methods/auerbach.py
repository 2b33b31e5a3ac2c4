"""Depth-ratio SSAO: the 2008 depth-ratio kernel (M. Auerbach, 2008, GameStudio wiki).

The kernel as CONVENTIONS.md describes it in words, read top to bottom:

1. ``p = sqrt(D(t))`` at the pixel's texture coordinate ``t``;
2. a per-pixel jitter ``d = ((x + 1/2) mod 8) + ((y + 1/2) mod 8) + 1``, in [2, 16] pixels;
3. for ``j`` in {1, 2} and ``a`` in {0, 45, 90, 135}: the offset ``o = (cos a, sin a) j d``
   pixels (the original's ``j d s`` in texture units), the two opposite taps
   ``q+ = sqrt(D(t + o))``, ``q- = sqrt(D(t - o))`` and their ratio term
   ``r = p / q+ - q- / p``;
4. ``occ += 30 r`` where ``0.001 < r < 0.05``.

Departures, each an option and off in the faithful mode:

* the original uses the angles as radians (``cos(45)`` of 45 radians), which scatters the
  four directions; ``angles="even"`` takes 0, pi/4, pi/2, 3pi/4 instead;
* the original's jitter came from ``t`` times a hard-coded 1440 x 900; we use the real size;
* ``soft=True`` replaces the window ``[lo < r < hi]`` by
  ``sigmoid((r - lo)/tau) sigmoid((hi - r)/tau)``.

As method ``"auerbach"`` of :func:`ssao_torch.ssao`, the kernel runs on linear depth and the
world ``radius`` sets the pixel radii: every offset is multiplied by
``radius * pixels_per_unit / 32``, so that the largest tap (``j = 2, d = 16``, 32 pixels in
the original) reaches ``radius`` scene units at the pixel's depth; ``radius=None`` keeps the
original pixel radii. Visibility is ``clamp(1 - strength * occ / 16, 0, 1)``: the mean
contribution per tap (at most 1.5), scaled by ``strength``.

The kernel has no notion of normals, so it ignores input normals.

Speed and memory: rows are processed in chunks under the sampling memory budget. The raw
kernel's offsets repeat every 8 pixels: with a gradient its taps come from one periodic
tile (:func:`ssao_torch.sampling.sample_periodic`); without one they are read from the
buffer's 8 x 8 phase planes (:mod:`ssao_torch.phases`), where each tap of a phase is a
whole shift of one plane, in bands of plane rows, or, with ``sampling.set_compile(True)``,
as one fused ``torch.compile`` kernel that loads each tap as contiguous vectors. The eager
phase planes stay beside the periodic tile because, without a gradient, whole-plane shifts
read the taps faster than ``grid_sample`` gathers them (the two are tested to agree in
``tests/test_sampling_fast.py``). Their times against the same kernel as a GLSL shader are
in docs/BENCHMARKS.md (``python -m benchmarks``, row 1). With the switch on, the other
cases (a gradient, or ``scale``) run :func:`_fused_kernel` per row chunk through
:func:`~ssao_torch.sampling.fused`, forward and backward: the taps are
read from the whole buffer as the other point-tap methods read theirs
(:func:`~ssao_torch.methods.point_taps.read_pixels`), one ``grid_sample`` whose backward
AOTAutograd compiles with the rest; the phase kernel stays the no-gradient path. By default
a hard call without a gradient in float32 on the CPU runs a native kernel instead
(:mod:`~ssao_torch.methods.auerbach_native`): the method with or without a radius, and the
raw kernel of :func:`ssao_torch.auerbach_occlusion` (whose ``set_compile`` path stays the
compiled phase kernel, row 1's fused column).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..frame import Frame
from ..ops import Ops
from ..phases import PhaseLayout, bilinear, whole_axes, windows
from ..sampling import (compiled, equal_row_chunks, fast_row_chunks, fused, get_compile, join_rows, row_chunks,
                        sample_periodic, sample_planes)
from ..settings import setting
from .. import native
from .auerbach_native import applies, native_occlusion, native_visibility
from .common import DENOISE_RANGE, CommonSettings
from .point_taps import read_pixels

__all__ = ["AuerbachSettings", "depth_ratio_occlusion", "auerbach_visibility", "ANGLE_MODES"]

#: the four directions: ``"original"`` = 0, 45, 90, 135 used as radians (the original's quirk),
#: ``"even"`` = the same numbers used as degrees.
ANGLE_MODES = ("original", "even")

_WINDOW = (0.001, 0.05)  # the original's ratio window
_GAIN = 30.0  # the original's weight of an occluding tap
_LARGEST_TAP_PIXELS = 32.0  # j = 2, d = 16
_PERIOD = 8.0  # the jitter repeats every 8 pixels in u and in v


@dataclass(frozen=True)
class AuerbachSettings(CommonSettings):
    """Settings of method ``"auerbach"`` (plus :class:`CommonSettings`).

    Attributes:
        angles: ``"original"`` (faithful to the 2008 shader: the angles used as radians) or
            ``"even"`` (evenly spaced).
        strength: visibility = 1 - strength * occ / 16; unit-less, in [0, 100]; default 1.0
            (one mean tap contribution darkens by itself).
        denoise: as in :class:`CommonSettings`, default 2 by the rule of docs/TUNING.md
            (``python -m benchmarks.tuning``); 0 gives the 2008 shader's image itself.

    The soft window's temperature is in units of the ratio ``r``; the default 0.0025 is a
    twentieth of the window's width (0.049).
    """

    angles: str = setting("original", kind=str, choices=ANGLE_MODES, doc="the four tap directions")
    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    strength: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                       doc="occlusion multiplier")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.0025

def _angles(mode: str) -> list[float]:
    degrees = (0.0, 45.0, 90.0, 135.0)
    return list(degrees) if mode == "original" else [math.radians(a) for a in degrees]


def _unit_pairs(angles: str) -> tuple[tuple[float, float], ...]:
    """The 8 ``j (cos a, sin a)`` for ``j`` in {1, 2} and the four angles: the tap offset in
    pixels per pixel of jitter (the offset is this times ``d``)."""
    return tuple((j * math.cos(a), j * math.sin(a)) for j in (1.0, 2.0) for a in _angles(angles))


def _unit(angles: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``(16, 2)`` tap offsets per pixel of jitter: the q+ taps of :func:`_unit_pairs`, then
    the q- taps (their negatives)."""
    unit = torch.tensor(_unit_pairs(angles), dtype=dtype, device=device)
    return torch.cat((unit, -unit))


def _tile(angles: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``(16, 8, 8, 2)`` the pixel offsets of the 16 taps at each jitter phase ``(v mod 8, u mod 8)``."""
    phase = torch.arange(int(_PERIOD), dtype=dtype, device=device)
    jitter = _jitter(phase.view(-1, 1), phase.view(1, -1)).unsqueeze(-1)  # (8, 8, 1)
    return _unit(angles, dtype, device).view(16, 1, 1, 2) * jitter


def _jitter(v: Tensor, u: Tensor) -> Tensor:
    """``d = ((u + 1/2) mod 8) + ((v + 1/2) mod 8) + 1`` in pixels, broadcast over ``v``, ``u``."""
    return torch.remainder(u + 0.5, _PERIOD) + torch.remainder(v + 0.5, _PERIOD) + 1.0


def _ratio_term(root: Tensor, q_plus: Tensor, q_minus: Tensor, ops: Ops) -> Tensor:
    """p and the taps' q+, q- (broadcast) -> ``30 r`` where ``r = p / q+ - q- / p`` lies in
    the window, else 0 (soft: the windowed value)."""
    r = root / q_plus - q_minus / root
    return _GAIN * r * ops.window(r, *_WINDOW)


def _tap_sum(taps: Tensor, root: Tensor, ops: Ops) -> Tensor:
    """``(B, 16, h, W)`` stored depth at the taps (q+ taps, then q- taps) and ``(B, 1, h, W)``
    p -> ``(B, 1, h, W)`` the sum of the 8 pairs' :func:`_ratio_term`.

    q = sqrt(D(t +- o)): the buffer is interpolated, then the root taken (not the reverse).
    Under autograd in soft mode (a float temperature, not straight-through) it runs as
    :class:`_SoftTapSum`, the same values with a hand-written backward pass.
    """
    if (torch.is_grad_enabled() and (taps.requires_grad or root.requires_grad) and ops.soft
            and not ops.straight_through and isinstance(ops.temperature, (int, float))):
        return _SoftTapSum.apply(taps, root, ops)
    q = torch.sqrt(taps)  # (B, 16, h, W)
    return _ratio_term(root, q[:, :8], q[:, 8:], ops).sum(dim=1, keepdim=True)


class _SoftTapSum(torch.autograd.Function):
    """:func:`_tap_sum` in soft mode: the forward pass is the same code (the same values),
    the backward pass the chain rule written out, recomputed from the taps and p.

    With ``q = sqrt(taps)``, ``r = p / q+ - q- / p`` and the soft window
    ``w = s1 s2``, ``s1 = sigmoid((r - lo) / tau)``, ``s2 = sigmoid((hi - r) / tau)``, each
    pair's term ``30 r w`` has ``d/dr = 30 w (1 + r (s2 - s1) / tau)``, and
    ``dr/dq+ = -p / q+^2``, ``dr/dq- = -1 / p``, ``dr/dp = 1 / q+ + q- / p^2``,
    ``dq/dtaps = 1 / (2 q)``. Recorded op by op, autograd keeps a dozen tap-sized tensors
    (the roots, their slices, both sigmoids, the quotients) and runs a backward node per
    op; this keeps the taps alone and makes one pass of a few element-wise ops. Gradients
    equal autograd's within float rounding (tests/methods/test_auerbach.py).
    """

    @staticmethod
    def forward(ctx, taps: Tensor, root: Tensor, ops: Ops) -> Tensor:
        ctx.save_for_backward(taps, root)
        ctx.tau = ops.temperature  # the window's tau (scale 1)
        q = torch.sqrt(taps)  # (B, 16, h, W)
        return _ratio_term(root, q[:, :8], q[:, 8:], ops).sum(dim=1, keepdim=True)  # (B, 1, h, W)

    @staticmethod
    def backward(ctx, grad: Tensor):
        taps, root = ctx.saved_tensors
        tau = ctx.tau
        q = torch.sqrt(taps)
        q_minus = q[:, 8:]  # (B, 8, h, W)
        a = root / q[:, :8]  # p / q+
        r = a - q_minus / root
        s1 = (r - _WINDOW[0]).div_(tau).sigmoid_()
        s2 = (_WINDOW[1] - r).div_(tau).sigmoid_()
        g_r = (s2 - s1).mul_(r).div_(tau).add_(1.0).mul_(s1).mul_(s2).mul_(grad * _GAIN)  # d occ / d r
        g_taps = torch.empty_like(taps)  # (B, 16, h, W)
        # q+ taps: g_r (-p / q+^2) / (2 q+) = -g_r (p / q+) / (2 taps+); q- taps: -g_r / (2 p q-)
        torch.mul(g_r, a, out=g_taps[:, :8]).div_(taps[:, :8]).mul_(-0.5)
        torch.div(g_r, q_minus, out=g_taps[:, 8:]).mul_(-0.5 / root)
        # dr/dp = 1 / q+ + q- / p^2 = (2 p / q+ - r) / p
        g_root = (g_r * a.mul_(2.0).sub_(r)).sum(dim=1, keepdim=True).div_(root)
        return g_taps, g_root, None


def _phase_kernel(flat: Tensor, corner: Tensor, frac: Tensor, hi: int, wi: int, row_stride: int,
                  ops: Ops, whole: tuple[tuple[bool, bool], ...]) -> Tensor:
    """The raw kernel (``scale=None``) over the image's 8 x 8 phase planes.

    The jitter depends on ``(v mod 8, u mod 8)`` only, so every tap of one phase reads one
    plane at one whole shift (:mod:`ssao_torch.phases`): a compiled loop reads the taps as
    contiguous vectors, not as per-pixel gathers, and eager ops read whole shifted planes.

    Args:
        flat: ``(B, L)`` the buffer's phase planes (:meth:`PhaseLayout.split`).
        corner, frac: ``(64, 17, 4)`` and ``(64, 17, 2)`` :meth:`PhaseLayout.tables` of the
            16 taps (q+ taps, then q- taps) and, last, the pixel itself; ``corner`` plus
            ``i row_stride`` starts at plane row ``i``.
        hi: plane rows to compute; wi, row_stride: the layout's.
        whole: :func:`~ssao_torch.phases.whole_axes` of ``frac``: the taps that read whole
            pixels in u or v (with the original angles, those at 0, whose offsets are
            whole numbers of pixels), which skip that axis's interpolation.

    Returns:
        ``(B, 64, hi, wi)`` occlusion per phase (:meth:`PhaseLayout.merge` to an image).

    The taps are changed in place (each is a fresh tensor), and the hard window adds
    ``30 r`` times the boolean mask: the same values as :func:`_ratio_term` with fewer
    tap-sized temporaries.
    """
    win = windows(flat, hi, wi, row_stride)
    root = torch.sqrt(win[:, corner[:, 16, 0]])  # (B, 64, hi, wi): p
    occ = torch.zeros_like(root)
    for k in range(8):
        q_plus = bilinear(win, corner, frac, k, whole[k]).sqrt_()
        q_minus = bilinear(win, corner, frac, k + 8, whole[k + 8]).sqrt_()
        if ops.soft:
            occ.add_(_ratio_term(root, q_plus, q_minus, ops))
            continue
        r = torch.div(root, q_plus, out=q_plus).sub_(q_minus.div_(root))  # p / q+ - q- / p
        inside = (r > _WINDOW[0]).logical_and_(r < _WINDOW[1])
        occ.add_(r.mul_(_GAIN).mul_(inside))
    return occ


def _phase_occlusion(buffer: Tensor, ops: Ops, angles: str) -> Tensor:
    """The raw kernel without a gradient, over phase planes: ``(B, 1, H, W)`` occlusion.

    Compiled (:func:`~ssao_torch.sampling.set_compile`), one fused kernel over all plane
    rows; eager, bands of plane rows whose temporaries (about ten ``(B, 64, rows, wi)``
    tensors) stay under :func:`~ssao_torch.sampling.fast_row_chunks`' cap.
    """
    b, _, h, w = buffer.shape
    layout = PhaseLayout(h, w, int(_PERIOD), _LARGEST_TAP_PIXELS)
    tile = torch.cat((_tile(angles, torch.float64, torch.device("cpu")), torch.zeros(1, 8, 8, 2, dtype=torch.float64)))
    corner, frac = layout.tables(tile, buffer.dtype)  # (64, 17, 4), (64, 17, 2): the 16 taps and the pixel
    whole = whole_axes(frac)
    corner, frac = corner.to(buffer.device), frac.to(buffer.device)
    flat, wi, stride = layout.split(buffer), layout.wi, layout.row_stride
    if get_compile():
        return layout.merge(compiled(_phase_kernel)(flat, corner, frac, layout.hi, wi, stride, ops, whole))
    bands = fast_row_chunks(layout.hi, b * 64 * wi * 10 * buffer.element_size())
    parts = [_phase_kernel(flat, corner + start * stride, frac, stop - start, wi, stride, ops, whole)
             for start, stop in bands]
    return layout.merge(parts[0] if len(parts) == 1 else torch.cat(parts, dim=2))


def _fused_kernel(buffer: Tensor, root: Tensor, unit: Tensor, jitter: Tensor, v: Tensor, ops: Ops) -> Tensor:
    """The kernel over a band of ``h`` rows, for :func:`~ssao_torch.sampling.fused`: every tap
    read from the whole buffer by :func:`~.point_taps.read_pixels` (no host synchronisation).

    Args:
        buffer: ``(B, 1, H, W)``; root: ``(B, 1, h, W)`` p of the band's pixels;
            unit: ``(16, 2)`` :func:`_unit`; jitter: ``(B or 1, 1, h, W)`` the offset
            length per unit in pixels (``d``, times the scale); v: ``(h, 1)`` the rows.

    Returns:
        ``(B, 1, h, W)`` occlusion.
    """
    w = buffer.shape[-1]
    u = torch.arange(w, dtype=buffer.dtype, device=buffer.device)
    du = unit[:, 0].view(1, 16, 1, 1) * jitter  # (B, 16, h, W) pixels
    dv = unit[:, 1].view(1, 16, 1, 1) * jitter
    q = torch.sqrt(read_pixels(buffer, u + du, v + dv)[:, :, 0])  # (B, 16, h, W)
    return _ratio_term(root, q[:, :8], q[:, 8:], ops).sum(dim=1, keepdim=True)


def _fused_occlusion(buffer: Tensor, root: Tensor, unit: Tensor, scale: Tensor | None, ops: Ops) -> Tensor:
    """The kernel in row chunks of :func:`_fused_kernel`, compiled (forward and backward):
    ``(B, 1, H, W)`` occlusion, equal to the eager chunks within float rounding. The chunks
    have one height (:func:`~ssao_torch.sampling.equal_row_chunks`), so one compile serves
    an image."""
    b, _, h, w = buffer.shape
    dtype, device = buffer.dtype, buffer.device
    u = torch.arange(w, dtype=dtype, device=device).view(1, w)
    occ = []
    chunks = equal_row_chunks(h, b * 16 * w * 7 * buffer.element_size())  # one shape: one compile
    for start, stop in chunks:
        v = torch.arange(start, stop, dtype=dtype, device=device).view(-1, 1)
        jitter = _jitter(v, u).view(1, 1, stop - start, w)
        if scale is not None:
            jitter = jitter * scale[:, :, start:stop]  # (B, 1, h, W)
        occ.append(fused(_fused_kernel, buffer, root[:, :, start:stop], unit, jitter, v, ops))
    return join_rows(occ, chunks)


def depth_ratio_occlusion(buffer: Tensor, ops: Ops, *, angles: str = "original",
                          scale: Tensor | None = None) -> Tensor:
    """The raw accumulated occlusion of the 2008 depth-ratio kernel.

    Rows are processed in chunks under the sampling memory budget
    (:func:`ssao_torch.sampling.row_chunks`), so peak memory does not grow with taps x
    pixels. With ``scale=None`` the offsets depend on ``(v mod 8, u mod 8)`` only: when a
    gradient is needed the taps use :func:`~ssao_torch.sampling.sample_periodic`, otherwise
    the kernel reads the buffer's phase planes (:func:`_phase_occlusion`; with
    :func:`ssao_torch.sampling.set_compile` on, one fused compiled kernel, after its first,
    compiling, call), or, in hard mode in float32 on the CPU with the native kernels on
    (:func:`ssao_torch.native.get_native`, the default) and the switch off, the native
    kernel (:func:`~ssao_torch.methods.auerbach_native.native_occlusion`). With ``scale``
    the per-pixel offsets of each chunk go through :func:`~ssao_torch.sampling.sample_planes`.
    With the switch on, a gradient or ``scale`` runs the compiled :func:`_fused_kernel` per
    chunk instead (equal within float rounding).

    Args:
        buffer: ``(B, 1, H, W)`` stored depth ``D``, finite and > 0 (fill background first).
        ops: hard or soft operator set (its temperature is in units of ``r``).
        angles: one of :data:`ANGLE_MODES`.
        scale: optional ``(B, 1, H, W)`` factor on every pixel offset (1 = original radii).

    Returns:
        ``(B, 1, H, W)`` occlusion ``occ`` (not normalised; 0 to 24).
    """
    b, _, h, w = buffer.shape
    dtype, device = buffer.dtype, buffer.device
    if scale is None and not (torch.is_grad_enabled() and buffer.requires_grad):
        if native.get_native() and not get_compile() and not ops.soft and native.accepts(buffer, pixels=h * w):
            occ = native_occlusion(buffer, _unit(angles, dtype, device))
            if occ is not None:
                return occ
        return _phase_occlusion(buffer, ops, angles)
    unit = _unit(angles, dtype, device)  # (16, 2)
    root = torch.sqrt(buffer)  # (B, 1, H, W): p
    if get_compile():
        return _fused_occlusion(buffer, root, unit, scale, ops)
    if scale is None:
        tile = _tile(angles, dtype, device)  # (16, 8, 8, 2)
    else:
        u = torch.arange(w, dtype=dtype, device=device).view(1, w)
    # per row: 16 taps, their grid (2), the roots and ratio terms (~4): values of the dtype
    chunks = row_chunks(h, b * 16 * w * 7 * buffer.element_size())
    occ = []
    for start, stop in chunks:
        if scale is None:
            taps = sample_periodic(buffer, tile, rows=(start, stop))[:, :, 0]  # (B, 16, h, W)
        else:
            v = torch.arange(start, stop, dtype=dtype, device=device).view(-1, 1)
            jitter = (_jitter(v, u) * scale[:, 0, start:stop]).view(b, 1, stop - start, w)  # (B, 1, h, W)
            du = unit[:, 0].view(1, 16, 1, 1) * jitter  # (B, 16, h, W) pixels
            dv = unit[:, 1].view(1, 16, 1, 1) * jitter
            # one chunk of the whole image reads all of it (the taps come in opposite pairs,
            # so their rows reach both ways): no band to search
            band = None if len(chunks) == 1 else (start, stop)
            taps = sample_planes(buffer, du, dv, rows=band).squeeze(2)  # (B, 16, h, W): C = 1, a view
        occ.append(_tap_sum(taps, root[:, :, start:stop], ops))  # (B, 1, h, W)
    return occ[0] if len(occ) == 1 else torch.cat(occ, dim=2)


def auerbach_visibility(frame: Frame, radius: Tensor | None, settings: AuerbachSettings, ops: Ops) -> Tensor:
    """Method ``"auerbach"``: visibility from the depth-ratio occlusion.

    Args:
        frame: the validated views (linear depth is the buffer).
        radius: ``(B,)`` world radius, or None for the original pixel radii.
        settings: :class:`AuerbachSettings`; ops: the operator set.

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    A call without a gradient in hard mode runs the fused native kernel
    (:mod:`~ssao_torch.methods.auerbach_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).
    """
    scale = None
    if radius is not None:
        scale = radius.view(-1, 1, 1, 1) * frame.pixels_per_unit / _LARGEST_TAP_PIXELS
    if native.wanted() and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, settings, scale, _unit(settings.angles, frame.depth.dtype, frame.depth.device))
        if vis is not None:
            return vis
    occ = depth_ratio_occlusion(frame.depth, ops, angles=settings.angles, scale=scale)
    return (1.0 - settings.strength * occ / 16.0).clamp(0.0, 1.0)
