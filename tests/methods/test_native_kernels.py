"""The slice methods' native kernels (``methods/gtao_kernel.c``, ``bitmask_kernel.c``, ``hbao_kernel.c``):
what ``ssao(...)`` runs for a hard forward without a gradient, by default and under
``compile=True``.

Each equals its method's tensor code within float rounding on built-in scenes at every
setting it takes, batched with a camera and a radius per view; it is what runs where it
applies and is not where it does not (a gradient, soft mode, a setting it does not port);
invalid depth gives no NaN; a missing compiler leaves the tensor code to run (after one
warning where ``compile=True`` asked for the kernel); the default can be switched off.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
import warnings

import pytest
import torch

from ssao_torch import native, ssao
from ssao_torch.methods import (auerbach, auerbach_native, bitmask, bitmask_native, crytek, crytek_native, gtao,
                                gtao_native, hbao, hbao_native, hemisphere, hemisphere_native, sao, sao_native)
from method_checks import build_without_openmp, scene_view

H, W = 48, 64


def _view(name: str) -> tuple[torch.Tensor, torch.Tensor, float]:
    return scene_view(name, H, W)


#: method -> (its module, its native module)
MODULES = {"gtao": (gtao, gtao_native), "bitmask": (bitmask, bitmask_native), "hbao": (hbao, hbao_native),
           "hemisphere": (hemisphere, hemisphere_native), "crytek": (crytek, crytek_native), "sao": (sao, sao_native),
           "auerbach": (auerbach, auerbach_native)}
#: the slice methods among them
SLICES = ("gtao", "bitmask", "hbao")


def _spy(monkeypatch, method: str = "gtao") -> list:
    """Records each call of ``method``'s native kernel (the real one runs)."""
    calls = []
    module, kernel = MODULES[method]
    real = kernel.native_visibility

    def recording(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(module, "native_visibility", recording)
    return calls


def _tensor_code(*args, **kwargs) -> torch.Tensor:
    """``ssao(*args, **kwargs)`` by the tensor code (the native kernels off, eager)."""
    previous = native.get_native()
    native.set_native(False)
    try:
        return ssao(*args, **kwargs)
    finally:
        native.set_native(previous)


def _agrees(native_vis: torch.Tensor, tensor_vis: torch.Tensor) -> None:
    """Float rounding: a tap within rounding of a threshold (the radius, the screen edge, a
    sector's centre) may count on one side only and move a pixel's slice, so a few pixels
    may differ by more; a wrong term or tap moves most pixels by 1e-2 or more."""
    diff = (native_vis - tensor_vis).abs()
    assert (diff > 1e-4).float().mean() <= 0.002, diff.max()
    assert diff.max() < 0.1


SETTINGS = [("gtao", s) for s in (
    {},
    {"nearest_texel": True},
    {"falloff": 0.3, "thin_occluder_compensation": 0.5, "sample_power": 2.0, "intensity": 1.5,
     "search_scale": 1.3},
    {"quality": "fast", "seed": 7, "denoise": 0},
    {"slices": 3, "steps": 5, "max_radius_fraction": 0.1},
    {"soft": True},  # soft mode: its sigmoids, softplus and smooth maxima
    {"soft": True, "temperature": 0.1, "falloff": 0.3, "thin_occluder_compensation": 0.5, "sample_power": 2.0},
    {"soft": True, "quality": "fast", "max_radius_fraction": 0.05, "denoise": 0},  # the soft search radius
)] + [("bitmask", s) for s in (
    {},
    {"nearest_texel": False},
    {"thickness": 0.3, "sectors": 16, "intensity": 1.3, "sample_power": 1.5},
    {"quality": "fast", "seed": 3, "denoise": 0},
    {"sectors": 62, "slices": 3, "steps": 5},  # both halves of the 64-bit word
)] + [("hbao", s) for s in (
    {},
    {"weighting": "uniform"},
    {"bias": 0.2, "falloff": 0.5, "strength": 1.5, "power": 2.0, "search": 1.3},
    {"directions": 3, "steps": 5, "seed": 5, "denoise": 0},
)] + [("hemisphere", s) for s in (
    {},
    {"samples": 32, "kernel": "cosine", "lengths": "centre", "seed": 4},
    {"bias": 0.1, "strength": 1.3, "power": 2.0, "denoise": 0},
)] + [("crytek", s) for s in (
    {},
    {"samples": 32, "seed": 3, "bias": 0.05},
    {"strength": 0.7, "denoise": 0},
)] + [("sao", s) for s in (
    {},
    {"samples": 24, "turns": 5, "bias": 0.01, "epsilon": 0.05, "seed": 4},
    {"intensity": 1.1, "power": 2.0, "denoise": 0},
)] + [("auerbach", s) for s in (
    {},
    {"angles": "even", "strength": 1.4},
    {"denoise": 0},
)]


@pytest.mark.parametrize("method, settings", SETTINGS, ids=lambda s: (",".join(s) or "defaults") if isinstance(s, dict) else s)
@pytest.mark.parametrize("name", ["contact", "thin", "overhang"])
def test_native_equals_tensor_code(monkeypatch, name, method, settings):
    depth, K, radius = _view(name)
    tensor_vis = _tensor_code(depth, K, method=method, radius=radius, **settings)
    calls = _spy(monkeypatch, method)
    native_vis = ssao(depth, K, method=method, radius=radius, compile=True, **settings)
    assert len(calls) == 1  # the kernel ran, not torch.compile
    assert (tensor_vis < 0.9).float().mean() > 0.01  # occlusion to compare
    _agrees(native_vis, tensor_vis)


@pytest.mark.parametrize("method", MODULES)
def test_batch_with_a_camera_and_a_radius_per_view(monkeypatch, method):
    (d1, k1, r1), (d2, k2, r2) = _view("contact"), _view("stairs")
    depth, K, radius = torch.cat((d1, d2)), torch.stack((k1, k2)), torch.tensor([r1, r2])
    calls = _spy(monkeypatch, method)
    got = ssao(depth, K, method=method, radius=radius, compile=True)
    assert len(calls) == 1
    for i, (d, k, r) in enumerate(((d1, k1, r1), (d2, k2, r2))):
        _agrees(got[i:i + 1], _tensor_code(d, k, method=method, radius=r))


@pytest.mark.parametrize("method", MODULES)
def test_rows_split_over_threads_change_nothing(monkeypatch, method):
    depth, K, radius = _view("stairs")
    monkeypatch.setattr(native, "PARALLEL_WORK", 0)  # bands of rows on threads at any size
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = ssao(depth, K, method=method, radius=radius, compile=True)
        torch.set_num_threads(3)  # bands of rows on three threads
        three = ssao(depth, K, method=method, radius=radius, compile=True)
    finally:
        torch.set_num_threads(previous)
    assert torch.equal(one, three)


#: calls a kernel does not take: (method, case, settings)
NOT_PORTED = [(m, case, kw) for m in MODULES for case, kw in (
    ("gradient", {}), ("soft_gradient", {"soft": True}),
    ("tensor_setting", {"intensity" if m in ("gtao", "bitmask", "sao") else "strength": torch.tensor(1.0)}),
    ("float64", {}))] + [(m, "orthographic", {}) for m in MODULES if m != "auerbach"] + [
    (m, "mip", {"mip": True}) for m in (*SLICES, "sao")] + [
    ("auerbach", "soft", {"soft": True}),
    ("sao", "soft", {"soft": True}),
    ("hemisphere", "soft", {"soft": True}), ("crytek", "soft", {"soft": True}),
    ("gtao", "solid_behind", {"solid_behind": True}),
    ("gtao", "soft_nearest_texel", {"soft": True, "nearest_texel": True}),
    ("gtao", "straight_through", {"soft": True, "straight_through": True}),
    ("gtao", "temperature_with_grad", {"soft": True, "temperature": torch.tensor(0.02, requires_grad=True)}),
    ("bitmask", "soft", {"soft": True}), ("hbao", "soft", {"soft": True}),
    ("bitmask", "falloff", {"falloff": 0.2}), ("bitmask", "sectors", {"sectors": 63}),
    ("bitmask", "thickness_map", {"thickness": torch.full((1, 1, H, W), 0.5)}),
    ("hbao", "per_sample", {"form": "per_sample"})]


@pytest.mark.parametrize("method, case, kwargs", NOT_PORTED, ids=lambda v: v if isinstance(v, str) else "")
def test_tensor_code_where_the_kernel_does_not_apply(monkeypatch, method, case, kwargs):
    depth, K, radius = _view("contact")
    calls = _spy(monkeypatch, method)
    ran = []
    module = MODULES[method][0]
    for name in ("over_bands", "row_chunks", "_occlusion", "_access", "_tap_sum", "_fused_tap_sum",
                 "_fused_tap_sum_reads", "depth_ratio_occlusion"):  # the slice forms' bands, hbao's per-sample
        # rows, the point methods' samples
        if hasattr(module, name):
            tensor_code = getattr(module, name)
            monkeypatch.setattr(module, name, lambda *args, code=tensor_code, **kw: ran.append(True) or code(*args, **kw))
    kwargs = dict(kwargs)
    if case in ("gradient", "soft_gradient"):
        depth = depth.clone().requires_grad_(True)
    if case == "float64":
        depth = depth.double()
    if case == "orthographic":
        K = torch.tensor([[40.0, 0.0, W / 2], [0.0, 40.0, H / 2], [0.0, 0.0, 1.0]])
        kwargs["orthographic"] = True
    with torch.enable_grad() if case in ("gradient", "soft_gradient", "temperature_with_grad") else torch.no_grad():
        with pytest.MonkeyPatch.context() as eager:  # the tensor code eager: no minutes of compiling
            eager.setattr("ssao_torch.sampling.fused", lambda fn, *args: fn(*args))
            eager.setattr("ssao_torch.methods.bands.fused", lambda fn, *args: fn(*args))
            if hasattr(module, "fused"):  # a point method's own name for it
                eager.setattr(module, "fused", lambda fn, *args: fn(*args))
            ssao(depth, K, method=method, **{"radius": radius, **kwargs}, compile=True)
    assert not calls and ran


@pytest.mark.parametrize("method", MODULES)
def test_invalid_depth_gives_no_nan(method):
    depth, K, radius = _view("contact")
    depth = depth.clone()
    depth[0, 0, 5:9, 10:20] = float("nan")
    depth[0, 0, 20:24, 30:40] = float("inf")
    depth[0, 0, 30:34, 5:15] = -1.0
    depth[0, 0, :, :3] = 0.0
    got = ssao(depth, K, method=method, radius=radius, compile=True)
    assert torch.isfinite(got).all() and (got >= 0).all() and (got <= 1).all()
    assert (got[0, 0, 5:9, 10:20] == 1).all()  # background


def test_missing_compiler_warns_once_under_compile_and_is_silent_by_default(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-ssao-torch")
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_warned", set())
    depth, K, radius = _view("contact")
    from ssao_torch.api import prepare
    from ssao_torch.sampling import compiling

    call = prepare(depth, K, method="gtao", radius=radius)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default path: the tensor code, silently
        assert gtao_native.native_visibility(call.frame, call.radius, call.settings) is None
        default = ssao(depth, K, method="gtao", radius=radius)
    with compiling(True):
        with pytest.warns(RuntimeWarning, match="gtao_kernel.c is not available .*no C compiler"):
            assert gtao_native.native_visibility(call.frame, call.radius, call.settings) is None
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once
            assert gtao_native.native_visibility(call.frame, call.radius, call.settings) is None
    assert not list(tmp_path.rglob("*.so"))
    assert torch.equal(default, _tensor_code(depth, K, method="gtao", radius=radius))  # it was the tensor code


@pytest.mark.parametrize("method", MODULES)
def test_default_path_runs_the_kernel_unless_switched_off(monkeypatch, method):
    depth, K, radius = _view("thin")
    calls = _spy(monkeypatch, method)
    assert native.get_native()
    ssao(depth, K, method=method, radius=radius)
    assert len(calls) == 1  # on by default, without compile=True
    native.set_native(False)
    try:
        ssao(depth, K, method=method, radius=radius)
        assert len(calls) == 1  # off: the tensor code
        ssao(depth, K, method=method, radius=radius, compile=True)
        assert len(calls) == 2  # compile=True asks for it whatever the switch
    finally:
        native.set_native(True)
    with pytest.raises(TypeError, match="enabled must be a bool"):
        native.set_native(1)


def test_environment_switches_the_default_off(tmp_path):
    import subprocess
    import sys

    script = "import ssao_torch.native as n; print(n.get_native())"
    env = {**__import__("os").environ, "SSAO_TORCH_NATIVE": "0"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "False"


def test_build_is_cached_by_source_and_written_whole(monkeypatch, tmp_path):
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path))
    first = native._build(gtao_native._SOURCE)
    assert first.parent == tmp_path / "native" and first.suffix == ".so"
    assert native._build(gtao_native._SOURCE) == first  # found, not rebuilt
    assert [p.name for p in (tmp_path / "native").iterdir()] == [first.name]  # no partial file left
    copy = tmp_path / "copy"
    copy.mkdir()
    header = gtao_native._SOURCE.with_name("slice_kernel.h")
    (copy / "gtao_kernel.c").write_text(gtao_native._SOURCE.read_text())
    (copy / header.name).write_text(header.read_text() + "\n/* changed */\n")
    assert native._build(copy / "gtao_kernel.c") != first  # a header is part of the source


def test_a_header_included_from_another_folder_is_part_of_the_key(monkeypatch, tmp_path):
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "methods").mkdir()
    header = gtao_native._SOURCE.with_name("slice_kernel.h")
    (tmp_path / "methods" / header.name).write_text(header.read_text())
    kernel = tmp_path / "kernel.c"
    kernel.write_text('#include "methods/slice_kernel.h"\nint one(void) { return 1; }\n')
    first = native._build(kernel)
    (tmp_path / "methods" / header.name).write_text(header.read_text() + "\n/* changed */\n")
    assert native._build(kernel) != first


