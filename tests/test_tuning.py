"""``python -m benchmarks.tuning --quick``: the sweep runs end to end and its report has its parts."""

import math
import re

import torch

from benchmarks import tuning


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
