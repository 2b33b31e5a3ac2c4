"""Gradients of every method: float64 gradcheck of the soft mode, finite gradients on
hostile inputs, and the straight-through option (hard forward, soft backward).

Every test is parametrised over ``ssao_torch.METHODS``, so a new method is checked as soon
as it is registered. Images are tiny (6 x 7) and sample counts are cut down for speed.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

import ssao_torch
from ssao_torch.api import gtao_bent_normals, make_settings
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.methods import REGISTRY
from ssao_torch.ops import Ops
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

H, W = 6, 7
RADIUS = 0.6
# Integer settings that count samples: cut to this many for speed (if the method accepts it).
_COUNT_WORDS = ("sample", "slice", "step", "direction", "tap", "ring", "count", "spp")
_FEW = 2
# gradcheck needs a function that is smooth at its step eps = 1e-6: a soft temperature this
# many times the method's default keeps every sigmoid wide compared with eps.
_SMOOTH_FACTOR = 8.0


def _fast_settings(method: str) -> dict:
    """Small sample counts for ``method`` (only the ones its settings accept)."""
    cls = REGISTRY[method].settings
    chosen = {}
    for f in dataclasses.fields(cls):
        default = f.default  # None: a preset chooses the count
        if default is not None and (isinstance(default, bool) or not isinstance(default, int) or default <= _FEW):
            continue
        if any(word in f.name.lower() for word in _COUNT_WORDS):
            try:
                make_settings(method, **chosen, **{f.name: _FEW})
            except (ValueError, TypeError):
                continue
            chosen[f.name] = _FEW
    return chosen


def _smooth_temperature(method: str) -> float:
    return _SMOOTH_FACTOR * REGISTRY[method].settings.DEFAULT_TEMPERATURE


def _tensor_settings(method: str) -> list[str]:
    """The continuous settings documented as accepting tensors (excluding temperature)."""
    cls = REGISTRY[method].settings
    return [f.name for f in dataclasses.fields(cls)
            if "Tensor" in str(f.type) and f.name != "temperature" and isinstance(f.default, (int, float))
            and not isinstance(f.default, bool)]


def _scene(dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """A tilted, slightly rough floor with a raised block (a depth discontinuity), one
    background pixel of each kind (< 0, NaN) and a mask of the farthest valid pixel.

    Returns:
        depth ``(1, 1, H, W)`` and ``anchor`` ``(1, 1, H, W)`` bool: the farthest valid pixel,
        held fixed in gradcheck because the background fill (far behind the scene, no
        gradient by contract) is computed from it.
    """
    g = torch.Generator().manual_seed(7)
    v = torch.arange(H, dtype=dtype).view(H, 1)
    u = torch.arange(W, dtype=dtype).view(1, W)
    depth = 2.0 + 0.15 * v + 0.05 * u + 0.02 * torch.rand(H, W, generator=g, dtype=dtype)
    depth[1:3, 2:5] -= 0.4  # a block in front of the floor
    depth[0, 0] = -1.0
    depth[H - 1, W - 1] = float("nan")
    depth = depth.view(1, 1, H, W)
    finite = torch.nan_to_num(depth, nan=-1.0)
    anchor = finite == finite.max()
    return depth, anchor


def _K(dtype=torch.float64) -> torch.Tensor:
    return intrinsics_from_fov(60.0, H, W, dtype=dtype)


def _K_from(params: torch.Tensor) -> torch.Tensor:
    """``(4,)`` fx, fy, cx, cy -> ``(3, 3)`` K (gradcheck must not perturb the last row)."""
    zero, one = params.new_zeros(()), params.new_ones(())
    fx, fy, cx, cy = params.unbind()
    return torch.stack((torch.stack((fx, zero, cx)), torch.stack((zero, fy, cy)),
                        torch.stack((zero, zero, one))))


def _normals(depth: torch.Tensor) -> torch.Tensor:
    """Unit normals facing the camera, tilted off the floor's by a fixed pattern."""
    g = torch.Generator().manual_seed(3)
    n = torch.tensor([0.0, -0.6, -0.8], dtype=depth.dtype).view(1, 3, 1, 1)
    n = n + 0.2 * torch.rand(1, 3, H, W, generator=g, dtype=depth.dtype)
    return n / n.norm(dim=1, keepdim=True)


