"""The harness end to end on a small scene: scores, cache reuse, report, figures, CLI."""

import argparse
import math

import numpy as np
import pytest
import torch

import ssao_torch.truth.reference as reference
from ssao_torch.cli import main as cli_main
from ssao_torch.evaluation.harness import (
    ALL_VISIBLE,
    HEIGHT_FIELD,
    RAY_TRACED,
    RESEEDED,
    Results,
    SceneResult,
    Score,
    _scene_names,
    bars,
    evaluate,
    format_table,
    mae,
    psnr,
    format_bars,
    write_figures,
    write_report,
)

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


def _results(psnrs: dict[str, tuple[float, ...]], thickness: float = 0.5) -> Results:
    """Results with the given PSNRs (dB) against the ray-traced reference, one per scene
    ``s0, s1, ...``, for methods, the all-visible guess and the two height fields (keys
    ``"inf"`` and ``"finite"``); nothing else is filled in."""
    finite = f"{HEIGHT_FIELD} t={thickness:g}"
    rows = {"inf": HEIGHT_FIELD, "finite": finite}
    methods = tuple(k for k in psnrs if k not in (*rows, ALL_VISIBLE))
    scenes = []
    for i in range(len(psnrs[ALL_VISIBLE])):
        scores = {(rows.get(k, k), RAY_TRACED): Score(v[i], 0.0) for k, v in psnrs.items()}
        scenes.append(SceneResult(name=f"s{i}", description="", radius=0.5, valid=np.ones((1, 1), bool),
                                  depth=np.ones((1, 1)), references={}, predictions={}, scores=scores,
                                  milliseconds={}))
    return Results(methods=methods, references=(RAY_TRACED, HEIGHT_FIELD, finite), scenes=tuple(scenes),
                   config={"thickness": thickness, "settings": {}}, computed=0)


#: every bar met: gtao far above the infinite height field on s0 (one-sided), 1.4 dB below on s1;
#: bitmask 1.4 dB below its finite reference on s0 although 20 dB below the infinite one
GOOD = {"gtao": (30.0, 28.6), "bitmask": (28.6, 30.0), ALL_VISIBLE: (15.0, 15.0),
        "inf": (20.0, 30.0), "finite": (30.0, 29.0)}


class TestBars:
    def test_all_met(self):
        found = bars(_results(GOOD))
        assert [b.met for b in found] == [True, True, True, True]
        assert "29.3 dB" in found[0].detail  # the best mean, (30 + 28.6) / 2
        assert "equal to --thickness 0.5" in found[2].name

    def test_best_mean_threshold(self):
        assert bars(_results({**GOOD, "gtao": (28.0, 28.0), "bitmask": (28.0, 27.8)}))[0].met
        low = bars(_results({**GOOD, "gtao": (28.0, 27.8), "bitmask": (27.0, 27.0)}))[0]
        assert not low.met and low.detail.startswith("best: gtao, 27.9 dB (")

    def test_best_bar_says_what_picking_per_scene_gives(self):
        best = bars(_results({"gtao": (30.0, 20.0), "bitmask": (20.0, 28.0), ALL_VISIBLE: (15.0, 15.0),
                              "inf": (22.0, 25.0), "finite": (24.0, 21.0)}))[0]
        assert not best.met  # 25 and 24 dB means
        assert best.detail == ("best: gtao, 25.0 dB (picked per scene, the best method averages 29.0 dB "
                               "and the better height field 24.5)")

    def test_gap_names_the_failing_scene(self):
        gtao, bitmask = bars(_results({**GOOD, "gtao": (30.0, 28.0), "bitmask": (27.0, 30.0)}))[1:3]
        assert not gtao.met and gtao.detail == "failing: s1 (2.0 dB below)"
        assert not bitmask.met and bitmask.detail == "failing: s0 (3.0 dB below)"

    def test_floor_is_strict(self):
        floor = bars(_results({**GOOD, "bitmask": (15.0, 30.0)}))[-1]
        assert not floor.met and floor.detail == "failing: bitmask on s0 (+0.0 dB)"

    def test_without_gtao_and_bitmask_only_two_bars(self):
        found = bars(_results({"hbao": (29.0,), ALL_VISIBLE: (15.0,), "inf": (20.0,), "finite": (25.0,)}))
        assert [b.met for b in found] == [True, True]

    def test_thickness_mismatch_is_said(self):
        found = bars(_results(GOOD, thickness=0.25))
        assert "1 x radius = 0.5 units, NOT equal to --thickness 0.25" in found[2].name

    def test_markdown(self):
        text = format_bars(_results({**GOOD, "gtao": (30.0, 28.0)}))
        assert text.count("\n- ") == 3 and "- **NOT met**: gtao within 1.5 dB" in text
        assert text.startswith("- **met**: best method >= 28 dB")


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