def test_pointer_needs_contiguous_cpu_tensors():
    with pytest.raises(ValueError, match="contiguous CPU tensors"):
        native.pointer(torch.zeros(4, 4).t())


@pytest.mark.parametrize("method", MODULES)
@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (7, 1), (2, 3), (5, 4)])
def test_tiny_images_equal_the_tensor_code(monkeypatch, method, shape):
    from ssao_torch.camera import intrinsics_from_fov

    h, w = shape
    depth = 2.0 + torch.rand(1, 1, h, w, generator=torch.Generator().manual_seed(h * 10 + w))
    if h * w > 2:
        depth[0, 0, 0, 0] = 0.0  # a background pixel
    K = intrinsics_from_fov(60.0, h, w)
    calls = _spy(monkeypatch, method)
    got = ssao(depth, K, method=method, radius=0.5)
    assert calls and torch.isfinite(got).all()
    torch.testing.assert_close(got, _tensor_code(depth, K, method=method, radius=0.5), atol=1e-5, rtol=0.0)


@pytest.mark.parametrize("method", MODULES)
def test_non_contiguous_depth(monkeypatch, method):
    depth, K, radius = _view("contact")
    transposed = depth.transpose(2, 3).contiguous().transpose(2, 3)  # the same values, column-major storage
    assert not transposed.is_contiguous()
    calls = _spy(monkeypatch, method)
    got = ssao(transposed, K, method=method, radius=radius)
    assert calls and got.is_contiguous()
    assert torch.equal(got, ssao(depth, K, method=method, radius=radius))