def _run(method, depth, K, radius=RADIUS, normals=None, **settings):
    merged = {**_fast_settings(method), "temperature": _smooth_temperature(method), **settings}
    return ssao_torch.ssao(depth, K, method=method, radius=radius, soft=True, normals=normals, **merged)


def _gradcheck(fn, inputs, fast: bool = False) -> bool:
    """float64 gradcheck; ``fast`` checks a random projection ``v^T J u`` of the Jacobian
    (one backward pass instead of one per output pixel: for few inputs, many inputs or slow
    functions). The depth, whose Jacobian is square and structured, gets the full check."""
    return torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-3, fast_mode=fast)


@pytest.mark.parametrize("method", ssao_torch.METHODS)
class TestGradcheck:
    """float64 gradcheck of the soft mode, one differentiable input at a time."""

    def test_depth(self, method):
        depth, anchor = _scene()
        K = _K()
        x = depth.clone().requires_grad_()
        assert _gradcheck(lambda d: _run(method, torch.where(anchor, depth, d), K), (x,))

    def test_depth_with_denoise(self, method):
        depth, anchor = _scene()
        K = _K()
        x = depth.clone().requires_grad_()
        assert _gradcheck(lambda d: _run(method, torch.where(anchor, depth, d), K, denoise=1), (x,), fast=True)

    def test_intrinsics(self, method):
        depth, _ = _scene()
        K = _K()
        params = torch.stack((K[0, 0], K[1, 1], K[0, 2], K[1, 2])).clone().requires_grad_()
        assert _gradcheck(lambda p: _run(method, depth, _K_from(p)), (params,), fast=True)

    def test_radius(self, method):
        depth, _ = _scene()
        K = _K()
        radius = torch.tensor(RADIUS, dtype=torch.float64, requires_grad=True)
        assert _gradcheck(lambda r: _run(method, depth, K, radius=r), (radius,), fast=True)

    def test_radius_per_batch_item(self, method):
        depth, _ = _scene()
        depth2 = torch.cat((depth, depth.flip(-1)))  # (2, 1, H, W)
        radius = torch.tensor([RADIUS, 0.8 * RADIUS], dtype=torch.float64, requires_grad=True)
        assert _gradcheck(lambda r: _run(method, depth2, _K(), radius=r), (radius,), fast=True)

    def test_temperature(self, method):
        depth, _ = _scene()
        tau = torch.tensor(_smooth_temperature(method), dtype=torch.float64, requires_grad=True)
        assert _gradcheck(lambda t: _run(method, depth, _K(), temperature=t), (tau,), fast=True)

    def test_normals(self, method):
        depth, _ = _scene()
        n = _normals(depth).requires_grad_()
        assert _gradcheck(lambda n: _run(method, depth, _K(), normals=n), (n,), fast=True)

    def test_tensor_settings(self, method):
        """Every continuous setting documented as accepting a tensor (e.g. strength)."""
        depth, _ = _scene()
        for name in _tensor_settings(method):
            default = float(getattr(REGISTRY[method].settings, name))
            # A default of 0 may sit on the edge of the setting's range: step inside it.
            value = torch.tensor(default or 0.05, dtype=torch.float64, requires_grad=True)
            assert _gradcheck(lambda s: _run(method, depth, _K(), **{name: s}), (value,), fast=True), name

    def test_gradients_are_not_all_zero(self, method):
        """The checks above would pass trivially on a constant: depth and radius matter."""
        depth, _ = _scene()
        x = depth.clone().requires_grad_()
        radius = torch.tensor(RADIUS, dtype=torch.float64, requires_grad=True)
        _run(method, x, _K(), radius=radius).sum().backward()
        assert float(x.grad.abs().sum()) > 0
        assert float(radius.grad.abs()) > 0


