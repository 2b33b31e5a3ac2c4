"""The project's accuracy targets, checked on the generated accuracy reports.

The harness (``ssao-torch eval``, ``make eval``) writes scores only: ``docs/ACCURACY.md``
(built-in scenes), ``docs/ACCURACY_HELD_OUT.md`` (held-out scenes) and
``docs/ACCURACY_TRUE_NORMALS.md`` (built-in scenes, true normals). The targets are asserted
here, on the per-scene PSNR table (dB against the ray-traced reference), so that a
regenerated report that misses one fails the tests. Only targets that the reports meet are
asserted.
"""

from __future__ import annotations

from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
REPORTS = ("ACCURACY.md", "ACCURACY_HELD_OUT.md", "ACCURACY_TRUE_NORMALS.md")
METHODS = ("auerbach", "crytek", "hemisphere", "hbao", "sao", "gtao", "bitmask")
#: bitmask may fall at most this far below the height field of its own thickness, dB
MAX_GAP = 1.5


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


def test_readme_method_table_quotes_the_reports():
    """The README's "which method" numbers are the generated reports' numbers, as printed."""
    readme = _table((DOCS.parent / "README.md").read_text(), "method")
    built_in = _table((DOCS / "ACCURACY.md").read_text(), "PSNR vs ray-traced")
    held_out = _table((DOCS / "ACCURACY_HELD_OUT.md").read_text(), "PSNR vs ray-traced")
    tuning = _table((DOCS / "TUNING.md").read_text(), "method")  # the summary: each default's point
    for method in METHODS:
        psnr_built_in, psnr_held_out, ms = readme[method]
        assert psnr_built_in == built_in[method][-1], method
        assert psnr_held_out == held_out[method][-1], method
        # the time of the point the sweep chose, or of the default kept beside it
        assert ms in (tuning[method][4], tuning[method][7]), method
    assert readme["all-visible (the floor)"][:2] == [built_in["all-visible"][-1], held_out["all-visible"][-1]]