def test_views_beyond_the_kernels_limits_run_the_tensor_code(monkeypatch):
    from ssao_torch.methods import slice_native

    depth, K, radius = _view("contact")
    calls = _spy(monkeypatch, "gtao")
    monkeypatch.setattr(slice_native, "MAX_SIDE", W - 1)
    ssao(depth, K, method="gtao", radius=radius)
    monkeypatch.setattr(slice_native, "MAX_SIDE", W)
    monkeypatch.setattr(slice_native, "MAX_PIXELS", H * W)
    ssao(depth, K, method="gtao", radius=radius)
    assert not calls
    monkeypatch.setattr(slice_native, "MAX_PIXELS", H * W + 1)
    ssao(depth, K, method="gtao", radius=radius)
    assert len(calls) == 1


def test_compiler_command_with_arguments_and_one_that_writes_nothing(monkeypatch, tmp_path):
    import shutil

    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", f"{shutil.which('cc') or shutil.which('gcc')} -DSSAO_TORCH_TEST=1")
    built = native._build(gtao_native._SOURCE)  # a command, not only a program
    assert built.stat().st_size > 0 and built.stat().st_mode & 0o044  # readable by a shared cache's other users
    monkeypatch.setenv("CC", shutil.which("true"))
    with pytest.raises(RuntimeError, match="wrote no library"):
        native._build(gtao_native._SOURCE)
    assert sorted(p.name for p in (tmp_path / "native").iterdir()) == [built.name]  # nothing empty kept


