"""The fused (``torch.compile``) path of the point-tap methods equals their eager path.

``ssao_torch.sampling.set_compile(True)`` runs the per-chunk kernels of ``auerbach``,
``crytek``, ``hemisphere``, ``sao`` and ``learned`` through inductor, forward and backward
(:func:`ssao_torch.sampling.fused`). Each case compiles for seconds, so the
images are small and each method is compiled once, in soft mode with a depth gradient (its
forward and its backward kernels; the hard mode runs the same kernel with hard operators).

Tolerances, and why they are not zero: the fused path reads each tap from the whole buffer
(:func:`~ssao_torch.methods.point_taps.read_pixels`) where eager normalises coordinates within
a band of rows, and inductor fuses and reorders the float32 arithmetic, so values differ by
float rounding. Soft values: within 1e-5 absolute (visibility is in [0, 1]; a few tap
terms of rounding at 1e-7 each), sao within 5e-5 (its tap term divides by
``v.v + 0.01 R^2``, which multiplies the rounding of a tap's point by up to ``100 / R``).
Depth gradients: within 1e-3 of the largest gradient, since a soft step's derivative
multiplies the rounding of its argument by 1 / temperature.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from method_checks import native_kernels_off
from ssao_torch import ssao, sampling
from ssao_torch.camera import intrinsics_from_fov

H, W = 16, 20
#: soft values' tolerance (see the module docstring)
SOFT_ATOL = {"sao": 5e-5}


def _depth(h: int = H, w: int = W) -> tuple[torch.Tensor, torch.Tensor]:
    """A tilted floor with bumps and a step (benchmarks/probe.py's synthetic depth, smaller)."""
    v = torch.linspace(0.0, 1.0, h).view(h, 1)
    u = torch.linspace(0.0, 1.0, w).view(1, w)
    depth = 3.0 + 2.0 * v + 0.2 * torch.sin(20.0 * u) * torch.cos(13.0 * v) + 0.5 * (u > 0.6)
    return depth.view(1, 1, h, w).float(), intrinsics_from_fov(60.0, h, w)


@pytest.fixture(autouse=True)
def tensor_code_only(monkeypatch):
    """The native kernels off: every call here runs the tensor code (fused or eager)."""
    native_kernels_off(monkeypatch)


@pytest.fixture
def compile_switch():
    """Yields a setter of :func:`ssao_torch.sampling.set_compile`; restores the switch after."""
    old = sampling.get_compile()
    try:
        yield sampling.set_compile
    finally:
        sampling.set_compile(old)


def _run(method: str, soft: bool, grad: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    depth, K = _depth()
    depth.requires_grad_(grad)
    vis = ssao(depth, K, method=method, radius=0.5, soft=soft, denoise=0)
    if not grad:
        return vis, None
    (vis * torch.linspace(0.5, 1.5, H * W).view(1, 1, H, W)).sum().backward()
    return vis.detach(), depth.grad


def _compiled_run(compile_switch, method: str, soft: bool, grad: bool):
    """Eager, then compiled, with no compile failure (no fallback warning)."""
    compile_switch(False)
    eager = _run(method, soft, grad)
    compile_switch(True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        fused = _run(method, soft, grad)
    return eager, fused


@pytest.mark.parametrize("method", ["auerbach", "crytek", "hemisphere", "sao", "learned"])
def test_soft_forward_and_gradient_match_eager(compile_switch, ran_fused, method):
    (eager, eager_grad), (fused, fused_grad) = _compiled_run(compile_switch, method, soft=True, grad=True)
    assert ran_fused(method)
    assert float((eager - fused).abs().max()) <= SOFT_ATOL.get(method, 1e-5)
    assert torch.isfinite(fused_grad).all()
    scale = float(eager_grad.abs().max())
    assert scale > 0.0
    assert float((eager_grad - fused_grad).abs().max()) <= 1e-3 * scale


def test_sao_hard_forward_without_grad_matches_eager(compile_switch, ran_fused):
    """Without autograd sao runs its own kernel, the taps read per coordinate
    (:func:`~ssao_torch.methods.point_taps.read_interleaved`); its values are eager's."""
    from ssao_torch.methods import sao

    depth, K = _depth(12, 16)
    with torch.no_grad():
        compile_switch(False)
        eager = ssao(depth, K, method="sao", radius=0.5, denoise=0)
        compile_switch(True)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            fused = ssao(depth, K, method="sao", radius=0.5, denoise=0)
    assert ran_fused("sao") and sao._fused_tap_sum_reads in sampling._compiled
    assert float((eager - fused).abs().max()) <= SOFT_ATOL["sao"]


@pytest.mark.parametrize("method", ["auerbach", "crytek", "hemisphere", "learned"])
def test_unequal_row_chunks_compile_once(monkeypatch, method):
    """A frame that eager splits into chunks of unequal heights compiles one graph: the fused
    path runs chunks of one height (:func:`ssao_torch.sampling.equal_row_chunks`).

    17 rows (a prime) under a budget of 3 to 6 rows per chunk: eager's last chunk is shorter.
    Dynamo's ``"eager"`` backend stands in for inductor (the same tracing and guards, so the
    same graphs and recompiles, without code generation) and counts each kernel's graphs."""
    h = 17
    v = torch.linspace(0.0, 1.0, h).view(h, 1)
    u = torch.linspace(0.0, 1.0, W).view(1, W)
    depth = (3.0 + 2.0 * v + 0.2 * torch.sin(20.0 * u) * torch.cos(13.0 * v)).view(1, 1, h, W)
    K = intrinsics_from_fov(60.0, h, W)
    calls, graphs, made = [], {}, {}

    def traced(fn):
        def backend(gm, example_inputs):
            graphs[fn] = graphs.get(fn, 0) + 1
            return gm.forward

        if fn not in made:
            made[fn] = torch.compile(fn, backend=backend, dynamic=False)
        return lambda *args: calls.append(fn) or made[fn](*args)

    monkeypatch.setattr(sampling, "compiled", traced)
    monkeypatch.setattr(sampling, "_eager", set())
    budget = 60_000  # bytes: 3 (crytek, hemisphere, learned) to 6 (auerbach) rows of 20 pixels
    with torch.no_grad(), sampling.memory_budget(budget):
        eager = ssao(depth, K, method=method, radius=0.5, denoise=0)
        got = ssao(depth, K, method=method, radius=0.5, denoise=0, compile=True)
    chunked = [fn for fn in calls if fn.__module__ == f"ssao_torch.methods.{method}"]
    assert len(chunked) > 1  # several chunks, so eager's (of 17 rows) were of unequal heights
    assert graphs and all(count == 1 for count in graphs.values())  # learned's gtao prior too
    assert float((got - eager).abs().max()) <= 1e-5  # every row joined once, in place
