"""Smoke test of the benchmarks (no timing assertions): the shader agrees with torch, the
tables and the report are produced, the tutorial baseline behaves."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from benchmarks.shader import ShaderKernel, shader_available  # noqa: E402
from benchmarks.suite import PRESETS, config, machine, preset_label, probe, run_suite, taps_per_pixel  # noqa: E402
from benchmarks.tutorial import tutorial_ssao  # noqa: E402
from ssao_torch import auerbach_occlusion  # noqa: E402
from benchmarks.__main__ import write_report  # noqa: E402
from ssao_torch.camera import intrinsics_from_fov  # noqa: E402


def _buffer(h: int, w: int) -> torch.Tensor:
    v = torch.linspace(0, 1, h).view(h, 1)
    u = torch.linspace(0, 1, w).view(1, w)
    g = torch.Generator().manual_seed(0)
    return (1.0 + 0.5 * v + 0.2 * torch.sin(6 * u) + 0.3 * (u > 0.6)
            + 0.05 * torch.rand(h, w, generator=g)).view(1, 1, h, w)


def test_shader_agrees_with_torch():
    ok, why = shader_available()
    if not ok:  # the GLSL peer needs moderngl and Mesa's EGL; without them the benchmark notes why
        pytest.skip(f"the GLSL peer cannot run here: {why}")
    buf = _buffer(37, 45)
    for angles, mode in (((0.0, 45.0, 90.0, 135.0), "original"), ((0.0, 0.7853981633974483, 1.5707963267948966,
                                                                2.356194490192345), "even")):
        kernel = ShaderKernel(37, 45, angles)
        shader = torch.from_numpy(kernel.run(buf[0, 0].numpy()))
        kernel.release()
        torch_occ = auerbach_occlusion(buf, angles=mode)[0, 0]
        assert float((torch_occ > 0).float().mean()) > 0.2  # the window is exercised
        diff = (shader - torch_occ).abs()
        # a tap whose ratio is within float rounding of a window end may flip (changes occ by <= 1.5)
        assert float((diff > 1e-3).float().mean()) < 0.01
        assert float(diff[diff <= 1e-3].max()) < 1e-4


def test_quick_suite_writes_the_report(tmp_path):
    cfg = dataclasses.replace(config(quick=True), methods=("auerbach", "crytek"))
    figure = tmp_path / "bench_pareto.png"
    tables = run_suite(cfg, (1, 3, 5), figure)
    assert [t.title[:2] for t in tables] == ["1.", "3.", "5."]
    shader = tables[0]
    assert shader.header[7] == "pixels differing > 1e-3"
    ok, why = shader_available()
    if ok:
        assert len(shader.rows) == len(cfg.shader_sizes)
        assert float(shader.rows[0][7]) < 0.01  # shader and torch agree on all but threshold flips
    else:  # no EGL: the row is empty and says why instead of failing the suite
        assert not shader.rows and any(why in note for note in shader.notes)
    floor = {row[0]: row for row in tables[1].rows}
    assert set(floor) == {"auerbach", "crytek", "tutorial"} and floor["auerbach"][1] == "16"
    assert {row[0] for row in tables[2].rows} == {"auerbach", "crytek", "tutorial"}
    assert figure.stat().st_size > 1000
    out = tmp_path / "BENCHMARKS.md"
    write_report(out, tables, "ssao-torch bench --quick", machine(), 1.0)
    text = out.read_text()
    assert "ssao-torch bench --quick" in text and f"torch {torch.__version__}" in text
    assert "- Memory: filling 64 MiB takes" in text and "ms into a buffer already touched" in text
    assert "## 1. The seed kernel against a compiled shader" in text and "| auerbach |" in text


def test_tutorial_plane_is_open_and_crease_is_darker():
    h, w = 32, 40
    K = intrinsics_from_fov(60.0, h, w)
    plane = torch.full((1, 1, h, w), 3.0)
    vis = tutorial_ssao(plane, K, radius=0.3)
    assert float(vis[..., 4:-4, 4:-4].min()) > 0.95
    rows = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1)
    wall = torch.where(rows < 16, torch.full_like(rows, 3.0), 3.0 - 0.2 * (rows - 16)).expand(1, 1, h, w)
    creased = tutorial_ssao(wall.contiguous(), K, radius=0.5)
    assert float(creased[..., 15:18, 8:-8].mean()) < float(creased[..., 2:6, 8:-8].mean()) - 0.05


def test_probe_runs_in_a_fresh_process():
    point = probe("auerbach", 16, 24, {"angles": "even"}, repeats=1, warmup=False)
    assert set(point) == {"seconds", "min_seconds", "first_seconds", "peak_rss", "import_rss"}, point
    assert point["peak_rss"] >= point["import_rss"] > 0 and point["seconds"] > 0


def test_probe_times_the_floor_in_turn_with_the_call():
    point = probe("crytek", 16, 24, {}, repeats=2, warmup=True, floor_taps=8)
    assert point["floor_seconds"] > 0 and point["seconds"] > 0


def test_probe_measures_the_backward_pass():
    point = probe("gtao", 12, 16, {"slices": 2, "steps": 2}, repeats=1, warmup=False, backward=True)
    assert set(point) == {"seconds", "min_seconds", "first_seconds", "peak_rss", "import_rss"}, point
    assert point["peak_rss"] >= point["import_rss"] > 0 and point["seconds"] > 0
    failed = probe("gtao", 12, 16, {"slices": 0}, repeats=1, warmup=False, backward=True)
    assert "slices must be an int in" in failed["error"]


def test_missing_egl_skips_with_the_reason(monkeypatch):
    """Without EGL the shader test skips (naming the reason) and the suite's row 1 says why."""
    import benchmarks.shader as shader_module

    reason = "no EGL context (RuntimeError: libEGL.so not found)"
    monkeypatch.setattr(shader_module, "shader_available", lambda: (False, reason))
    monkeypatch.setitem(globals(), "shader_available", shader_module.shader_available)
    with pytest.raises(pytest.skip.Exception, match="libEGL.so not found"):
        test_shader_agrees_with_torch()
    from benchmarks.suite import row_shader

    table = row_shader(config(quick=True), log=lambda line: None)
    assert not table.rows and any(reason in note for note in table.notes)


