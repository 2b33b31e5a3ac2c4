"""The harness end to end on a small scene: scores, cache reuse, report, figures, CLI."""

import argparse
import math

import numpy as np
import pytest
import torch

import ssao_torch.truth.reference as reference
from ssao_torch import ssao
from ssao_torch.cli import main as cli_main
from ssao_torch.evaluation.harness import (
    ALL_VISIBLE,
    DENSE,
    HEIGHT_FIELD,
    RAY_TRACED,
    RESEEDED,
    Results,
    SceneResult,
    Score,
    _scene_names,
    evaluate,
    format_table,
    gtao_gaps,
    mae,
    psnr,
    write_figures,
    write_report,
)
from ssao_torch.truth.scenes import load_scene, scene_views

SMALL = dict(height=12, width=16, rays=16, height_field_rays=8, steps=4)


class TestScores:
    def test_known_values(self):
        ref = torch.zeros(1, 1, 2, 2)
        pred = torch.tensor([[[[0.1, 0.3], [9.0, -0.1]]]])
        valid = torch.tensor([[[[True, True], [False, True]]]])
        assert mae(pred, ref, valid) == pytest.approx(0.5 / 3)
        assert psnr(pred, ref, valid) == pytest.approx(-10 * math.log10((0.01 + 0.09 + 0.01) / 3))
        assert psnr(ref, ref, valid) == math.inf

    def test_errors(self):
        a = torch.zeros(1, 1, 2, 2)
        with pytest.raises(ValueError, match="one shape"):
            psnr(a, torch.zeros(1, 1, 2, 3), a > 0)
        with pytest.raises(ValueError, match="at least one pixel"):
            mae(a, a, a > 0)