# --------------------------------------------------------------------------- hostile inputs


def _hostile_depths(dtype=torch.float64) -> dict[str, torch.Tensor]:
    """Depth maps that break naive code: every kind of background, exact planes (zero
    differences), grazing floors, huge discontinuities, single pixels and thin images."""
    K = intrinsics_from_fov(70.0, 8, 9, dtype=dtype)
    v = torch.arange(8, dtype=dtype).view(8, 1)
    u = torch.arange(9, dtype=dtype).view(1, 9)
    rays_y = (v - K[1, 2]) / K[1, 1]  # y of the ray through each row at z = 1
    grazing = torch.where(rays_y > 1e-3, 1.0 / rays_y.clamp_min(1e-3), torch.zeros_like(rays_y)).expand(8, 9)
    mixed = (2.0 + 0.1 * u).expand(8, 9).clone()
    mixed[0, :3] = torch.tensor([0.0, -1.0, float("nan")], dtype=dtype)
    mixed[1, :2] = torch.tensor([float("inf"), float("-inf")], dtype=dtype)
    cliff = torch.full((8, 9), 1e3, dtype=dtype)
    cliff[:, :4] = 1e-3
    single = torch.zeros(8, 9, dtype=dtype)
    single[4, 4] = 2.0
    return {
        "fronto_plane": torch.full((8, 9), 3.0, dtype=dtype),
        "grazing_floor": grazing,
        "backgrounds": mixed,
        "cliff_1e-3_to_1e3": cliff,
        "single_pixel": single,
        "all_background": torch.zeros(8, 9, dtype=dtype),
        "row": 2.0 + 0.1 * u.expand(1, 9),
        "column": 2.0 + 0.1 * v.expand(8, 1),
    }


_HOSTILE = _hostile_depths()
_MODES = {"soft": dict(soft=True), "hard": dict(soft=False),
          "straight_through": dict(soft=True, straight_through=True)}


def _all_grads(method, depth_hw, mode, normals=None):
    depth = depth_hw.view(1, 1, *depth_hw.shape).clone().requires_grad_()
    h, w = depth_hw.shape
    K = intrinsics_from_fov(70.0, h, w, dtype=depth.dtype).requires_grad_()
    radius = torch.tensor(0.5, dtype=depth.dtype, requires_grad=True)
    n = None if normals is None else normals.clone().requires_grad_()
    vis = ssao_torch.ssao(depth, K, method=method, radius=radius, normals=n, **_fast_settings(method),
                          **_MODES[mode])
    _backward(vis)
    return vis, depth, K, radius, n


def _backward(vis: torch.Tensor) -> None:
    """Backpropagate a weighted sum of ``vis``. A hard-mode image that is piecewise constant
    in every input (no graph at all) has zero gradients: nothing to propagate."""
    if vis.requires_grad:
        (vis * torch.linspace(0.5, 1.5, vis.numel(), dtype=vis.dtype).view_as(vis)).sum().backward()


@pytest.mark.parametrize("method", ssao_torch.METHODS)
@pytest.mark.parametrize("mode", list(_MODES))
@pytest.mark.parametrize("case", list(_HOSTILE))
def test_hostile_inputs_give_finite_gradients(method, mode, case):
    depth_hw = _HOSTILE[case]
    vis, depth, K, radius, _ = _all_grads(method, depth_hw, mode)
    valid = torch.isfinite(depth.detach()) & (depth.detach() > 0)
    assert bool(torch.isfinite(vis).all()) and bool(((vis >= 0) & (vis <= 1)).all())
    assert bool((vis[~valid] == 1).all())
    for name, t in (("depth", depth), ("K", K), ("radius", radius)):
        assert _finite_grad(t, mode), f"non-finite gradient for {name}"
    assert depth.grad is None or bool((depth.grad[~valid] == 0).all()), "gradient flowed into background pixels"


def _finite_grad(t: torch.Tensor, mode: str) -> bool:
    """Soft modes must reach every input; a hard-mode image may be piecewise constant in an
    input (no path to it: a zero gradient)."""
    if t.grad is None:
        return mode == "hard"
    return bool(torch.isfinite(t.grad).all())