def test_learned_prior_runs_the_soft_kernel(monkeypatch):
    """Method ``"learned"``'s prior is gtao in soft mode: without a gradient the soft kernel
    computes it, with the same result as the tensor code; with one, the tensor code does."""
    depth, K, radius = _view("overhang")
    reference = _tensor_code(depth, K, method="learned", radius=radius)
    calls = _spy(monkeypatch, "gtao")
    got = ssao(depth, K, method="learned", radius=radius)
    assert len(calls) == 1 and calls[0][3].soft
    _agrees(got, reference)
    depth = depth.clone().requires_grad_(True)
    ssao(depth, K, method="learned", radius=radius).sum().backward()
    assert len(calls) == 1 and depth.grad.abs().sum() > 0


@pytest.mark.parametrize("name", ["contact", "thin", "depth_range"])
def test_learned_features_equal_the_tensor_code(name):
    """``learned``'s per-sample features (``learned_kernel.c``) against its tensor code: float
    rounding, which the ``tanh(4 a)`` of a read on a silhouette (the bilinear depth jumps
    there) magnifies for a few pixels; its gate and prior features are the tensor code's."""
    from ssao_torch.api import prepare
    from ssao_torch.methods import learned, learned_native

    depth, K, radius = _view(name)
    call = prepare(depth, K, method="learned", radius=radius)
    prior = learned.prior_visibility(call.frame, call.radius)
    assert learned_native.applies(call.frame, call.radius)
    with native.using(False):
        want = learned.learned_features(call.frame, call.radius, prior)
    for rows in (None, (5, 17)):  # every row, and a band
        got = learned.learned_features(call.frame, call.radius, prior, rows=rows)
        diff = (got - (want if rows is None else want[:, :, rows[0]:rows[1]])).abs()
        assert (diff > 1e-4).float().mean() <= 0.002 and diff.max() < 0.01, diff.max()


