"""A slice's taps (:func:`~ssao_torch.methods.taps.slice_taps`) by a native kernel, forward
and backward, for the slice methods' calls that differentiate them or run them eagerly.

The tensor code computes a chunk of taps in dozens of eager operations on tap-sized tensors
(the reads' grids, two ``grid_sample`` calls, the nearest texel's snap, the candidates'
blend, the offsets), and autograd records each of them; ``grid_sample``'s backward alone
scatters every read's gradient into the image through a generic kernel. The native kernel
(``taps_kernel.c``, built by :mod:`ssao_torch.native`) computes the chain in one pass per
tap, and its backward recomputes it and applies the chain rule by hand in one more: the
same values and gradients to float rounding (tests/methods/test_taps_native.py). Everything
before the taps (the frame, the slice's geometry) and after them (each method's horizons,
ranges and weights) stays with autograd, so gradients reach the depth, ``K``, the radius and
the settings as before.

It runs where :func:`applies`: a perspective camera, no MIP levels, a tap image of depth and
mask alone (no per-pixel setting maps), hard, soft or straight-through mode at a temperature
without a gradient (straight-through without ``nearest_texel``: its snapped read lies on a
texel centre, where the read's slope is one-sided and the tensor code's side follows the
rounding of its grid), a ``sample_power`` without a gradient, float32 CPU
tensors, native kernels on (:func:`ssao_torch.native.get_native`) and not ``compile=True``
(whose graph ``torch.compile`` fuses). Elsewhere, or where no C compiler is found, the
tensor code runs.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..frame import Frame
from ..ops import Ops
from ..sampling import get_compile
from .slices import SliceSampling

__all__ = ["applies", "sizes_native", "pixel_planes", "native_taps"]

_SOURCE = Path(__file__).with_name("taps_kernel.c")
_P, _I, _F = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
#: the image, the pixel planes, the fractions, the radii; height, width, first row, rows,
#: steps, the fractions' views, the view, the views, candidates, soft; the temperature and
#: the snap's two constants; the pixel range
_INPUTS = [_P] * 4 + [_I] * 10 + [_F] * 3 + [_I, _I]
_FORWARD = _INPUTS + [_P] * 7
_BACKWARD = _INPUTS + [_P] * 9 + [_I]
#: per-pixel planes the kernel reads (taps_kernel.c's enum)
PLANES = 13


def applies(frame: Frame, sampling: SliceSampling, ops: Ops, image: Tensor) -> bool:
    """Whether the kernel computes this call's taps (see the module): ``image`` the tap image
    :func:`~ssao_torch.methods.taps.slice_taps` reads."""
    power = sampling.sample_power
    # straight-through snaps the nearest texel's read to a texel centre, where the read's
    # slope is one-sided: the tensor code's side follows its grid's rounding, so it runs there
    snapped = ops.straight_through and sampling.nearest_texel
    return (native.get_native() and not get_compile() and not frame.orthographic and not sampling.mip and not snapped
            and image.shape[1] == 2 and (not ops.soft or _plain_temperature(ops))
            and not (isinstance(power, Tensor) and power.requires_grad)
            and image.dtype == torch.float32 and image.device.type == "cpu" and math.prod(image.shape[2:]) < 2 ** 31)


def sizes_native(frame: Frame, sampling: SliceSampling, ops: Ops, image: Tensor) -> bool:
    """Whether the chunks and bands of these taps should be sized for the kernel's outputs
    (:data:`~ssao_torch.methods.taps.NATIVE_TAP_FLOATS`): it :func:`applies` and it builds.
    Where no C compiler is found the tensor code runs, and is sized for its own temporaries."""
    return applies(frame, sampling, ops, image) and native.load(_SOURCE) is not None


def _plain_temperature(ops: Ops) -> bool:
    """A soft or straight-through operator set at one temperature without a gradient (the
    kernel's steps take it as a number)."""
    tau = ops.temperature
    return not (isinstance(tau, Tensor) and (tau.requires_grad or tau.numel() > 1))


def pixel_planes(su: Tensor, sv: Tensor, rpx: Tensor, rays: tuple[Tensor, Tensor], ray_steps: tuple[Tensor, Tensor],
                 neg_points: tuple[Tensor, Tensor, Tensor], exits: tuple[Tensor, Tensor], centre: Tensor,
                 views: int) -> Tensor:
    """The kernel's per-pixel planes, ``(B, PLANES, h, W)`` contiguous, from the slice's
    ``(B or 1, 1, h, W)`` tensors: the screen direction, the search radius in pixels, the ray
    and its change per pixel, minus the point, the exits on both sides, the centre (one
    ``cat``, whose backward hands each its gradient)."""
    planes = (su, sv, rpx, *rays, *ray_steps, *neg_points, *exits, centre)
    shape = torch.broadcast_shapes(*(p.shape for p in planes))
    return torch.cat([p.expand(views, 1, *shape[2:]) for p in planes], dim=1)


def _snap_constants(ops: Ops) -> tuple[float, float]:
    """The snap's ends (:func:`~ssao_torch.methods.depth_mip.snap_weight`): its step at
    ``-1/2`` and one over the step's rise from ``-1/2`` to ``1/2``, in float32 (0 and 1 in
    hard and straight-through mode, whose steps of the two ends are hard)."""
    if not ops.soft:
        return 0.0, 1.0
    ends = ops.step(torch.tensor([-0.5, 0.5], dtype=torch.float32))
    return float(ends[0]), float(1.0 / (ends[1] - ends[0]))


class _Shape:
    """The sizes of one call: views, candidates, steps, the image's and the band's."""

    def __init__(self, image: Tensor, pixel: Tensor, fractions: Tensor, rows: tuple[int, int], candidates: int):
        self.views, _, self.height, self.width = image.shape
        self.r0, self.rows = rows[0], rows[1] - rows[0]
        self.steps, self.fraction_views = fractions.shape[1], fractions.shape[0]
        self.candidates = candidates
        self.pixels = self.rows * self.width


def _run(name: str, argtypes: list, inputs: tuple[Tensor, ...], s: _Shape, mode: tuple, tail: tuple,
         parallel: bool = True) -> bool:
    """The kernel ``name`` over every view's pixels (``tail``: the pointers or None after the
    inputs and the range), in the calling thread unless ``parallel``."""
    pointers = [native.pointer(x) for x in inputs]

    def args(view: int, start: int, stop: int) -> tuple:
        return (*pointers, s.height, s.width, s.r0, s.rows, s.steps, s.fraction_views, view, s.views, s.candidates,
                *mode, start, stop, *tail)

    work = 2 * s.steps * s.candidates * s.views * s.pixels
    return native.run(_SOURCE, name, argtypes, s.pixels, s.views, args, work=work, threads=None if parallel else 1)


def _mode(ops: Ops) -> tuple:
    """The kernel's mode (0 hard, 1 soft, 2 straight-through), temperature and snap constants."""
    mode = 2 if ops.straight_through else int(ops.soft)
    return (mode, float(ops.temperature) if ops.soft else 1.0, *_snap_constants(ops))


def _forward(inputs: tuple[Tensor, ...], s: _Shape, mode: tuple) -> tuple[Tensor, ...]:
    """The kernel's seven outputs (loaded already)."""
    candidate = (s.candidates, s.views, 2 * s.steps, s.rows, s.width)
    outs = tuple(inputs[0].new_empty(candidate) for _ in range(4)) + tuple(
        inputs[0].new_empty(candidate[1:]) for _ in range(3))
    if not _run("taps_rows", _FORWARD, inputs, s, mode, tuple(native.pointer(x) for x in outs)):
        raise RuntimeError("the taps kernel was loaded before and is not now")
    return outs


class _Taps(torch.autograd.Function):
    """The taps from the image, the pixel planes, the fractions and the radii; backward by
    the kernel (see the module)."""

    @staticmethod
    def forward(ctx, shape, mode, image, pixel, fractions, radius):
        ctx.shape, ctx.mode = shape, mode
        ctx.set_materialize_grads(False)  # an output without a gradient reaches the kernel as NULL
        ctx.save_for_backward(image, pixel, fractions, radius)
        return _forward((image, pixel, fractions, radius), shape, mode)

    @staticmethod
    def backward(ctx, *grads):
        image, pixel, fractions, radius = ctx.saved_tensors
        s = ctx.shape
        # one copy of the depth's gradient per band (taps_kernel.c); a build without OpenMP
        # runs its one band in the calling thread
        copies = max(1, torch.get_num_threads()) if native.openmp(_SOURCE) else 1
        g_depth = image.new_zeros((copies, s.views, s.height, s.width))
        g_pixel = pixel.new_empty((s.views, PLANES + 1, s.rows, s.width))
        grads = [None if g is None else g.contiguous() for g in grads]  # kept alive during the call
        given = [None if g is None else native.pointer(g) for g in grads]
        if not _run("taps_backward_rows", _BACKWARD, (image, pixel, fractions, radius), s, ctx.mode,
                    (*given, native.pointer(g_depth), native.pointer(g_pixel), copies), parallel=copies > 1):
            raise RuntimeError("the taps kernel was loaded before and is not now")
        g_image = None
        if ctx.needs_input_grad[2]:
            g_image = torch.zeros_like(image)
            g_image[:, 0] = g_depth[0]
            for copy in g_depth[1:]:  # in order: the same sum in every run
                g_image[:, 0] += copy
        g_radius = g_pixel[:, PLANES].sum(dim=(1, 2)) if ctx.needs_input_grad[5] else None
        return None, None, g_image, g_pixel[:, :PLANES], None, g_radius


def native_taps(image: Tensor, pixel: Tensor, fractions: Tensor, radius: Tensor, rows: tuple[int, int],
                candidates: int, ops: Ops) -> tuple[Tensor, ...] | None:
    """A chunk of taps by the kernel, or None where it cannot be built (the caller then runs
    the tensor code).

    Args:
        image: ``(B, 2, H, W)`` the tap image (depth, mask); pixel: ``(B, PLANES, h, W)``
            (:func:`pixel_planes`); fractions: ``(1 or B, k, h, W)`` the steps' fractions of
            the search radius (to the ``sample_power``); radius: ``(B,)``; rows: the band's
            ``(start, stop)``; candidates: 1 or 2; ops: the operator set (:func:`applies`).

    Returns:
        ``dx, dy, dz, fg``, each ``(C, B, 2 k, h, W)``, and ``margin, rx, ry``, each ``(B, 2 k, h, W)``.
    """
    if native.load(_SOURCE) is None:
        return None
    image, pixel = image.contiguous(), pixel.contiguous()
    fractions = fractions.detach().contiguous()
    radius = radius.reshape(-1).expand(image.shape[0]).contiguous()
    shape = _Shape(image, pixel, fractions, rows, candidates)
    mode = _mode(ops)
    if torch.is_grad_enabled() and any(x.requires_grad for x in (image, pixel, radius)):
        return _Taps.apply(shape, mode, image, pixel, fractions, radius)
    return _forward((image, pixel, fractions, radius), shape, mode)
