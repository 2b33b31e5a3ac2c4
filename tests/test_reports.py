"""The project's accuracy targets, checked on the generated accuracy reports.

The harness (``ssao-torch eval``, ``make eval``) writes scores only: ``docs/ACCURACY.md``
(built-in scenes), ``docs/ACCURACY_HELD_OUT.md`` (held-out scenes) and
``docs/ACCURACY_TRUE_NORMALS.md`` (built-in scenes, true normals); ``python -m benchmarks.tuning``
writes ``docs/TUNING.md`` (each default's time at 512 x 512). The targets are asserted here,
on the per-scene PSNR table (dB against the ray-traced reference) and on the tuning
summary, so that a regenerated report that misses one fails the tests; a failure's message
is the measured miss.

Targets, at the defaults, on the built-in and the held-out scenes:

* ``gtao`` within ``MAX_GAP`` of the infinite-thickness height field on every scene, except
  where the difference is the model's: the report's diagnostic row ``gtao, 4x steps``
  (``gtao`` with four times its steps) misses the height field by more than ``MAX_GAP`` too,
  so more taps do not close the gap;
* ``bitmask`` within ``MAX_GAP`` of the height field at its own thickness on every scene;
* the most accurate method's default at most ``MAX_TIME_RATIO`` times the time of ``gtao``'s
  default at 512 x 512.

A target a report misses is marked a strict expected failure with its measured reason
(``KNOWN_MISS_*``): the miss shows in every test run, and a report that meets the target
fails the test until the mark goes.
"""

from __future__ import annotations

from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
REPORTS = ("ACCURACY.md", "ACCURACY_HELD_OUT.md", "ACCURACY_TRUE_NORMALS.md")
from ssao_torch import METHODS

#: gtao and bitmask may fall at most this far below their height fields, dB
MAX_GAP = 1.5
#: the reports of the gtao target's scenes: built-in and held-out (reconstructed normals)
TARGET_REPORTS = ("ACCURACY.md", "ACCURACY_HELD_OUT.md")
#: the harness's diagnostic row: gtao with four times its steps per side
DENSE = "gtao, 4x steps"
#: the most accurate method's default may take at most this many times gtao's default's time
MAX_TIME_RATIO = 5.0