def test_learned_features_kernel_does_not_apply(monkeypatch):
    from ssao_torch.api import prepare
    from ssao_torch.methods import learned_native

    monkeypatch.setattr(learned_native, "native_taps", lambda *args: pytest.fail("the kernel ran"))
    depth, K, radius = _view("contact")
    with torch.enable_grad():
        ssao(depth.clone().requires_grad_(True), K, method="learned", radius=radius).sum().backward()
    ssao(depth.double(), K.double(), method="learned", radius=radius)
    ortho = torch.tensor([[40.0, 0.0, W / 2], [0.0, 40.0, H / 2], [0.0, 0.0, 1.0]])
    ssao(depth, ortho, method="learned", radius=radius, orthographic=True)
    assert not learned_native.applies(prepare(depth.double(), K.double(), method="learned", radius=radius).frame,
                                      torch.tensor([radius], dtype=torch.float64))


def test_small_work_runs_in_the_calling_thread():
    import threading

    seen = []
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        native.parallel_rows(64, lambda view, a, b: seen.append(threading.get_ident()), views=2,
                             work=native.THREAD_WORK - 1)
        assert set(seen) == {threading.get_ident()} and len(seen) == 2  # one band per view, here
        seen.clear()
        native.parallel_rows(64, lambda view, a, b: seen.append(threading.get_ident()), views=2,
                             work=native.THREAD_WORK)
        assert threading.get_ident() not in seen and len(seen) == 8  # four bands per thread, on the pool
    finally:
        torch.set_num_threads(previous)


def test_kernels_build_with_openmp_where_the_compiler_has_it(tmp_path):
    probe = tmp_path / "probe.c"
    probe.write_text("#include <omp.h>\nint threads(void) { return omp_get_max_threads(); }\n")
    has_openmp = subprocess.run([*native.compiler(), "-fopenmp", "-shared", "-fPIC", "-o", str(tmp_path / "p.so"),
                                 str(probe)], capture_output=True).returncode == 0
    depth, K, radius = _view("stairs")
    ssao(depth, K, method="gtao", radius=radius)
    assert native._openmp[str(gtao_native._SOURCE)] is has_openmp


def _vectorised_loops(source, extra: tuple[str, ...], out) -> int:
    """The loops GCC reports vectorised (``-fopt-info-vec-optimized``) in a build of ``source``."""
    cc = native.compiler()
    result = subprocess.run([*cc, *native.FLAGS, *native.vector_flags(), *extra, "-fopt-info-vec-optimized", "-o",
                             str(out), str(source), "-lm"], capture_output=True, text=True, check=True)
    return result.stderr.count("loop vectorized")


