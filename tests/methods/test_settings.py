"""One validator for every method's settings (ssao_torch.settings): the same mistake raises the
same error type in every method, every range is finite, and a per-view ``(B,)`` tensor works
for every learnable setting."""

import dataclasses
import math

import pytest
import torch

from ssao_torch import ssao
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.methods import REGISTRY
from ssao_torch.settings import learnable_fields, setting, specs, validate

METHODS = sorted(REGISTRY)


def _defaults(cls):
    return {f.name: f.default for f in dataclasses.fields(cls)}


def _fields_of_kind(cls, kind):
    return [name for name, spec in specs(cls).items() if spec.kind is kind]


def _mistakes(cls):
    """(field, value, expected error type) for every kind of mistake each field can take."""
    out = []
    for name, spec in specs(cls).items():
        if spec.kind is int:
            lo, hi = spec.range
            out += [(name, 2.0, TypeError), (name, True, TypeError), (name, "3", TypeError),
                    (name, hi + 1, ValueError), (name, lo - 1, ValueError)]
        elif spec.kind is float:
            lo, hi = spec.range
            out += [(name, "0.5", TypeError), (name, math.nan, ValueError), (name, math.inf, ValueError),
                    (name, -math.inf, ValueError), (name, hi * 10 + 1, ValueError), (name, lo - 1.0, ValueError)]
            if spec.learnable:
                out += [(name, torch.full((2, 2), hi), ValueError), (name, torch.tensor([math.nan]), ValueError),
                        (name, torch.tensor(1), TypeError)]
            else:
                out += [(name, torch.tensor(hi), TypeError)]
        elif spec.kind is bool:
            out += [(name, 1, TypeError), (name, "yes", TypeError)]
        else:
            out += [(name, 3, TypeError), (name, "no-such-choice", ValueError)]
    return out


CASES = [(m, *c) for m in METHODS for c in _mistakes(REGISTRY[m].settings)]


@pytest.mark.parametrize("method, name, value, error", CASES,
                         ids=[f"{m}-{n}-{type(v).__name__}-{e.__name__}" for m, n, v, e in CASES])
def test_each_mistake_raises_the_same_error_in_every_method(method, name, value, error):
    with pytest.raises(error, match=name):
        REGISTRY[method].settings(**{name: value})


@pytest.mark.parametrize("method", METHODS)
def test_every_field_is_declared_with_a_finite_range(method):
    cls = REGISTRY[method].settings
    for name, spec in specs(cls).items():  # raises for a field not declared with setting()
        assert spec.doc, name
        if spec.kind in (int, float):
            assert all(math.isfinite(v) for v in spec.range), name
    cls()  # the defaults pass their own declarations


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("temperature", [1e-30, 1e10, 1e30, 0.0, -1.0])
def test_temperatures_outside_the_range_are_refused(method, temperature):
    with pytest.raises(ValueError, match="temperature"):
        REGISTRY[method].settings(temperature=temperature)


def test_messages_name_the_field_the_expected_and_the_actual_value():
    with pytest.raises(TypeError, match=r"samples must be an int in \[1, 1024\], got float 2.5"):
        REGISTRY["hemisphere"].settings(samples=2.5)
    with pytest.raises(ValueError, match=r"strength must be a float in \[0.0, 100.0\].*got inf"):
        REGISTRY["hemisphere"].settings(strength=math.inf)


def test_an_undeclared_field_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Loose:
        count: int = setting(1, kind=int, range=(1, 4), doc="count")
        other: int = 3

        def __post_init__(self):
            validate(self)

    with pytest.raises(TypeError, match="other"):
        Loose()


def _per_view_cases():
    out = []
    for m in METHODS:
        cls = REGISTRY[m].settings
        defaults = _defaults(cls)
        for name, spec in learnable_fields(cls).items():
            if name == "temperature":
                continue
            lo, hi = spec.range
            d = float(defaults[name])
            other = d + 0.25 * (min(hi, d + 1.0) - d) if d < hi else 0.5 * (lo + hi)
            out.append((m, name, (d if d > lo or not spec.open_low else other, other)))
    return out


@pytest.mark.parametrize("method, name, values", _per_view_cases())
def test_a_per_view_tensor_works_for_every_learnable_setting(method, name, values):
    """A ``(B,)`` tensor gives each view the image of its own value (and gradients reach it)."""
    if name == "falloff" and values[0] == 0.0:
        values = (0.05, values[1])  # a tensor falloff is > 0 (the plain 0 is the hard cut)
    K = intrinsics_from_fov(60.0, 12, 16)
    depth = 2.0 + 0.3 * torch.rand(2, 1, 12, 16, generator=torch.Generator().manual_seed(1))
    depth[..., 6:, 8:] -= 0.4
    t = torch.tensor(values, requires_grad=True)
    out = ssao(depth, K, method=method, radius=0.5, soft=True, **{name: t})
    singles = torch.cat([ssao(depth[i:i + 1], K, method=method, radius=0.5, soft=True, **{name: values[i]})
                         for i in range(2)])
    assert torch.allclose(out, singles, atol=1e-5)
    out.sum().backward()
    assert t.grad is not None and t.grad.shape == (2,) and torch.isfinite(t.grad).all()


@pytest.mark.parametrize("method", METHODS)
def test_a_per_view_tensor_of_the_wrong_batch_is_refused(method):
    # the temperature where it is the method's only learnable field
    name = next((n for n in learnable_fields(REGISTRY[method].settings) if n != "temperature"), "temperature")
    spec = learnable_fields(REGISTRY[method].settings)[name]
    value = torch.full((3,), spec.range[1])
    with pytest.raises(ValueError, match=name):
        ssao(torch.full((2, 1, 12, 16), 2.0), intrinsics_from_fov(60.0, 12, 16), method=method, radius=0.5,
             **{name: value})