def per_scene_psnr(text: str) -> dict[str, dict[str, float]]:
    """``{row: {scene: dB}}`` from a report's ``| PSNR vs ray-traced | ... |`` table.

    Raises:
        ValueError: the report has no such table.
    """
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith("| PSNR vs ray-traced |")]
    if not starts:
        raise ValueError("report has no '| PSNR vs ray-traced |' table")
    header = [c.strip() for c in lines[starts[0]].strip("|").split("|")]
    scenes = header[1:-1]  # the last column is the mean
    table = {}
    for line in lines[starts[0] + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        table[cells[0]] = {s: float(v) for s, v in zip(scenes, cells[1:-1])}
    return table


def _thickness(text: str) -> str:
    """The finite height field's row name, e.g. ``height field t=0.5``."""
    names = [row for row in per_scene_psnr(text) if row.startswith("height field t=")]
    if len(names) != 1:
        raise ValueError(f"expected one finite height-field row, got {names}")
    return names[0]


@pytest.fixture(scope="module", params=REPORTS)
def report(request) -> str:
    return (DOCS / request.param).read_text()


def test_parser_reads_a_table():
    text = "| PSNR vs ray-traced | a | b | mean |\n|---|---|---|---|\n| gtao | 1.0 | 2.5 | 1.8 |\n\nrest"
    assert per_scene_psnr(text) == {"gtao": {"a": 1.0, "b": 2.5}}
    with pytest.raises(ValueError, match="PSNR vs ray-traced"):
        per_scene_psnr("no table")


def test_every_method_is_scored(report):
    table = per_scene_psnr(report)
    assert set(METHODS) <= set(table), sorted(table)


def test_every_method_beats_all_visible_on_every_scene(report):
    table = per_scene_psnr(report)
    floor = table["all-visible"]
    below = [(m, s) for m in METHODS for s, v in table[m].items() if not v > floor[s]]
    assert not below, f"methods at or below the all-visible guess: {below}"


def test_bitmask_within_gap_of_its_height_field(report):
    """bitmask (default thickness 1 radius = 0.5 units at the scenes' radius) against the
    height field of the same finite thickness; above it counts as within."""
    table = per_scene_psnr(report)
    name = _thickness(report)
    assert name == "height field t=0.5", name  # bitmask's own thickness at radius 0.5
    gaps = {s: table[name][s] - v for s, v in table["bitmask"].items()}
    failing = {s: g for s, g in gaps.items() if g > MAX_GAP}
    assert not failing, f"bitmask more than {MAX_GAP} dB below {name}: {failing}"


def _table(text: str, first_header: str) -> dict[str, list[str]]:
    """``{first cell: other cells}`` of the Markdown table whose header starts with ``first_header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0].strip("`")] = cells[1:]
    return rows


def _default_times(text: str) -> dict[str, str]:
    """``{method: ms}`` of docs/BENCHMARKS.md's row 5 at each method's defaults, as printed."""
    from benchmarks.markdown import table_at

    lines = text.splitlines()
    header, rows = table_at(lines, lines.index("## 5. Accuracy against time") + 1)
    preset, ms = header.index("preset"), header.index("ms")
    return {row[0]: row[ms] for row in rows if row[preset] == "defaults" or row[preset].endswith("(defaults)")}


def test_readme_method_table_quotes_the_reports():
    """The README's "which method" numbers are the generated reports' numbers, as printed
    (``python -m benchmarks.readme_table`` writes them)."""
    readme = _table((DOCS.parent / "README.md").read_text(), "method")
    built_in = _table((DOCS / "ACCURACY.md").read_text(), "PSNR vs ray-traced")
    held_out = _table((DOCS / "ACCURACY_HELD_OUT.md").read_text(), "PSNR vs ray-traced")
    times = _default_times((DOCS / "BENCHMARKS.md").read_text())  # row 5: each default's time
    assert set(METHODS) <= set(readme), f"methods missing from the README's table: {set(METHODS) - set(readme)}"
    for method in METHODS:
        psnr_built_in, psnr_held_out, ms = readme[method]
        assert psnr_built_in == built_in[method][-1], method
        assert psnr_held_out == held_out[method][-1], method
        assert ms == times.get(method, "-"), method
    assert readme["all-visible (the floor)"][:2] == [built_in["all-visible"][-1], held_out["all-visible"][-1]]


def gtao_misses(table: dict[str, dict[str, float]], gap: float = MAX_GAP) -> dict[str, str]:
    """``{scene: why}`` where ``gtao`` is more than ``gap`` dB below the infinite-thickness
    height field and ``gtao, 4x steps`` is not (the default's sampling, not the model's)."""
    field = table["height field"]
    out = {}
    for scene, value in table["gtao"].items():
        own, dense = field[scene] - value, field[scene] - table[DENSE][scene]
        if own > gap and dense <= gap:
            out[scene] = f"gtao {value} dB, height field {field[scene]} dB (gap {own:.1f}); 4x steps {table[DENSE][scene]} dB (gap {dense:.1f})"
    return out


def test_gtao_misses_reads_the_rule():
    table = {"height field": {"a": 26.0, "b": 26.0, "c": 26.0, "d": 20.0},
             "gtao": {"a": 25.0, "b": 23.0, "c": 23.0, "d": 25.0},
             DENSE: {"a": 20.0, "b": 25.5, "c": 24.0, "d": 10.0}}
    # a: within; b: more steps close the gap (a miss); c: the model's (excused); d: above
    assert list(gtao_misses(table)) == ["b"]


#: Targets the reports miss, each with its measured reason; strict, so that a report that
#: meets the target fails the test until the mark is removed.
KNOWN_MISS_GRAZING = pytest.mark.xfail(strict=True, reason=(
    "built-in 'grazing': gtao's default steps under-sample the ridged floor, the dense row "
    "closes the gap; more steps by default lose on the means (docs/ACCURACY.md, 'gtao against "
    "the height field'; docs/TUNING.md)"))


@pytest.mark.parametrize("name", [pytest.param(n, marks=KNOWN_MISS_GRAZING) if n == "ACCURACY.md" else n
                                  for n in TARGET_REPORTS])
def test_gtao_within_gap_of_the_height_field_unless_the_model(name):
    """Per scene, gtao's PSNR at most MAX_GAP below the infinite-thickness height field's,
    unless the report's dense row shows the gap is the model's."""
    table = per_scene_psnr((DOCS / name).read_text())
    assert DENSE in table, f"{name} has no {DENSE!r} row: regenerate it with `make eval`"
    misses = gtao_misses(table)
    assert not misses, (f"{name}: gtao more than {MAX_GAP} dB below the infinite-thickness height field where "
                        f"{DENSE} is within it, so the default's sampling and not the model's: {misses}")


def _summary_ms(text: str) -> dict[str, float]:
    """``{method: its current default's ms}`` from docs/TUNING.md's summary."""
    return {m: float(cells[7]) for m, cells in _table(text, "method").items()}


def _time_ratio(method: str, ms: dict[str, float]) -> tuple[float, str]:
    """``method``'s time at 512 x 512 over gtao's default and where it is read: docs/TUNING.md's
    summary, or for ``learned`` (which the sweep does not cover) docs/LEARNED.md's own ratio."""
    if method in ms:
        return ms[method] / ms["gtao"], f"{ms[method]:.0f} ms against gtao {ms['gtao']:.0f} ms"
    assert method == "learned", f"no time of {method} at 512 x 512 in docs/TUNING.md"
    line = next(s for s in (DOCS / "LEARNED.md").read_text().splitlines() if "at 512 x 512" in s and "(ratio " in s)
    return float(line.split("(ratio ")[1].split(")")[0]), line


KNOWN_MISS_LEARNED_TIME = pytest.mark.xfail(strict=True, reason=(
    "learned's prior alone is gtao's default in soft mode (every tap of gtao plus its sigmoids and smooth "
    "maximum), then come its features and a network of about 35 thousand multiply-adds per pixel: learned "
    "takes several times gtao's default (docs/LEARNED.md, 'Time')"))


@KNOWN_MISS_LEARNED_TIME
def test_learned_at_most_twice_gtao():
    """``learned`` (gtao's default as its prior, plus its kernel and network) at most twice
    gtao's default time at 512 x 512, in docs/LEARNED.md's run."""
    ratio, where = _time_ratio("learned", {})
    assert 0.0 < ratio <= 2.0, where


def test_the_most_accurate_default_at_most_five_times_gtao():
    """The most accurate method (mean PSNR against the ray tracer, built-in and held-out
    reports each) at its default, against gtao's default, at 512 x 512 (docs/TUNING.md,
    docs/LEARNED.md)."""
    ms = _summary_ms((DOCS / "TUNING.md").read_text())
    over = {}
    for name in TARGET_REPORTS:
        means = {m: float(cells[-1]) for m, cells in _table((DOCS / name).read_text(), "PSNR vs ray-traced").items()
                 if m in METHODS}
        best = max(means, key=means.get)
        ratio, where = _time_ratio(best, ms)
        if ratio > MAX_TIME_RATIO:
            over[name] = f"{best} ({means[best]} dB) {where}: {ratio:.2f}x"
    assert not over, f"the most accurate default over {MAX_TIME_RATIO:g}x gtao's time at 512 x 512: {over}"