@pytest.mark.parametrize("method", ssao_torch.METHODS)
def test_hostile_inputs_float32(method):
    """The same cases in float32, where clamps like 1e-30 and tiny differences round."""
    for case, depth_hw in _hostile_depths(torch.float32).items():
        for mode in _MODES:
            vis, depth, K, radius, _ = _all_grads(method, depth_hw, mode)
            assert bool(torch.isfinite(vis).all()), f"{case}, {mode}: non-finite visibility"
            for name, t in (("depth", depth), ("K", K), ("radius", radius)):
                assert _finite_grad(t, mode), f"{case}, {mode}: non-finite gradient for {name}"


def _hostile_normals(dtype=torch.float64) -> dict[str, torch.Tensor]:
    """Normals that are zero, NaN, facing away, or perpendicular to the view ray."""
    n = torch.zeros(1, 3, 8, 9, dtype=dtype)
    n[:, 2] = -1.0
    zero = n.clone()
    zero[:, :, 2:5, 2:5] = 0.0
    nan = n.clone()
    nan[:, :, 3, 3] = float("nan")
    away = -n
    edge_on = torch.zeros_like(n)
    edge_on[:, 0] = 1.0  # perpendicular to the optical axis: grazing
    return {"zero": zero, "nan": nan, "facing_away": away, "edge_on": edge_on}


_HOSTILE_NORMALS = _hostile_normals()


@pytest.mark.parametrize("method", ssao_torch.METHODS)
@pytest.mark.parametrize("mode", ["soft", "hard"])
@pytest.mark.parametrize("case", list(_HOSTILE_NORMALS))
def test_hostile_normals_give_finite_gradients(method, mode, case):
    depth_hw = _HOSTILE["backgrounds"]
    vis, depth, K, radius, n = _all_grads(method, depth_hw, mode, normals=_HOSTILE_NORMALS[case])
    assert bool(torch.isfinite(vis).all())
    for name, t in (("depth", depth), ("K", K), ("radius", radius)):
        assert _finite_grad(t, mode), f"non-finite gradient for {name}"
    # A method that ignores normals leaves their gradient None.
    assert n.grad is None or bool(torch.isfinite(n.grad).all()), "non-finite gradient for normals"


# --------------------------------------------------------------------------- straight-through


class TestStraightThroughOps:
    """Each operator: the hard value forward, exactly the soft operator's gradient backward."""

    @pytest.mark.parametrize("op,args", [
        ("step", ()), ("window", (-0.3, 0.4)), ("relu", ()), ("clamp", (-0.3, 0.4)),
        ("maximum", (1,)), ("minimum", (1,)),
    ])
    def test_forward_hard_backward_soft(self, op, args):
        x = torch.linspace(-1.0, 1.0, 24, dtype=torch.float64).view(4, 6)
        weights = torch.linspace(0.2, 2.0, 24, dtype=torch.float64).view(4, 6)
        hard = getattr(Ops(soft=False), op)(x, *args)
        results = {}
        for name, ops in (("soft", Ops(soft=True, temperature=0.2)),
                          ("st", Ops(soft=True, temperature=0.2, straight_through=True))):
            xi = x.clone().requires_grad_()
            y = getattr(ops, op)(xi, *args)
            (y * weights[:, 0] if y.dim() == 1 else y * weights).sum().backward()
            results[name] = (y.detach(), xi.grad)
        torch.testing.assert_close(results["st"][0], hard, rtol=0, atol=1e-15)
        torch.testing.assert_close(results["st"][1], results["soft"][1], rtol=0, atol=1e-15)
        assert not torch.allclose(results["soft"][0], hard)


def _smooth(method: str) -> bool:
    """The method is one smooth function, with no separate soft mode (its settings' ``SMOOTH``)."""
    return getattr(REGISTRY[method].settings, "SMOOTH", False)