def test_throughput_row_times_a_training_step_per_method():
    cfg = dataclasses.replace(config(quick=True), methods=("crytek", "gtao", "tutorial"))
    (table,) = run_suite(cfg, (10,), None)
    assert table.title.startswith("10.")
    assert [row[0] for row in table.rows] == ["crytek", "gtao"]  # the tutorial has no soft mode
    for _, batch, seconds, rate in table.rows:
        assert batch == "2 x 32x24" and float(seconds) > 0
        assert float(rate) == pytest.approx(2 / float(seconds), rel=0.01)  # both to 3 significant digits


def test_preset_labels_name_what_runs():
    """Row 5's labels come from the resolved settings: the default's names its own values, and no
    two presets of a method share a label or a configuration."""
    assert preset_label("crytek", {}) == "8 samples (defaults)"
    assert preset_label("hbao", {}) == "4 x 8 (defaults)"
    assert preset_label("gtao", {}) == "quality accurate (defaults)"
    assert preset_label("gtao", {"quality": "fast"}) == "quality fast"
    assert preset_label("learned", {}) == "defaults"
    for method, presets in PRESETS.items():
        labels = [preset_label(method, s) for s in presets]
        assert len(set(labels)) == len(labels), (method, labels)
        assert labels[0].endswith("(defaults)") and not any(lab.endswith("(defaults)") for lab in labels[1:])
    assert taps_per_pixel("gtao", {"quality": "fast"}) < taps_per_pixel("gtao", {})
