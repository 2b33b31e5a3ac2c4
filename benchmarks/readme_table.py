"""The README's "Which method" table, read from the reports that measured it.

    python -m benchmarks.readme_table

The README shows, per method at its defaults, the mean PSNR over the built-in scenes
(docs/ACCURACY.md) and over the held-out scenes (docs/ACCURACY_HELD_OUT.md), both from the
harness's "Mean over scenes" table against the ray-traced reference, and the time of one call
at the method's defaults from docs/BENCHMARKS.md's row 5 ("Accuracy against time", the
default path at 256 x 192, every method timed in one run; ``-`` for a method that row does
not time). The table lies between :data:`BEGIN` and :data:`END`; nothing else in the README
is touched. Regenerating a report and then running this keeps the README's figures the
reports' own (``tests/test_reports.py`` checks that they are).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from ssao_torch import METHODS
from ssao_torch.batch.io import atomic_write

from .markdown import table_at

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BUILT_IN, HELD_OUT, BENCHMARKS = (ROOT / "docs" / name
                                  for name in ("ACCURACY.md", "ACCURACY_HELD_OUT.md", "BENCHMARKS.md"))
#: the section of docs/BENCHMARKS.md the times are read from, and its image size
TIMES, TIMES_SIZE = "## 5. Accuracy against time", "256x192"
#: the markers about the generated table in README.md
BEGIN = "<!-- table written by `python -m benchmarks.readme_table` from the reports: do not edit -->"
END = "<!-- end of the table -->"
#: the harness's floor row, shown under the methods
FLOOR = "all-visible"

__all__ = ["BEGIN", "END", "mean_psnr", "default_ms", "table", "rewritten", "main"]


def _table(path: Path, heading: str) -> tuple[list[str], list[list[str]]]:
    """The header and body rows of the first table after the line ``heading`` of the report ``path``."""
    lines = path.read_text().splitlines()
    if heading not in lines:
        raise ValueError(f"{path} has no section {heading!r}: regenerate it with the command in its header")
    return table_at(lines, lines.index(heading) + 1)


def mean_psnr(path: Path) -> dict[str, str]:
    """``{row: PSNR}`` of a harness report's "Mean over scenes" table (the ray-traced column), as written."""
    _, rows = _table(path, "## Mean over scenes")
    return {row[0].strip("*"): row[1].split("/")[0].strip() for row in rows}


def default_ms(path: Path) -> dict[str, str]:
    """``{method: ms}`` of docs/BENCHMARKS.md's row 5: each method's time at its defaults (the
    preset marked "(defaults)", or "defaults")."""
    header, rows = _table(path, TIMES)
    preset, column = header.index("preset"), header.index("ms")
    return {row[0]: row[column] for row in rows if row[preset] == "defaults" or row[preset].endswith("(defaults)")}


def table(built_in: Path = BUILT_IN, held_out: Path = HELD_OUT, benchmarks: Path = BENCHMARKS) -> str:
    """The markdown table, every method of :data:`ssao_torch.METHODS` and the floor."""
    psnr_b, psnr_h, ms = mean_psnr(built_in), mean_psnr(held_out), default_ms(benchmarks)
    missing = [m for m in (*METHODS, FLOOR) if m not in psnr_b or m not in psnr_h]
    if missing:
        raise ValueError(f"the accuracy reports lack rows for {missing}: regenerate them with `ssao-torch eval`")
    lines = [f"| method | PSNR dB, built-in | PSNR dB, held-out | ms at {TIMES_SIZE} |", "|---|---|---|---|"]
    lines += [f"| `{m}` | {psnr_b[m]} | {psnr_h[m]} | {ms.get(m, '-')} |" for m in METHODS]
    lines.append(f"| {FLOOR} (the floor) | {psnr_b[FLOOR]} | {psnr_h[FLOOR]} | - |")
    return "\n".join(lines)


def rewritten(readme: str, new_table: str) -> str:
    """``readme`` with the text between :data:`BEGIN` and :data:`END` replaced by ``new_table``."""
    pattern = re.compile(re.escape(BEGIN) + r"\n.*?\n" + re.escape(END), flags=re.DOTALL)
    if len(pattern.findall(readme)) != 1:
        raise ValueError(f"README.md must hold the markers {BEGIN!r} and {END!r} once, around the table")
    return pattern.sub(lambda _: f"{BEGIN}\n{new_table}\n{END}", readme)


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m benchmarks.readme_table", description=__doc__.splitlines()[0]).parse_args(argv)
    current = README.read_text()
    wanted = rewritten(current, table())
    if wanted != current:
        atomic_write(README, lambda f: f.write(wanted.encode()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
