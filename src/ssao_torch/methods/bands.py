"""Bands: a slice method run over bands of output rows sized to the memory budget, with
checkpointing (Chen, Xu, Zhang, Guestrin 2016, "Training Deep Nets with Sublinear Memory
Cost"; ``torch.utils.checkpoint``) when autograd records a graph too large to keep whole.
Shared by ``"gtao"``, ``"bitmask"`` and ``"hbao"``.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from ..frame import Frame
from ..heap import release_free_heap
from ..ops import Ops
from ..sampling import fast_row_chunks, fused, get_compile, get_memory_budget, memory_budget, row_chunks
from .slices import Slice, SliceSampling
from . import taps_native
from .taps import tap_floats

__all__ = ["GRAPH_FACTOR", "band_bytes", "over_bands", "slice_indices", "over_slice"]

#: An autograd graph up to this many times the memory budget is kept whole (the fastest
#: backward); a larger one is cut into checkpointed bands (:func:`over_bands`).
GRAPH_FACTOR = 16
_SLICE_FLOATS = 48  # floats per pixel a slice keeps besides its taps (frame, angles, screen)


def band_bytes(frame: Frame, sampling: SliceSampling, per_pixel: int = 3, graph: bool = False,
               native: bool = False) -> int:
    """Estimated bytes per output row of one band: a slice and all its taps (forward), or
    every slice's (``graph``: what autograd keeps for the backward pass).

    Args:
        frame: the views; sampling: the slice layout; per_pixel: as
            :func:`~ssao_torch.methods.taps.slice_taps`'; native: the native kernel
            computes the taps (:func:`~ssao_torch.methods.taps.tap_floats`).
    """
    b, _, _, w = frame.shape
    candidates = sampling.candidate_count
    floats = _SLICE_FLOATS + 2 * candidates * sampling.step_count * (tap_floats(sampling, native) + per_pixel)
    if graph:
        floats *= sampling.slice_count
    return b * w * floats * frame.depth.element_size()


def over_bands(frame: Frame, radius: Tensor, sampling: SliceSampling, ops: Ops, band, args: tuple = (),
               per_pixel: int = 3, tensors: tuple[Tensor, ...] = (), kept: int | None = None,
               release_heap: bool = False, image: Tensor | None = None):
    """Run ``band(*args, rows)`` over bands of output rows sized to the memory budget and join them.

    The bands' results are those of the whole image (every band reads the whole frame), so
    this changes memory, not values. Where autograd records nothing (grad mode off, or no
    input that requires grad) the bands run with grad mode off. When autograd records the call (the frame, the radius,
    the temperature or any of ``tensors`` requires grad) and the whole image's graph would
    exceed :data:`GRAPH_FACTOR` times the budget
    (:func:`~ssao_torch.sampling.get_memory_budget`), bands whose graph fits the budget are
    each checkpointed (``torch.utils.checkpoint``): their intermediates are recomputed
    during the backward pass instead of kept, so backward memory grows with the budget, not
    with the image, for about one more forward pass of time. Below that size the graph is
    kept whole, the faster backward. ``python -m benchmarks.probe --backward
    --memory-budget MIB`` measures both (docs/BENCHMARKS.md).

    With ``release_heap``, each recorded band ends, and its backward pass begins, by giving
    the C heap's free memory back to the system once more than the budget of it is free
    (:func:`~ssao_torch.heap.release_free_heap`): the small tensors a graph keeps, scattered
    among the freed temporaries, otherwise hold on to pages that no later tensor reuses. It
    costs time (the pages given back are faulted in again when reused), so only a method
    whose bands fragment the heap by far more than their graph asks for it (``bitmask``:
    row 6 of docs/BENCHMARKS.md; a larger memory budget trims less often).

    Fused (:func:`~ssao_torch.sampling.get_compile` on): one band of every row, whose
    slices the method runs through :func:`over_slice`: one band compiles once per image
    shape, where bands of varying heights would each compile, and the fused slices hold
    far fewer tap-sized tensors than eager ones (``python -m benchmarks.probe --backward
    --compile`` measures the peak).

    Args:
        frame, radius, ops: the method's; sampling: its slice layout (sizes the bands).
        band: a function ``(*args, rows) -> Tensor`` or a tuple of tensors, each ``(B, C,
            stop - start, W)``; args: its leading arguments.
        per_pixel: as :func:`~ssao_torch.methods.taps.slice_taps`'.
        kept: tensors of a tap candidate's size that autograd keeps per tap candidate
            besides the taps' own (the graph's size); None: ``per_pixel`` (a method whose
            backward recomputes its per-tap work keeps fewer than it holds at once).
        tensors: every tensor of the method's settings (its learnable settings given as
            tensors), so that a graph recorded for them alone is checkpointed too.
        release_heap: give the C heap's free memory back after each recorded band (above).
        image: the tap image the bands' taps read, where the band sizes should know whether
            the native kernel computes them (:func:`~ssao_torch.methods.taps_native.sizes_native`:
            fewer floats per tap, larger bands); None: the tensor code's sizes.

    Returns:
        ``band``'s results for all rows, joined along the rows: ``(B, C, H, W)`` each.
    """
    h = frame.shape[2]
    if get_compile():  # one band: the compiled slices (over_slice) keep no tap-sized tensor
        return band(*args, (0, h))
    inputs = (frame.points, frame.normals, frame.K, radius, ops.temperature, *tensors)
    recorded = torch.is_grad_enabled() and any(isinstance(t, Tensor) and t.requires_grad for t in inputs)
    release = recorded and release_heap
    native = image is not None and taps_native.sizes_native(frame, sampling, ops, image)
    graph_rows = band_bytes(frame, sampling, per_pixel if kept is None else kept, graph=True, native=native)
    budget = get_memory_budget()
    if recorded and graph_rows * h > GRAPH_FACTOR * budget:
        chunks = row_chunks(h, graph_rows, budget)

        def pinned(rows: tuple[int, int]):
            # The recomputation runs during backward, perhaps outside the caller's
            # memory_budget block: it must chunk its taps as the forward did.
            with memory_budget(budget):
                return band(*args, rows)

        parts = [torch.utils.checkpoint.checkpoint(pinned, rows, use_reentrant=False) for rows in chunks]
        parts = [_trimmed(part, budget) for part in parts] if release else parts
    else:
        chunks = fast_row_chunks(h, band_bytes(frame, sampling, per_pixel, native=native))
        # Nothing recorded (no input requires grad): grad mode off inside, so that a band
        # takes its no-grad path (no checkpoint, in-place chains) even under enable_grad.
        with torch.set_grad_enabled(recorded):
            parts = [_trimmed(band(*args, rows), budget) if release else band(*args, rows) for rows in chunks]
    if isinstance(parts[0], Tensor):
        return torch.cat(parts, dim=2)
    return tuple(torch.cat(p, dim=2) for p in zip(*parts))


def _trimmed(result, budget: int):
    """A recorded band's ``result`` (a tensor or a tuple of them), after giving the C heap's
    free memory back to the system where more than ``budget`` bytes of it are free
    (:func:`~ssao_torch.heap.release_free_heap`), now and again when the backward pass
    reaches the band (a hook on its first tensor that requires grad)."""
    release_free_heap(budget)
    first = next((t for t in ((result,) if isinstance(result, Tensor) else result) if t.requires_grad), None)
    if first is not None:
        first.register_hook(lambda grad: _released(grad, budget))
    return result


def _released(grad: Tensor, budget: int) -> Tensor:
    """``grad`` unchanged, after :func:`~ssao_torch.heap.release_free_heap` (a gradient hook)."""
    release_free_heap(budget)
    return grad


def slice_indices(count: int, like: Tensor) -> Tensor | None:
    """The slice indices for :func:`over_slice`, made once per band: ``(count,)`` the values
    ``0 .. count - 1`` in ``like``'s dtype and device on the fused path
    (:func:`~ssao_torch.sampling.get_compile` on), None on the eager one (which takes the
    Python int).

    Example:
        >>> slice_indices(3, torch.zeros(1)) is None
        True
    """
    if not get_compile():
        return None
    return torch.arange(count, dtype=like.dtype, device=like.device)


def over_slice(fn, args: tuple, s: int, sl: Slice, indices: Tensor | None):
    """``fn(*args, s, sl)``: one slice's taps and their arithmetic, eager (``indices`` None),
    or fused through ``torch.compile`` (:func:`~ssao_torch.sampling.fused`), forward and,
    under autograd, backward.

    Compiled, the slice index goes in as a 0-d tensor, ``indices[s]``, so that one compiled
    kernel serves every slice of the image (a Python int would be compiled into it, once
    per slice), and the slice's samplers read nothing back to the host
    (:attr:`~ssao_torch.methods.slices.Slice.read_back` False). Inductor fuses the taps'
    reads and arithmetic into loops over the pixels; for the backward pass AOTAutograd's
    partitioner keeps few tensors and recomputes the cheap fused chains (recomputation
    chosen per operation, as in Chen et al.) instead of storing every tap.

    Args:
        fn: a module-level function ``(*args, s, sl) -> ...`` (module-level, so that its
            compiled form is made once and kept); args: its leading arguments;
            s: the slice's index; sl: the slice (:func:`~ssao_torch.methods.slices.slices`);
            indices: :func:`slice_indices` of the band (None: eager).
    """
    if indices is None:
        return fn(*args, s, sl)
    return fused(fn, *args, indices[s], dataclasses.replace(sl, read_back=False))
