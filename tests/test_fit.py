"""Calibration on tiny images: the soft-mode loss falls and held-out scores do not drop."""

import math

import pytest
import torch

from ssao_torch.evaluation.fit import RADIUS_SCALE, _bounds, _Param, fit, tunable_settings
from ssao_torch.methods import REGISTRY
from ssao_torch.settings import learnable_fields

TINY = dict(height=24, width=32, rays=32)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return fit("auerbach", scenes=("contact", "stairs"), held_out=("corner",), params=("strength", RADIUS_SCALE),
               iterations=20, lr=0.1, cache_dir=tmp_path_factory.mktemp("cache"), **TINY)


def test_loss_falls_and_held_out_does_not_get_worse(result):
    assert result.losses[-1] < 0.9 * result.losses[0]
    assert result.train_after > result.train_before
    assert result.held_out_after >= result.held_out_before
    assert set(result.values) == {"strength", RADIUS_SCALE}
    assert result.defaults == {"strength": 1.0, RADIUS_SCALE: 1.0}
    assert all(v > 0 for v in result.values.values())
    assert "held out" in result.summary()


def test_tunable_settings_are_read_from_the_dataclass():
    assert tunable_settings("auerbach") == {"strength": 1.0}  # not 'angles' (a string) nor 'temperature'
    assert _bounds("auerbach", "strength") == (0.0, 100.0)  # the declared range


@pytest.mark.parametrize("method", sorted(REGISTRY))
def test_tunable_settings_are_the_declared_learnable_fields(method):
    cls = REGISTRY[method].settings
    declared = {n for n in learnable_fields(cls)} - {"temperature"}
    assert set(tunable_settings(method)) == declared
    for name in declared:
        lo, hi = _bounds(method, name)
        assert math.isfinite(lo) and math.isfinite(hi) and lo < hi
        assert lo <= tunable_settings(method)[name] <= hi


def test_a_learnable_field_not_matching_strings_is_tunable():
    """Tunability comes from the declaration, not from the annotation's text."""
    assert "falloff" in tunable_settings("hbao") and "thickness" in tunable_settings("bitmask")
    assert "search" not in tunable_settings("hbao")  # a float, but not declared learnable


@pytest.mark.parametrize("lo, hi, default", [(0.0, math.inf, 0.0), (0.0, 1.0, 0.3), (-math.inf, math.inf, -2.0),
                                             (0.0, 1.0, 1.0)])
def test_reparametrisation_starts_at_the_default_and_stays_in_range(lo, hi, default):
    p = _Param.start("x", default, lo, hi)
    assert float(p.value().detach()) == pytest.approx(default, abs=2e-3)
    for theta in (-50.0, 50.0):
        with torch.no_grad():
            p.theta.fill_(theta)
        v = float(p.value().detach())
        assert lo <= v <= hi


def test_errors():
    with pytest.raises(ValueError, match="tunable"):
        fit("auerbach", params=("angles",), iterations=1, cache_dir=None, **TINY)
    with pytest.raises(ValueError, match="both fitted and fixed"):
        fit("auerbach", params=("strength",), strength=2.0, iterations=1, cache_dir=None, **TINY)
    with pytest.raises(ValueError, match="iterations"):
        fit("auerbach", params=("strength",), iterations=0, cache_dir=None, **TINY)


def test_a_method_steps_setting_is_held_fixed():
    def run(steps):
        return fit("gtao", scenes=("stairs",), held_out=(), params=("intensity",), iterations=1, cache_dir=None,
                   slices=1, steps=steps, height=12, width=16, rays=8)

    one, three = run(1), run(3)
    assert len(one.losses) == 1 and set(one.values) == {"intensity"}
    assert one.train_before != three.train_before  # the method's steps reached the method
