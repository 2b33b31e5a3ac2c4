"""Two full runs and two shards of one job on one --out at the same time (real processes)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from ssao_torch import cli
from ssao_torch.batch import io, manifest

H, W = 12, 16
CHILD = "import sys; from ssao_torch.cli import main; sys.exit(main())"


def _stamp(path: Path) -> tuple:
    st = path.stat()
    return path.read_bytes(), st.st_ino, st.st_mtime_ns


def test_two_writers_and_two_shards_on_one_out(tmp_path, capsys):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    out.mkdir()
    rng = np.random.default_rng(0)
    stems = ["a", "a.png", *(f"f{i:02d}" for i in range(12)), "foreign"]  # a.png and a.png.png both outputs
    for stem in stems:
        np.save(src / f"{stem}.npy", (2.0 + 0.3 * rng.random((H, W))).astype(np.float32))
    (out / "foreign.png").write_bytes(b"not this tool's")  # at the output name of foreign.npy
    (out / "notes.txt").write_text("the user's")
    untouched = {p: _stamp(p) for p in (out / "foreign.png", out / "notes.txt", *src.iterdir())}

    common = [str(src), "--out", str(out), "--fov", "60", "--method", "auerbach", "--batch-size", "1",
              "--workers", "0", "--no-progress"]
    commands = [common, common, [*common, "--shard", "0/2"], [*common, "--shard", "1/2"]]
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, "run", *argv], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=os.environ.copy()) for argv in commands]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]

    for status, stdout, stderr in results:
        # every process refuses foreign.png (of the inputs it has) and fails nothing
        assert "0 failed" in stdout and "Error" not in stderr, (stdout, stderr)
    full = [r for r in results[:2]]
    for status, stdout, stderr in full:
        assert status == 1 and "1 refused" in stdout and "foreign.png" in stderr, (stdout, stderr)

    outputs = {f"{stem}.png" for stem in stems if stem != "foreign"}
    assert {p.name for p in out.iterdir()} == outputs | {"foreign.png", "notes.txt", manifest.MANIFEST_DIR}
    assert {p.name for p in (out / manifest.MANIFEST_DIR).iterdir()} <= (
        {f"{name}.json" for name in outputs} | {f"{name}.lock" for name in outputs} | {"foreign.png.lock"})
    assert all(_stamp(p) == before for p, before in untouched.items())

    assert cli.main(["run", str(src), "--out", str(tmp_path / "alone"), "--fov", "60", "--no-progress"]) == 0
    capsys.readouterr()
    alone = manifest.read_record(tmp_path / "alone" / "a.png")["job"]
    for name in outputs:
        stem = name[: -len(".png")]
        assert manifest.decide(out / name, src / f"{stem}.npy", alone, overwrite=False) == ("done", "up to date")
        np.testing.assert_array_equal(io.read_visibility(out / name), io.read_visibility(tmp_path / "alone" / name))
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(io.TEMP_SUFFIX)]
    assert leftovers == []
