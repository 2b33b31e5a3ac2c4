"""The GLSL port of ``"gtao"``'s default (benchmarks/gtao.frag, benchmarks/gtao_denoise.frag)
agrees with ``ssao(..., method="gtao")`` to float rounding; skipped, naming the reason, only
where moderngl or Mesa's EGL is missing, as the seed kernel's shader test is."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from benchmarks.gtao_shader import GTAOShader, gtao_inputs  # noqa: E402
from benchmarks.shader import shader_available  # noqa: E402
from ssao_torch import ssao  # noqa: E402
from ssao_torch.truth.scenes import load_scene, scene_views  # noqa: E402

_H, _W = 24, 32


def _shader_and_torch(name: str):
    """The port's output on a scene's depth with a hole of background punched in it (taps
    then read the foreground mask's edge), and that depth, K and radius."""
    ok, why = shader_available()
    if not ok:  # the GLSL peer needs moderngl and Mesa's EGL; without them the benchmark notes why
        pytest.skip(f"the GLSL peer cannot run here: {why}")
    scene = load_scene(name)
    depth, K, _ = scene_views(scene, _H, _W)
    depth[..., 9:13, 14:19] = 0.0  # background
    shader = GTAOShader(_H, _W)
    try:
        out = torch.from_numpy(shader.run(gtao_inputs(depth, K, scene.radius)))
    finally:
        shader.release()
    return out, depth, K, scene.radius


@pytest.mark.parametrize("name", ["stairs", "contact"])
def test_gtao_shader_agrees_with_torch(name):
    out, depth, K, radius = _shader_and_torch(name)
    vis = ssao(depth, K, method="gtao", radius=radius)[0, 0]
    valid = depth[0, 0] > 0
    assert float(vis[valid].min()) < 0.8  # the scene is occluded somewhere: the port is exercised
    assert bool((out[~valid] == 1).all())  # the background rule
    diff = (out - vis).abs()
    # float rounding everywhere: no tap of these views lies within rounding of the radius
    # (where one would count on one side only and move its slice's horizon)
    assert float(diff.max()) < 1e-3, f"max difference {float(diff.max()):.2e}"


def test_gtao_shader_check_tells_settings_apart():
    """The tolerance above is far below what a change of the algorithm moves: another noise
    seed (a different slice rotation and step jitter) differs from the port by much more."""
    out, depth, K, radius = _shader_and_torch("stairs")
    other = ssao(depth, K, method="gtao", radius=radius, seed=1)[0, 0]
    assert float((out - other).abs().max()) > 1e-2


def test_suite_row_reports_times_agreement_and_the_bar():
    from benchmarks.suite import config, row_gtao_shader

    ok, why = shader_available()
    table = row_gtao_shader(config(quick=True), log=lambda line: None)
    assert table.title == "8. gtao against its GLSL port" and table.header[8] == "pixels differing > 1e-3"
    assert len(table.bars) == 1 and "1024x1024" in table.bars[0][0]
    if not ok:  # no EGL: the row is empty and says why instead of failing the suite
        assert not table.rows and any(why in note for note in table.notes)
        return
    (row,) = table.rows  # the quick configuration's one size
    assert row[0] == "56x40" and float(row[1]) > 0 and float(row[2]) > 0
    assert float(row[8]) == 0.0 and float(row[9]) < 1e-3
    assert table.bars[0][1] is None  # no 1024x1024 in the quick run: not measured


def test_missing_egl_skips_with_the_reason(monkeypatch):
    """Without EGL the agreement test skips naming the reason, and the suite's row 8 says why."""
    import benchmarks.shader as shader_module

    reason = "no EGL context (RuntimeError: libEGL.so not found)"
    monkeypatch.setattr(shader_module, "shader_available", lambda: (False, reason))
    monkeypatch.setitem(globals(), "shader_available", shader_module.shader_available)
    with pytest.raises(pytest.skip.Exception, match="libEGL.so not found"):
        test_gtao_shader_agrees_with_torch("stairs")
    from benchmarks.suite import config, row_gtao_shader

    table = row_gtao_shader(config(quick=True), log=lambda line: None)
    assert not table.rows and table.bars[0][1] is None and any(reason in note for note in table.notes)


def test_bad_inputs_name_the_argument():
    from ssao_torch.camera import intrinsics_from_fov

    K = intrinsics_from_fov(60.0, _H, _W)
    with pytest.raises(ValueError, match=r"depth must have shape \(1, 1, H, W\), got \(2, 1, 24, 32\)"):
        gtao_inputs(torch.full((2, 1, _H, _W), 3.0), K, 0.5)
    ok, why = shader_available()
    if not ok:
        pytest.skip(f"the GLSL peer cannot run here: {why}")
    shader = GTAOShader(_H + 1, _W)
    try:
        with pytest.raises(ValueError, match="inputs must be 25x32 .H x W., got 24x32"):
            shader.upload(gtao_inputs(torch.full((1, 1, _H, _W), 3.0), K, 0.5))
    finally:
        shader.release()