@pytest.mark.parametrize("source", sorted({*Path(native.__file__).parent.glob("*_kernel.c"),
                                           *Path(native.__file__).parent.glob("methods/*_kernel.c")}),
                         ids=lambda p: p.name)
def test_the_openmp_build_vectorises_the_loops_the_plain_build_does(source, tmp_path):
    """OpenMP outlines the parallel region into a function of its own; a band function compiled
    into it loses its pointers' restrict and its loops their vectors (BAND_FUNCTION keeps it
    out). GCC says which loops it vectorised: the same number in both builds."""
    version = subprocess.run([*native.compiler(), "--version"], capture_output=True, text=True).stdout
    if "gcc" not in version.lower() and "free software foundation" not in version.lower():
        pytest.skip("the vectorisation report checked here is GCC's (-fopt-info-vec)")
    plain = _vectorised_loops(source, (), tmp_path / "plain.so")
    assert plain > 0
    assert _vectorised_loops(source, native.OPENMP_FLAGS, tmp_path / "openmp.so") == plain


def test_a_build_without_openmp_runs_its_bands_on_python_threads(monkeypatch, tmp_path):
    depth, K, radius = _view("stairs")
    want = ssao(depth, K, method="gtao", radius=radius)  # the library already loaded (OpenMP here)
    build_without_openmp(monkeypatch, tmp_path)
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        got = ssao(depth, K, method="gtao", radius=radius)
    finally:
        torch.set_num_threads(previous)
    assert native._openmp[str(gtao_native._SOURCE)] is False
    assert torch.equal(got, want)
    assert list(tmp_path.rglob("gtao_kernel-*.failed"))  # the failed flags are not tried again


@pytest.mark.parametrize("angles", ["original", "even"])
def test_auerbach_kernel_without_a_radius(monkeypatch, angles):
    """The 2008 shader's own pixel radii: the kernel with a scale of 1."""
    (d1, k1, _), (d2, k2, _) = _view("contact"), _view("stairs")
    depth, K = torch.cat((d1, d2)), torch.stack((k1, k2))
    calls = _spy(monkeypatch, "auerbach")
    got = ssao(depth, K, method="auerbach", radius=None, angles=angles)
    assert len(calls) == 1
    _agrees(got, _tensor_code(depth, K, method="auerbach", radius=None, angles=angles))
    assert got.min() < 0.9  # it occludes somewhere


def test_the_raw_seed_kernel_is_native_on_the_default_path(monkeypatch):
    from ssao_torch import auerbach_occlusion

    calls = []
    real = auerbach_native.native_occlusion
    monkeypatch.setattr(auerbach, "native_occlusion", lambda *args: calls.append(args) or real(*args))
    buffer = torch.cat((_view("stairs")[0], _view("corner")[0])) + 0.0
    buffer[0, 0, :4, :6] = 0.0  # background: no occlusion there
    got = auerbach_occlusion(buffer)
    assert len(calls) == 1
    with native.using(False):
        want = auerbach_occlusion(buffer)
    assert len(calls) == 1  # the switch off: the phase planes
    diff = (got - want).abs()  # occlusion in [0, 24]: a ratio within rounding of the window's ends moves 1.5
    assert (diff > 1e-3).float().mean() <= 0.002 and diff.max() <= 1.5
    assert got.max() > 1.0 and torch.equal(got[0, 0, :4, :6], torch.zeros(4, 6))
    auerbach_occlusion(buffer, soft=True)  # soft: the tensor code
    auerbach_occlusion(buffer.double())  # float64: the tensor code
    assert len(calls) == 1


def test_auerbach_kernel_with_an_orthographic_camera(monkeypatch):
    """auerbach reads no camera but its pixels per unit: the kernel takes orthographic views too."""
    depth, _, radius = _view("stairs")
    K = torch.tensor([[40.0, 0.0, W / 2], [0.0, 40.0, H / 2], [0.0, 0.0, 1.0]])
    calls = _spy(monkeypatch, "auerbach")
    got = ssao(depth, K, method="auerbach", radius=radius, orthographic=True)
    assert len(calls) == 1
    _agrees(got, _tensor_code(depth, K, method="auerbach", radius=radius, orthographic=True))