@pytest.mark.parametrize("method", ssao_torch.METHODS)
class TestStraightThroughMethod:
    def test_forward_equals_hard(self, method):
        depth, _ = _scene()
        settings = _fast_settings(method)
        hard = ssao_torch.ssao(depth, _K(), method=method, radius=RADIUS, **settings)
        st = ssao_torch.ssao(depth, _K(), method=method, radius=RADIUS, soft=True, straight_through=True,
                             **settings)
        soft = ssao_torch.ssao(depth, _K(), method=method, radius=RADIUS, soft=True, **settings)
        torch.testing.assert_close(st, hard, rtol=0, atol=1e-12)
        if _smooth(method):  # one smooth function: soft is hard
            torch.testing.assert_close(soft, hard, rtol=0, atol=0)
            return
        assert not torch.allclose(soft, hard, atol=1e-6), "soft mode should differ from hard here"

    def test_without_soft_flag_still_gives_soft_gradients(self, method):
        """``straight_through=True`` alone means hard forward, soft backward."""
        depth, _ = _scene()
        grads = []
        for soft in (True, False):
            x = depth.clone().requires_grad_()
            ssao_torch.ssao(x, _K(), method=method, radius=RADIUS, soft=soft, straight_through=True,
                            **_fast_settings(method)).sum().backward()
            grads.append(x.grad)
        torch.testing.assert_close(grads[0], grads[1], rtol=0, atol=0)

    def test_backward_follows_soft(self, method):
        """Backward uses the soft operators' derivatives (evaluated at the hard values), so the
        gradient is non-zero where the hard one is zero and points like the soft gradient."""
        depth, _ = _scene()
        settings = _fast_settings(method)
        grads = {}
        for name, mode in (("hard", dict(soft=False)), ("soft", dict(soft=True)),
                           ("st", dict(soft=True, straight_through=True))):
            x = depth.clone().requires_grad_()
            _backward(ssao_torch.ssao(x, _K(), method=method, radius=RADIUS, **mode, **settings))
            grads[name] = torch.zeros_like(x).flatten() if x.grad is None else torch.nan_to_num(x.grad).flatten()
        st, soft = grads["st"], grads["soft"]
        assert bool(torch.isfinite(st).all())
        if _smooth(method):  # one smooth function: every mode has the same, non-zero, gradient
            torch.testing.assert_close(st, grads["hard"], rtol=0, atol=0)
            assert float(st.abs().max()) > 0
            return
        assert float((st - grads["hard"]).abs().max()) > 0
        cosine = float(st @ soft / (st.norm() * soft.norm()).clamp_min(1e-30))
        assert cosine > 0.5, f"straight-through gradient does not follow the soft one (cos = {cosine:.3f})"


# --------------------------------------------------------------------------- bent normals


class TestGTAOBentNormals:
    """``gtao_bent_normals``: both outputs differentiable in soft mode, finite everywhere."""

    def _call(self, depth, K, **kw):
        settings = {**_fast_settings("gtao"), "temperature": _smooth_temperature("gtao"), **kw}
        return gtao_bent_normals(depth, K, radius=RADIUS, soft=True, **settings)

    def test_gradcheck_depth(self):
        depth, anchor = _scene()
        x = depth.clone().requires_grad_()
        assert _gradcheck(lambda d: self._call(torch.where(anchor, depth, d), _K()), (x,), fast=True)

    def test_gradcheck_normals(self):
        depth, _ = _scene()
        n = _normals(depth).requires_grad_()
        assert _gradcheck(lambda n: self._call(depth, _K(), normals=n), (n,), fast=True)

    @pytest.mark.parametrize("case", list(_HOSTILE))
    def test_hostile_inputs(self, case):
        depth = _HOSTILE[case].view(1, 1, *_HOSTILE[case].shape).clone().requires_grad_()
        K = intrinsics_from_fov(70.0, *_HOSTILE[case].shape, dtype=depth.dtype)
        vis, bent = self._call(depth, K)
        assert bool(torch.isfinite(vis).all()) and bool(torch.isfinite(bent).all())
        (vis.sum() + bent.sum()).backward()
        assert bool(torch.isfinite(depth.grad).all())