@pytest.fixture(scope="module")
def cached(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    results = evaluate(methods=("auerbach",), scenes=("corner",), cache_dir=cache, **SMALL)
    return cache, results


class TestEvaluate:
    def test_rows_and_scores(self, cached):
        _, results = cached
        assert results.rows == ("auerbach", ALL_VISIBLE)
        assert results.references[0] == RAY_TRACED and len(results.references) == 3
        assert results.computed == 4  # traced, re-seeded, two height fields
        scene = results.scenes[0]
        valid = torch.from_numpy(scene.valid)
        truth = torch.from_numpy(scene.references[RAY_TRACED])
        floor = psnr(torch.ones_like(truth), truth, valid)
        assert results.score(ALL_VISIBLE, RAY_TRACED).psnr == pytest.approx(floor)
        assert 5 < floor < 30
        for row in (*results.rows, *results.reference_rows):
            s = results.score(row, RAY_TRACED)
            assert math.isfinite(s.psnr) and 0 <= s.mae <= 1
        # the re-seeded reference measures noise: closer to the reference than the floor
        assert results.score(RESEEDED, RAY_TRACED).psnr > floor
        assert scene.milliseconds["auerbach"] > 0

    def test_cache_is_reused(self, cached, monkeypatch):
        cache, first = cached

        def fail(*args, **kwargs):
            raise AssertionError("a cached reference was recomputed")

        monkeypatch.setattr(reference, "ray_traced_ao", fail)
        monkeypatch.setattr(reference, "height_field_ao", fail)
        again = evaluate(methods=("auerbach",), scenes=("corner",), cache_dir=cache, **SMALL)
        assert again.computed == 0
        for name in first.references:
            np.testing.assert_array_equal(again.scenes[0].references[name], first.scenes[0].references[name])

    def test_cache_key_includes_the_settings(self, cached):
        cache, _ = cached
        other = evaluate(methods=("auerbach",), scenes=("corner",), cache_dir=cache, **{**SMALL, "rays": 8})
        assert other.computed == 2  # the two ray-traced images; the height fields are shared

    def test_true_normals(self, cached, tmp_path):
        cache, reconstructed = cached
        true = evaluate(methods=("hemisphere",), scenes=("corner",), cache_dir=cache, true_normals=True, **SMALL)
        assert true.computed == 2  # the height fields trace about the true normals; the ray tracer is shared
        assert true.config["true_normals"] and not reconstructed.config["true_normals"]
        given = evaluate(methods=("hemisphere",), scenes=("corner",), cache_dir=cache, **SMALL)
        a, b = true.scenes[0], given.scenes[0]
        assert not np.array_equal(a.predictions["hemisphere"], b.predictions["hemisphere"])
        assert not np.array_equal(a.references[HEIGHT_FIELD], b.references[HEIGHT_FIELD])
        np.testing.assert_array_equal(a.references[RAY_TRACED], b.references[RAY_TRACED])
        text = write_report(true, tmp_path / "ACCURACY.md").read_text()
        assert "normals: the true ones" in text and "`--true-normals`" in text

    def test_rejects_unknown_names(self):
        with pytest.raises(ValueError, match="methods"):
            evaluate(methods=("nope",), cache_dir=None, **SMALL)
        with pytest.raises(ValueError, match="scenes"):
            evaluate(methods=("auerbach",), scenes=("moon",), cache_dir=None, **SMALL)
        with pytest.raises(ValueError, match="settings"):
            evaluate(methods=("auerbach",), scenes=("corner",), settings={"gtao": {}}, cache_dir=None, **SMALL)

    def test_report_and_figures(self, cached, tmp_path):
        _, results = cached
        figures = write_figures(results, tmp_path / "figures")
        assert set(figures) == {"corner"}
        assert 0 < figures["corner"].stat().st_size < 200_000
        path = write_report(results, tmp_path / "ACCURACY.md", command="ssao-torch eval --exact", figures=figures)
        text = path.read_text()
        assert "ssao-torch eval --exact" in text and "auerbach" in text and "corner.png" in text
        assert format_table(results) in text
        # scores only: the project's targets live in tests/test_reports.py, not in the library
        assert "met" not in text.lower().split() and "Bars" not in text and "issue" not in text


class TestGtaoGaps:
    """The diagnostic row ``gtao, 4x steps`` and the verdict on gtao's gap to the height field."""

    def test_the_dense_row_is_gtao_with_four_times_its_steps(self, cached, tmp_path):
        cache, _ = cached
        results = evaluate(methods=("gtao",), scenes=("corner",), cache_dir=cache, settings={"gtao": {"slices": 2}},
                           **SMALL)
        assert results.rows == ("gtao", DENSE, ALL_VISIBLE) and results.methods == ("gtao",)
        scene = results.scenes[0]
        depth = torch.from_numpy(scene.depth)[None, None]
        _, K, _ = scene_views(load_scene("corner"), SMALL["height"], SMALL["width"])
        dense = ssao(depth, K, method="gtao", radius=scene.radius, slices=2, steps=32)  # the preset's 8 steps x 4
        np.testing.assert_array_equal(scene.predictions[DENSE], dense[0, 0].numpy())
        assert not np.array_equal(scene.predictions[DENSE], scene.predictions["gtao"])
        assert set(gtao_gaps(results)) == {"corner"}
        text = write_report(results, tmp_path / "ACCURACY.md").read_text()
        assert "## gtao against the height field" in text and f"| {DENSE} |" in text
        with pytest.raises(ValueError, match="gtao"):
            gtao_gaps(evaluate(methods=("auerbach",), scenes=("corner",), cache_dir=cache, **SMALL))

    @staticmethod
    def _results(field: float, gtao: float, dense: float) -> Results:
        """One scene whose PSNR against the ray tracer is given per row."""
        scores = {(HEIGHT_FIELD, RAY_TRACED): Score(field, 0.1), ("gtao", RAY_TRACED): Score(gtao, 0.1),
                  (DENSE, RAY_TRACED): Score(dense, 0.1)}
        scene = SceneResult(name="s", description="", radius=0.5, valid=np.ones((1, 1), bool),
                            depth=np.ones((1, 1), np.float32), references={}, predictions={}, scores=scores,
                            milliseconds={})
        return Results(methods=("gtao",), references=(RAY_TRACED, HEIGHT_FIELD), scenes=(scene,), config={},
                       computed=0, diagnostics=(DENSE,))

    @pytest.mark.parametrize("field, gtao, dense, verdict", [
        (26.0, 25.0, 25.0, "within"),     # within 1.5 dB
        (26.0, 27.0, 20.0, "within"),     # above the height field
        (26.0, 23.2, 25.9, "sampling"),   # more steps close the gap: the default's
        (26.0, 23.2, 24.0, "model"),      # more steps keep it: the model's
    ])
    def test_verdict(self, field, gtao, dense, verdict):
        gap, dense_gap, got = gtao_gaps(self._results(field, gtao, dense))["s"]
        assert got == verdict
        assert gap == pytest.approx(field - gtao) and dense_gap == pytest.approx(field - dense)


def test_command_line_writes_report_and_figures(tmp_path, capsys):
    out, figures = tmp_path / "ACC.md", tmp_path / "figs"
    status = cli_main(["eval", "--methods", "auerbach", "--scenes", "stairs", "--height", "12", "--width", "16",
                       "--rays", "8", "--height-field-rays", "4", "--steps", "4", "--out", str(out),
                       "--figures", str(figures), "--cache", str(tmp_path / "cache")])
    assert status == 0
    text = out.read_text()
    assert "--scenes stairs --height 12 --width 16 --rays 8" in text and "--true-normals" not in text
    assert (figures / "stairs.png").is_file()
    status = cli_main(["eval", "--methods", "auerbach", "--scenes", "stairs", "--height", "12", "--width", "16",
                       "--rays", "8", "--height-field-rays", "4", "--steps", "4", "--true-normals", "--out", str(out),
                       "--figures", str(figures), "--cache", str(tmp_path / "cache")])
    assert status == 0 and "--seed 0 --true-normals --out" in out.read_text()
    assert "auerbach" in capsys.readouterr().out


def test_scene_sets_expand():
    from ssao_torch.truth.scenes import HELD_OUT, SCENES

    assert _scene_names(None) is None
    assert _scene_names(["held-out"]) == HELD_OUT
    assert _scene_names(["all"]) == SCENES + HELD_OUT
    assert _scene_names(["stairs", "held-out"]) == ("stairs", *HELD_OUT)


@pytest.mark.parametrize("flag, value", [("--scenes", "bogus"), ("--scenes", "stairs,nope"), ("--methods", "gtao,nope"),
                                         ("--methods", ",")])
def test_cli_rejects_unknown_names_as_a_usage_error(flag, value, capsys):
    from ssao_torch import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(["eval", flag, value, "--no-cache"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: expected comma-separated" in err and repr(value) in err


def test_set_parses_method_settings():
    from ssao_torch.evaluation.harness import _setting, _settings

    assert _setting("gtao.quality=accurate") == ("gtao", "quality", "accurate")
    assert _setting("gtao.nearest_texel=True") == ("gtao", "nearest_texel", True)
    assert _setting("gtao.steps=6") == ("gtao", "steps", 6) and _setting("sao.radius_scale=0.5")[2] == 0.5
    assert _settings([("gtao", "steps", 6), ("gtao", "slices", 2)]) == {"gtao": {"steps": 6, "slices": 2}}
    for bad in ("gtao", "gtao.steps", "steps=6", ".steps=6", "gtao.=6"):
        with pytest.raises(argparse.ArgumentTypeError, match="METHOD.FIELD=VALUE"):
            _setting(bad)
    assert _setting("gtao.slices=None") == ("gtao", "slices", None)
    with pytest.raises(TypeError):
        _settings([("gtao", "no_such_field", 1)])
    with pytest.raises(ValueError, match="--methods leaves out"):
        _settings([("gtao", "steps", 6)], methods=["auerbach"])


def test_set_reaches_the_method_and_the_report(tmp_path, capsys):
    def run(*extra):
        out = tmp_path / f"ACC{len(extra)}.md"
        status = cli_main(["eval", "--methods", "auerbach", "--scenes", "stairs", "--height", "12", "--width", "16",
                           "--rays", "8", "--height-field-rays", "4", "--steps", "4", *extra, "--out", str(out),
                           "--figures", str(tmp_path / "figs"), "--cache", str(tmp_path / "cache")])
        assert status == 0
        return out.read_text()

    default, silenced = run(), run("--set", "auerbach.strength=0")
    assert "--set auerbach.strength=0" in silenced and "--set" not in default

    def mae(text, row):  # "| **auerbach** |  16.6 / 0.079 | ..." -> 0.079
        line = next(l for l in text.splitlines() if l.startswith(f"| {row} |"))
        return float(line.split("|")[2].split("/")[1])

    # strength 0: visibility 1 everywhere, the all-visible guess
    assert mae(silenced, "**auerbach**") == mae(silenced, "all-visible") != mae(default, "**auerbach**")
    capsys.readouterr()
    assert cli_main(["eval", "--set", "auerbach.no_such_field=1", "--no-cache"]) == 2
    assert "--set" in capsys.readouterr().err
