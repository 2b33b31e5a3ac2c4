"""The fused (``torch.compile``) path of the slice methods: ``ssao(..., compile=True)``.

Compiled equals eager within float rounding, values and depth gradients; the switch is
restored after the call; a bad ``compile`` is a TypeError; a failed compilation warns once
and gives the eager result. Each real compilation costs seconds to minutes on the CPU, so
only ``"gtao"`` (hard forward and soft backward) and ``"bitmask"`` (soft backward, float64)
are compiled here, on a 16 x 20 image; the plumbing tests replace the compiled call instead
of compiling. ``"gtao"``'s, ``"bitmask"``'s and ``"hbao"``'s hard forward without a gradient
have native kernels under ``compile=True`` (tests/methods/test_native_kernels.py); here they are
switched off, so that these calls reach the ``torch.compile`` path they test.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from method_checks import native_kernels_off
from ssao_torch import SSAO, ssao
from ssao_torch.api import gtao_bent_normals
from ssao_torch import sampling
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.methods import bands
from ssao_torch.sampling import compiling, get_compile

H, W = 16, 20


def _depth() -> torch.Tensor:
    """``(1, 1, H, W)`` a tilted floor with a box and a background corner."""
    v = torch.linspace(0.0, 1.0, H).view(H, 1)
    u = torch.linspace(0.0, 1.0, W).view(1, W)
    depth = 3.0 + 1.5 * v + 0.6 * ((u > 0.4) & (u < 0.7) & (v > 0.3)).float() * -1.0 + 0.1 * torch.sin(9.0 * u)
    depth[:2, :3] = 0.0  # background
    return depth.view(1, 1, H, W)


K = intrinsics_from_fov(60.0, H, W)


@pytest.fixture(autouse=True)
def tensor_code_only(monkeypatch):
    """The native kernels off: every call here runs the tensor code (fused or eager)."""
    native_kernels_off(monkeypatch)


class TestArgument:
    @pytest.mark.parametrize("value", [1, "yes", None])
    def test_bad_compile_raises_type_error(self, value):
        with pytest.raises(TypeError, match="compile must be a bool"):
            ssao(_depth(), K, method="gtao", radius=0.5, compile=value)
        with pytest.raises(TypeError, match="compile must be a bool"):
            SSAO(method="gtao", radius=0.5, compile=value)
        with pytest.raises(TypeError, match="compile must be a bool"):
            gtao_bent_normals(_depth(), K, radius=0.5, compile=value)

    def test_switch_on_inside_and_restored_after(self, monkeypatch):
        seen = []

        def eager(fn, *args):  # records the switch where the compiled call would be made
            seen.append(get_compile())
            return fn(*args)

        monkeypatch.setattr(bands, "fused", eager)
        assert not get_compile()
        ssao(_depth(), K, method="gtao", radius=0.5, compile=True, quality="fast")
        assert seen and all(seen) and not get_compile()
        SSAO(method="gtao", radius=0.5, compile=True, quality="fast")(_depth(), K)
        assert not get_compile()
        with pytest.raises(ValueError):  # restored when the call raises, too
            ssao(_depth(), K, method="gtao", radius=-1.0, compile=True)
        assert not get_compile()

    def test_false_leaves_process_switch(self, monkeypatch):
        seen = []
        monkeypatch.setattr(bands, "fused", lambda fn, *args: seen.append(True) or fn(*args))
        with compiling(True):
            ssao(_depth(), K, method="gtao", radius=0.5, quality="fast")
            assert get_compile()
        assert seen and not get_compile()


class TestFallback:
    # a slice method and a point-tap method: the two kinds of fused kernel share the fallback
    @pytest.mark.parametrize("method, settings", [("gtao", {"quality": "fast"}), ("crytek", {})])
    def test_failed_compile_warns_once_and_runs_eager(self, monkeypatch, method, settings):
        def broken(fn):
            def raises(*args):
                raise torch._inductor.exc.InvalidCxxCompiler()
            return raises

        monkeypatch.setattr(sampling, "compiled", broken)
        monkeypatch.setattr(sampling, "_eager", set())
        monkeypatch.setattr(sampling, "_probe", {"cpu": None})
        expected = ssao(_depth(), K, method=method, radius=0.5, **settings)
        with pytest.warns(RuntimeWarning, match="No working C\\+\\+ compiler") as caught:
            got = ssao(_depth(), K, method=method, radius=0.5, **settings, compile=True)
        assert len([w for w in caught if issubclass(w.category, RuntimeWarning)]) == 1
        assert torch.equal(got, expected)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once: the second call is silent
            again = ssao(_depth(), K, method=method, radius=0.5, **settings, compile=True)
        assert torch.equal(again, expected)

    def test_failed_probe_falls_back_under_autograd(self, monkeypatch):
        monkeypatch.setattr(sampling, "_eager", set())
        monkeypatch.setattr(sampling, "_probe", {"cpu": torch._inductor.exc.InvalidCxxCompiler()})
        x = _depth().requires_grad_(True)
        with pytest.warns(RuntimeWarning, match="runs eager"):
            ssao(x, K, method="gtao", radius=0.5, soft=True, quality="fast", compile=True).sum().backward()
        y = _depth().requires_grad_(True)
        ssao(y, K, method="gtao", radius=0.5, soft=True, quality="fast").sum().backward()
        assert torch.equal(x.grad, y.grad)

    def test_probe_runs_on_each_device_type_once(self, monkeypatch):
        seen = []

        def recording(fn, **options):  # the probe's compile, recording its input's device
            return lambda x: seen.append(x.device.type) or fn(x)

        monkeypatch.setattr(sampling, "_probe", {"cuda": torch._inductor.exc.InvalidCxxCompiler()})
        monkeypatch.setattr(torch, "compile", recording)
        assert sampling._probe_failure("cpu") is None  # CUDA's verdict does not stand for the CPU
        assert sampling._probe_failure("cpu") is None
        assert isinstance(sampling._probe_failure("cuda"), torch._inductor.exc.InvalidCxxCompiler)
        assert seen == ["cpu"]  # probed once, on the CPU
        assert sampling._device_type((object(), torch.zeros(1, device="meta"))) == "meta"


# float32: the fused loops reorder sums and use vectorised sin/cos/acos, a few ulp apart from
# eager's; on visibilities in [0, 1] that stays far below 1e-5, while a wrong tap or a
# lost term moves pixels by 1e-2 or more.
VALUE_ATOL = 1e-5
GRAD_RTOL = 1e-4  # of the gradient's largest magnitude


class TestCompiledEqualsEager:
    @pytest.mark.parametrize("method", ["gtao", "hbao"])
    def test_hard_forward(self, ran_fused, method):
        # hbao: its nearest-texel taps too
        with torch.no_grad():
            eager = ssao(_depth(), K, method=method, radius=0.5)
            fused = ssao(_depth(), K, method=method, radius=0.5, compile=True)
        assert (eager < 1.0).any()  # the box occludes: a real comparison
        assert ran_fused(method)
        torch.testing.assert_close(fused, eager, atol=VALUE_ATOL, rtol=0.0)

    def test_gtao_soft_forward_and_depth_gradient(self, ran_fused):
        grads, values = [], []
        for compile in (False, True):
            x = _depth().requires_grad_(True)
            vis = ssao(x, K, method="gtao", radius=0.5, soft=True, compile=compile)
            vis.sum().backward()
            values.append(vis.detach())
            grads.append(x.grad)
        assert ran_fused("gtao")
        torch.testing.assert_close(values[1], values[0], atol=VALUE_ATOL, rtol=0.0)
        scale = grads[0].abs().max()
        assert scale > 0
        torch.testing.assert_close(grads[1], grads[0], atol=GRAD_RTOL * float(scale), rtol=0.0)
        assert torch.isfinite(grads[1]).all() and (grads[1][..., :2, :3] == 0).all()  # background


def test_bitmask_soft_forward_and_depth_gradient_in_float64(ran_fused):
    # bitmask's fused slice (sector weights without a checkpoint, the sector union's own
    # backward) against eager; float64, so rounding is far below any real difference
    grads, values = [], []
    k = K.double()
    for compile in (False, True):
        x = _depth().double().requires_grad_(True)
        vis = ssao(x, k, method="bitmask", radius=0.5, soft=True, compile=compile)
        vis.sum().backward()
        values.append(vis.detach())
        grads.append(x.grad)
    assert ran_fused("bitmask")
    assert (values[0] < 1.0).any()
    torch.testing.assert_close(values[1], values[0], atol=1e-10, rtol=0.0)
    scale = float(grads[0].abs().max())
    assert scale > 0
    torch.testing.assert_close(grads[1], grads[0], atol=1e-9 * scale, rtol=0.0)
