"""Calibration: a method's continuous settings fitted to the ray-traced reference.

XeGTAO tuned its defaults offline against a ray tracer; here it is one call. The method
runs in soft mode (``soft=True``: every comparison a sigmoid, so gradients flow) on the
training scenes; Adam (Kingma and Ba, 2015) minimises the mean squared error against the
ray-traced reference over valid pixels; the fitted settings are then scored in hard mode
(what a shader would compute) on the training scenes and on scenes left out of the fit,
beside the defaults.

Which settings can be fitted is read from the declarations of the method's settings
dataclass (:func:`ssao_torch.settings.setting`): the fields declared ``learnable`` (not the
soft mode's own ``temperature``), plus ``"radius_scale"``, a factor on the scene's radius.
Each parameter is kept in its range by a reparametrisation: ``lo + (hi - lo)
sigmoid(theta)`` for the declared (finite) range of a setting, ``lo + exp(theta)`` for
``radius_scale``'s ``(0, inf)``. Ranges are the declared ones unless ``bounds`` gives others.

Example:
    >>> result = fit("auerbach", scenes=("stairs",), held_out=("corner",), params=("strength",),
    ...              iterations=3, height=12, width=16, rays=8, cache_dir=None)
    >>> sorted(result.values)
    ['strength']
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..settings import learnable_fields
from .harness import DEFAULT_CACHE, psnr, ray_traced_reference

__all__ = ["RADIUS_SCALE", "TRAIN_SCENES", "HELD_OUT_SCENES", "FitResult", "tunable_settings", "fit"]

#: the pseudo-setting scaling every scene's radius (1 = the scene's own radius)
RADIUS_SCALE = "radius_scale"
#: scenes the fit sees, and scenes it is scored on without seeing them (see ssao_torch.truth.scenes)
TRAIN_SCENES: tuple[str, ...] = ("contact", "stairs", "thin", "grazing")
HELD_OUT_SCENES: tuple[str, ...] = ("corner", "overhang", "depth_range")

_EPS = 1e-3  # how far inside a range a parameter starts when its default sits on the edge


def tunable_settings(method: str) -> dict[str, float]:
    """The learnable settings of ``method`` (declared ``learnable=True``), with their defaults.

    Returns:
        ``{name: default}``, without the shared soft-mode fields of ``CommonSettings``
        (the temperature shapes the fit's own loss, it is not a setting of the estimate).

    Example:
        >>> tunable_settings("auerbach")
        {'strength': 1.0}
    """
    from ..methods.common import CommonSettings

    cls = _settings_class(method)
    common = {f.name for f in dataclasses.fields(CommonSettings)}
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    return {name: float(defaults[name]) for name in learnable_fields(cls) if name not in common}


def _settings_class(method: str) -> type:
    from ..methods import REGISTRY

    if method not in REGISTRY:
        raise ValueError(f"method must be one of {tuple(REGISTRY)}, got {method!r}")
    return REGISTRY[method].settings


def _bounds(method: str, name: str) -> tuple[float, float]:
    """The declared range of a setting (``"radius_scale"``: ``(0, inf)``)."""
    if name == RADIUS_SCALE:
        return 0.0, math.inf
    return learnable_fields(_settings_class(method))[name].range


@dataclasses.dataclass(frozen=True)
class _Param:
    """One fitted setting: ``value = lo + exp(theta)``, a scaled sigmoid, or ``theta``."""

    name: str
    lo: float
    hi: float
    theta: Tensor

    @classmethod
    def start(cls, name: str, default: float, lo: float, hi: float) -> "_Param":
        if math.isfinite(lo) and math.isfinite(hi):
            p = min(max((default - lo) / (hi - lo), _EPS), 1.0 - _EPS)
            theta = math.log(p / (1.0 - p))
        elif math.isfinite(lo):
            theta = math.log(max(default - lo, _EPS))
        else:
            theta = default
        return cls(name, lo, hi, torch.tensor(theta, dtype=torch.float64, requires_grad=True))

    def value(self) -> Tensor:
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            return self.lo + (self.hi - self.lo) * torch.sigmoid(self.theta)
        if math.isfinite(self.lo):
            return self.lo + torch.exp(self.theta)
        return self.theta


@dataclasses.dataclass(frozen=True)
class FitResult:
    """A fit and its scores (mean PSNR in dB against the ray-traced reference, hard mode).

    Attributes:
        method: the method; values: fitted ``{name: value}``; defaults: the starting values.
        losses: the soft-mode training loss (mean MSE) at every step, before each update.
        train_scenes, held_out_scenes: the scenes of the fit and those left out.
        train_before, train_after: defaults vs fitted on the training scenes.
        held_out_before, held_out_after: the same on the held-out scenes (NaN if none).
    """

    method: str
    values: dict[str, float]
    defaults: dict[str, float]
    losses: tuple[float, ...]
    train_scenes: tuple[str, ...]
    held_out_scenes: tuple[str, ...]
    train_before: float
    train_after: float
    held_out_before: float
    held_out_after: float

    def summary(self) -> str:
        """Two lines: the fitted values and the scores before and after."""
        values = ", ".join(f"{k} {self.defaults[k]:.4g} -> {v:.4g}" for k, v in self.values.items())
        return (f"{self.method}: {values}\n"
                f"  train {self.train_before:.2f} -> {self.train_after:.2f} dB; "
                f"held out {self.held_out_before:.2f} -> {self.held_out_after:.2f} dB (PSNR vs ray-traced, hard mode)")


def _views(names: Sequence[str], height: int, width: int, rays: int, cache_dir) -> list[tuple]:
    """``(depth, K, reference, valid, radius)`` per scene; references from the harness cache."""
    from ..truth.scenes import load_scene, scene_views

    views = []
    for name in names:
        scene = load_scene(name)
        depth, K, _ = scene_views(scene, height, width)
        ref = ray_traced_reference(scene, K, height, width, rays=rays, cache_dir=cache_dir)
        views.append((depth, K, ref, depth > 0, scene.radius))
    return views


def _run(method: str, view: tuple, values: dict, fixed: dict, soft: bool) -> Tensor:
    """``(1, 1, H, W)`` visibility of one view with ``values`` (floats or tensors)."""
    from .. import ssao

    depth, K, _, _, radius = view
    settings = {k: v for k, v in values.items() if k != RADIUS_SCALE}
    r = radius * values.get(RADIUS_SCALE, 1.0)
    return ssao(depth, K, method=method, radius=r, soft=soft, **settings, **fixed)


def _mean_psnr(method: str, views: list, values: dict, fixed: dict) -> float:
    if not views:
        return math.nan
    with torch.no_grad():
        return sum(psnr(_run(method, v, values, fixed, soft=False), v[2], v[3]) for v in views) / len(views)


def fit(method: str, scenes: Sequence[str] = TRAIN_SCENES, *, held_out: Sequence[str] = HELD_OUT_SCENES,
        params: Sequence[str] | None = None, iterations: int = 60, lr: float = 0.05, height: int = 96, width: int = 128,
        rays: int = 128, bounds: dict[str, tuple[float, float]] | None = None,
        cache_dir=DEFAULT_CACHE, log: Callable[[str], None] | None = None, **fixed) -> FitResult:
    """Fit continuous settings of ``method`` to the ray-traced reference (soft mode, Adam).

    Args:
        method: one of :data:`ssao_torch.METHODS`.
        scenes: training scenes; held_out: scenes scored but not fitted.
        params: settings to fit: names from :func:`tunable_settings` and/or
            ``"radius_scale"``; None = all tunable settings.
        iterations, lr: Adam steps and learning rate (in the reparametrised ``theta``); not
            called ``steps``, so that a method's own ``steps`` setting can be held fixed.
        height, width: image size of the fit; rays: ray-traced rays per pixel.
        bounds: optional ``{name: (lo, hi)}`` ranges (``math.inf`` for open ends) instead
            of the probed ones.
        cache_dir: the reference cache (shared with :func:`ssao_torch.evaluation.harness.evaluate`).
        log: called with the loss every 10 steps (None = silent).
        **fixed: other settings of the method, held fixed.

    Returns:
        :class:`FitResult`.

    Raises:
        ValueError: a parameter that is not a tunable setting, or bad iterations/lr.
    """
    tunable = tunable_settings(method)
    params = tuple(tunable) if params is None else tuple(params)
    allowed = (*tunable, RADIUS_SCALE)
    for name in params:
        if name not in allowed:
            raise ValueError(f"params must be among the tunable settings {allowed} of {method!r}, got {name!r}")
        if name in fixed:
            raise ValueError(f"{name!r} is both fitted and fixed")
    if not params:
        raise ValueError(f"params must name at least one setting of {allowed}, got none")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    if not (lr > 0 and math.isfinite(lr)):
        raise ValueError(f"lr must be finite and > 0, got {lr}")
    bounds = dict(bounds or {})
    defaults = {name: tunable.get(name, 1.0) for name in params}
    fitted = [_Param.start(name, defaults[name], *bounds.get(name, _bounds(method, name))) for name in params]

    train = _views(scenes, height, width, rays, cache_dir)
    test = _views(held_out, height, width, rays, cache_dir)
    optimizer = torch.optim.Adam([p.theta for p in fitted], lr=lr)
    losses = []
    for step in range(iterations):
        optimizer.zero_grad()
        values = {p.name: p.value().float() for p in fitted}
        loss = sum(((_run(method, v, values, fixed, soft=True) - v[2])[v[3]] ** 2).mean() for v in train) / len(train)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
        if log is not None and step % 10 == 0:
            log(f"step {step}: loss {losses[-1]:.5f}")
    values = {p.name: float(p.value().detach()) for p in fitted}
    return FitResult(
        method=method, values=values, defaults=defaults, losses=tuple(losses),
        train_scenes=tuple(scenes), held_out_scenes=tuple(held_out),
        train_before=_mean_psnr(method, train, defaults, fixed), train_after=_mean_psnr(method, train, values, fixed),
        held_out_before=_mean_psnr(method, test, defaults, fixed),
        held_out_after=_mean_psnr(method, test, values, fixed))
