"""``python -m benchmarks.tuning --quick``: the sweep runs end to end and its report has its parts."""

import math
import re
import shlex

import pytest
import torch

from benchmarks import tuning
from benchmarks.markdown import cells


def test_quick_sweep_writes_the_report(tmp_path):
    out = tmp_path / "TUNING.md"
    threads = torch.get_num_threads()
    try:
        rc = tuning.main(["--quick", "--methods", "gtao", "crytek", "--scenes", "stairs", "--held-out",
                          "--height", "24", "--width", "32", "--size", "32", "--repeats", "1",
                          "--cache", str(tmp_path / "cache"), "--out", str(out), "--figures", str(tmp_path / "fig")])
    finally:
        torch.set_num_threads(threads)
    assert rc == 0
    text = out.read_text()
    assert text.startswith("# Tuning")
    assert "python -m benchmarks.tuning --quick" in text
    for heading in ("## Summary", "## gtao", "## crytek", "## XeGTAO's constants", "At 8 taps per pixel"):
        assert heading in text, heading
    summary = text.split("## Summary")[1].split("\n## ")[0]
    rows = [r for r in summary.splitlines() if r.startswith("| gtao") or r.startswith("| crytek")]
    assert len(rows) == 2
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        assert math.isfinite(float(cells[2])) and float(cells[5]) > 0  # PSNR and ms
        assert cells[-1] in ("yes", "no")
    assert (tmp_path / "fig" / "tuning.png").is_file() and (tmp_path / "fig" / "tuning_images.png").is_file()
    assert re.search(r"\| low \(low\)|\| 1x2 \(low\)", text)


def test_blotch_sees_low_frequency_noise_not_white_noise():
    g = torch.Generator().manual_seed(0)
    valid = torch.ones(1, 1, 48, 64, dtype=torch.bool)
    white = [0.05 * torch.randn(1, 1, 48, 64, generator=g) for _ in range(2)]
    coarse = [torch.nn.functional.interpolate(0.05 * torch.randn(1, 1, 6, 8, generator=g), size=(48, 64),
                                              mode="bilinear") for _ in range(2)]
    assert tuning.blotch_db(*white, valid) > tuning.blotch_db(*coarse, valid) + 10
    assert tuning.blotch_db(white[0], white[0], valid) == math.inf


def test_choose_takes_the_cheapest_within_half_a_db_and_skips_blotches():
    def point(db, ms, blotch):
        p = tuning.Point(tuning.Candidate("gtao", f"{db}", {}, 8), builtin=db, blotch=blotch, ms=ms)
        return p
    best, near, blotchy, far = point(26.0, 100.0, 50.0), point(25.6, 20.0, 45.0), point(25.9, 5.0, 30.0), \
        point(24.0, 1.0, 50.0)
    pick, passed = tuning.choose([best, near, blotchy, far])
    assert pick is near and passed


def _stale_report(tmp_path, drop_default: bool = False):
    """A report written from made-up scores whose default marks are those of another code:
    each method's first point marked as the default (``drop_default``: the current default's
    point left out)."""
    out = tmp_path / "TUNING.md"
    command = (f"python -m benchmarks.tuning --quick --threads 1 --height 24 --width 32 --size 32 --repeats 1 "
               f"--out {out} --figures '' --scenes stairs --held-out --methods crytek gtao")
    args = tuning._parser().parse_args(shlex.split(command)[3:])
    points = []
    for i, c in enumerate(tuning.candidates(("crytek", "gtao"), quick=True)):
        p = tuning.Point(c, builtin=20.0 + 0.25 * i, builtin_blurred=21.0 + 0.25 * i, blotch=45.0 + i,
                         held_out=19.0 + 0.5 * i, ms=100.0 + 10 * i)
        points.append(p)
    for m in ("crytek", "gtao"):
        next(p for p in points if p.candidate.method == m).is_default = True
    if drop_default:
        points = [p for p in points if not (p.candidate.method == "gtao"
                                            and tuning._key("gtao", p.candidate.settings) == tuning._key("gtao", {}))]
    tuning.write_report(points, out, None, tuning._config(args, command))
    return out, points


def _summary(text: str) -> dict[str, list[str]]:
    rows = text.split("## Summary")[1].split("\n## ")[0].splitlines()
    return {cells[0]: cells[1:] for cells in (cells(r) for r in rows if r.startswith("| ") and "---" not in r)}


def test_report_reads_back_its_points(tmp_path):
    out, points = _stale_report(tmp_path)
    read, command = tuning.read_points(out.read_text())
    assert command.startswith("python -m benchmarks.tuning --quick")
    assert [(p.candidate.method, p.candidate.label) for p in read] == \
        [(p.candidate.method, p.candidate.label) for p in points]
    for a, b in zip(read, points):
        assert a.builtin == pytest.approx(b.builtin, abs=0.005) and a.held_out == pytest.approx(b.held_out, abs=0.005)
        assert a.blotch == pytest.approx(b.blotch, abs=0.05)
        if a.candidate.method != tuning.XEGTAO_METHOD:
            assert a.ms == pytest.approx(b.ms, abs=0.05)
    with pytest.raises(ValueError, match="command block"):
        tuning.read_points("# not a report")


def test_summary_from_marks_the_current_defaults(tmp_path):
    out, _ = _stale_report(tmp_path)
    stale = _summary(out.read_text())
    assert stale["crytek"][5] == "8 d0" and stale["gtao"][5] == "1x4 d0"  # the made-up stale marks
    assert tuning.main(["--summary-from", str(out)]) == 0
    text = out.read_text()
    fresh = _summary(text)
    # the code's defaults: crytek 8 samples with denoise 2; gtao's 8 x 8 is off the quick grid ("default")
    assert fresh["crytek"][5] == "8 d2" and fresh["gtao"][5] == "default"
    assert "--summary-from" in text.split("## Summary")[0]
    before = text
    assert tuning.main(["--summary-from", str(out)]) == 0
    assert out.read_text() == before  # a rewrite of a rewrite changes nothing


def test_summary_from_refuses_a_sweep_without_the_default(tmp_path):
    out, _ = _stale_report(tmp_path, drop_default=True)
    with pytest.raises(ValueError, match="current defaults of \\['gtao'\\]"):
        tuning.main(["--summary-from", str(out)])
