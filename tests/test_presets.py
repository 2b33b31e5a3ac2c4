"""XeGTAO's presets as a configuration of ``"gtao"`` (:mod:`ssao_torch.presets`)."""

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch.api import make_settings
from ssao_torch.presets import XEGTAO, XEGTAO_PRESETS, XeGTAOConstants, xegtao, xegtao_settings


def test_presets_are_xegtaos_quality_levels():
    assert XEGTAO_PRESETS == {"low": (1, 2), "medium": (2, 2), "high": (3, 3), "ultra": (9, 3)}
    for name, (slices, steps) in XEGTAO_PRESETS.items():
        s = xegtao_settings(name)
        settings = make_settings("gtao", **s)
        assert (settings.slice_count, settings.step_count) == (slices, steps)
        assert settings.falloff == 0.615 and settings.sample_power == 2.0
        assert settings.thin_occluder_compensation == 0.0 and settings.denoise == 2


def test_constants_are_xegtaos():
    assert (XEGTAO.radius_multiplier, XEGTAO.falloff_range, XEGTAO.sample_distribution_power,
            XEGTAO.thin_occluder_compensation, XEGTAO.final_value_power,
            XEGTAO.depth_mip_sampling_offset) == (1.457, 0.615, 2.0, 0.0, 2.2, 3.30)


@pytest.mark.parametrize("preset", sorted(XEGTAO_PRESETS))
def test_plane_is_unoccluded(preset):
    depth, K = analytic.fronto_plane(12, 16)
    vis = xegtao(depth, K, radius=0.5, preset=preset)
    assert vis.shape == depth.shape
    torch.testing.assert_close(vis, torch.ones_like(vis))


def test_final_power_and_radius_multiplier_applied():
    depth, K, _ = analytic.crease(24, 32)
    gtao = ssao_torch.ssao(depth, K, method="gtao", radius=0.5 * 1.457, **xegtao_settings("medium"))
    expected = gtao.pow(2.2).clamp_min(0.03)
    assert float((gtao < 0.99).float().mean()) > 0.05  # the crease darkens some pixels
    torch.testing.assert_close(xegtao(depth, K, radius=0.5, preset="medium"), expected)
    linear = xegtao(depth, K, radius=0.5, preset="medium",
                    constants=XeGTAOConstants(final_value_power=1.0, min_visibility=0.0))
    torch.testing.assert_close(linear, gtao)


def test_soft_mode_has_finite_gradients():
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.clone().requires_grad_(True)
    xegtao(depth, K, radius=0.5, preset="low", soft=True).sum().backward()
    assert torch.isfinite(depth.grad).all()


def test_overrides_replace_the_preset():
    depth, K, _ = analytic.crease(12, 16)
    a = xegtao(depth, K, radius=0.5, preset="high", denoise=0)
    b = ssao_torch.ssao(depth, K, method="gtao", radius=0.5 * 1.457,
                        **{**xegtao_settings("high"), "denoise": 0}).pow(2.2).clamp_min(0.03)
    torch.testing.assert_close(a, b)


def test_bad_preset_names_it():
    depth, K = analytic.fronto_plane(12, 16)
    with pytest.raises(ValueError, match="preset.*'extreme'"):
        xegtao(depth, K, radius=0.5, preset="extreme")
    with pytest.raises(TypeError, match="radius"):
        xegtao(depth, K, radius=None)
