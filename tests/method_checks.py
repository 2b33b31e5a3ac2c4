"""Shared pieces of the per-method tests in tests/methods/: slow-reference arithmetic in plain
Python (bilinear reads, projection, sigmoids), a bumpy test scene, and checks that take a
method name and its settings (the point-tap methods crytek, hemisphere, hbao and sao use them).
"""

from __future__ import annotations

import functools
import math

import pytest
import torch

import analytic
from ssao_torch import SSAO, native, ssao
from ssao_torch.methods.point_taps import VALUES_PER_TAP
from ssao_torch.sampling import memory_budget


#: each method kernel's switch, ``module.name``: whether its native kernel computes a call
NATIVE_SWITCHES = ("ssao_torch.methods.gtao.applies", "ssao_torch.methods.bitmask.applies",
                   "ssao_torch.methods.hbao.applies", "ssao_torch.methods.hemisphere.applies",
                   "ssao_torch.methods.crytek.applies", "ssao_torch.methods.sao.applies",
                   "ssao_torch.methods.auerbach.applies",
                   "ssao_torch.methods.learned_native.applies", "ssao_torch.methods.bitmask_ranges.applies",
                   "ssao_torch.methods.sector_union_native.applies", "ssao_torch.methods.taps_native.applies")


@functools.lru_cache(maxsize=None)
def scene_view(name: str, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor, float]:
    """A built-in scene's depth ``(1, 1, height, width)``, ``K`` and radius (rendered once per size)."""
    from ssao_torch.truth.scenes import load_scene, scene_views

    scene = load_scene(name)
    depth, K, _ = scene_views(scene, height, width)
    return depth, K, scene.radius


def native_kernels_off(monkeypatch) -> None:
    """Every method's native kernel off (a test of the tensor code, fused or eager), whatever
    the call; the normals' kernel, outside the methods, stays."""
    for switch in NATIVE_SWITCHES:
        monkeypatch.setattr(switch, lambda *args: False)


def build_without_openmp(monkeypatch, cache) -> None:
    """The native kernels built afresh into ``cache`` (a folder) with an OpenMP build that
    fails, so that each loads its plain build, whose bands run on Python threads at any size
    (``THREAD_WORK`` 0)."""
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(cache))
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_openmp", {})
    monkeypatch.setattr(native, "OPENMP_FLAGS", ("-fno-such-flag-ssao-torch",))  # the OpenMP build fails
    monkeypatch.setattr(native, "THREAD_WORK", 0)


def recorded_outputs(patch, module, name: str) -> list:
    """Patches ``module.name`` (through the monkeypatch ``patch``) to record what each call
    returns (the real function runs): the list of outputs, in call order."""
    outputs = []
    real = getattr(module, name)

    def recording(*args):
        out = real(*args)
        outputs.append(out)
        return out

    patch.setattr(module, name, recording)
    return outputs


def kernel_and_tensor_code(module, name: str, compute):
    """``compute()`` with the native kernel ``module.name`` (checked to have run once) and
    with the tensor code (:func:`ssao_torch.native.using` False): the two results."""
    with pytest.MonkeyPatch.context() as patch:
        calls = recorded_outputs(patch, module, name)
        got = compute()
    assert len(calls) == 1  # the kernel ran
    with native.using(False):
        return got, compute()


def bilinear_pixels(img: list[list[float]], x: float, y: float) -> float:
    """Bilinear read at pixel coordinates (centres at integers), clamp-to-edge."""
    h, w = len(img), len(img[0])
    x, y = min(max(x, 0.0), w - 1.0), min(max(y, 0.0), h - 1.0)
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    return ((img[y0][x0] * (1 - fx) + img[y0][x1] * fx) * (1 - fy)
            + (img[y1][x0] * (1 - fx) + img[y1][x1] * fx) * fy)


def project(K: list[list[float]], q: list[float], z_pixel: float) -> tuple[float, float]:
    """Pixel coordinates of view-space point q (the denominator guarded as documented)."""
    z = max(q[2], 1e-3 * z_pixel)
    return (K[0][0] * q[0] + K[0][1] * q[1]) / z + K[0][2], K[1][1] * q[1] / z + K[1][2]


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def soft_clamp01(x: float, tau: float) -> float:
    softplus = lambda t: max(t, 0.0) + math.log1p(math.exp(-abs(t)))  # noqa: E731
    return tau * softplus(x / tau) - tau * softplus((x - 1.0) / tau)


def pixels(depth: torch.Tensor, K: torch.Tensor):
    """Every pixel of a batch: ``(b, v, u, z, p, img)`` with ``p`` its view-space point."""
    Kl = K.tolist()
    for bi in range(depth.shape[0]):
        img = depth[bi, 0].tolist()
        for v in range(depth.shape[2]):
            for u in range(depth.shape[3]):
                z = img[v][u]
                yield bi, v, u, z, [(u - Kl[0][2]) / Kl[0][0] * z, (v - Kl[1][2]) / Kl[1][1] * z, z], img


def bumpy(b: int, h: int, w: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A crease with smooth bumps and a raised block: many partly occluded pixels."""
    depth, K, _ = analytic.crease(h, w)
    g = torch.Generator().manual_seed(seed)
    u = torch.linspace(0, 1, w, dtype=torch.float64).view(1, w)
    # no row or column without slope: ties of the normals' one-sided differences are kinks
    bumps = 0.15 * torch.sin(9 * u + 0.7) * (0.5 + torch.rand(b, 1, h, 1, generator=g, dtype=torch.float64))
    block = torch.zeros(1, 1, h, w, dtype=torch.float64)
    block[..., h // 3: h // 2, w // 4: w // 2] = -0.6
    return depth + bumps + block, K


# ---------------------------------------------------------------- checks shared by methods
# (each takes the method name and its settings)


def check_planes_unoccluded(method: str, **settings) -> None:
    for depth, K in (analytic.fronto_plane(), analytic.tilted_plane()):
        vis = ssao(depth, K, method=method, radius=0.5, **settings)
        assert float(vis[depth > 0].min()) > 0.99


def check_crease_darker(method: str, margin: float = 0.1) -> None:
    depth, K, row = analytic.crease()
    vis = ssao(depth, K, method=method, radius=1.0)
    near_crease = vis[0, 0, row - 2: row + 2, 16:48].mean()
    far_floor = vis[0, 0, -3:, 16:48].mean()
    assert float(near_crease) < float(far_floor) - margin


def check_slot_darker(method: str, margin: float) -> None:
    slot, open_floor, K = analytic.slot()
    floor = ((slot - open_floor).abs() < 1e-9) & (torch.arange(48).view(1, 1, 48, 1) > 30)  # slot floor
    a = ssao(slot, K, method=method, radius=0.5)
    b = ssao(open_floor, K, method=method, radius=0.5)
    assert float(a[floor].mean()) < float(b[floor].mean()) - margin


def check_scale_invariance(method: str) -> None:
    depth, K = bumpy(1, 24, 32, seed=0)
    a = ssao(depth, K, method=method, radius=0.5, soft=True)
    b = ssao(depth * 3.0, K, method=method, radius=1.5, soft=True)
    torch.testing.assert_close(a, b)


def check_batch_invariance(method: str) -> None:
    depth, K = bumpy(3, 16, 20, seed=1)
    radius = torch.tensor([0.3, 0.5, 0.8], dtype=torch.float64)
    batched = ssao(depth, K, method=method, radius=radius)
    for i in range(3):
        alone = ssao(depth[i: i + 1], K, method=method, radius=float(radius[i]))
        torch.testing.assert_close(batched[i: i + 1], alone)


def check_soft_converges_to_hard(method: str) -> None:
    depth, K = bumpy(1, 16, 20, seed=2)
    hard = ssao(depth, K, method=method, radius=0.5)
    errors = [float((ssao(depth, K, method=method, radius=0.5, soft=True, temperature=t) - hard).abs().mean())
              for t in (1e-1, 1e-2, 1e-3, 1e-5)]
    assert errors == sorted(errors, reverse=True)
    assert errors[-1] < 2e-3 and errors[0] > 10 * errors[-1]


def check_background(method: str, **settings) -> None:
    """Background pixels read 1; gradients are finite and zero on the background."""
    depth, K = bumpy(1, 16, 20, seed=5)
    depth[..., :, :4] = 0.0
    depth[..., 3, 8] = float("nan")
    depth[..., 4, 9] = float("inf")
    depth[..., 5, 10] = -1.0
    depth.requires_grad_(True)
    radius = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    vis = ssao(depth, K, method=method, radius=radius, soft=True, **settings)
    background = ~(torch.isfinite(depth.detach()) & (depth.detach() > 0))
    assert torch.isfinite(vis).all() and bool((vis[background] == 1).all())
    vis.sum().backward()
    assert torch.isfinite(depth.grad).all() and torch.isfinite(radius.grad).all()
    assert float(depth.grad[background].abs().max()) == 0.0


def check_gradcheck(method: str, **tensor_settings) -> None:
    """float64 gradcheck of the soft mode in depth, radius and the given tensor settings."""
    depth, K = bumpy(1, 5, 6, seed=4)
    radius = torch.tensor([0.6], dtype=torch.float64)
    names = list(tensor_settings)

    def f(d, r, *values):
        return ssao(d, K, method=method, radius=r, soft=True, samples=8, temperature=0.1,
                    **dict(zip(names, values)))

    inputs = [depth, radius, *(torch.tensor(v, dtype=torch.float64) for v in tensor_settings.values())]
    assert torch.autograd.gradcheck(f, tuple(x.requires_grad_(True) for x in inputs))


def check_row_chunks(method: str) -> None:
    """A memory budget small enough for chunks of a few rows changes nothing, nor gradients."""
    depth, K = bumpy(2, 16, 20, seed=7)
    depth.requires_grad_(True)
    whole = ssao(depth, K, method=method, radius=0.6, soft=True)
    (grad_whole,) = torch.autograd.grad(whole.sum(), depth)
    with memory_budget(2 * 8 * 20 * VALUES_PER_TAP * 8 * 3):  # three rows per chunk
        chunked = ssao(depth, K, method=method, radius=0.6, soft=True)
        (grad_chunked,) = torch.autograd.grad(chunked.sum(), depth)
    torch.testing.assert_close(chunked, whole, atol=1e-12, rtol=0)
    torch.testing.assert_close(grad_chunked, grad_whole, atol=1e-12, rtol=0)


def check_module_matches_function(method: str) -> None:
    depth, K = bumpy(1, 12, 12, seed=6)
    torch.testing.assert_close(SSAO(method=method, radius=0.5)(depth, K), ssao(depth, K, method=method, radius=0.5))


def check_seed(method: str) -> None:
    """Another seed moves the noise, not the mean."""
    depth, K = bumpy(1, 12, 12, seed=7)
    a = ssao(depth, K, method=method, radius=0.5, seed=0)
    b = ssao(depth, K, method=method, radius=0.5, seed=1)
    assert not torch.equal(a, b)
    assert abs(float(a.mean() - b.mean())) < 0.05
