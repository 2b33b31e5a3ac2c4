"""The output folder's manifest: files the tool did not write are never touched, resume trusts
only complete outputs made from the same input and options."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from ssao_torch.batch import io, manifest

from cli_runs import H, W
from cli_runs import depth_map as _depth
from cli_runs import run_cli as _run
SRC = Path(__file__).resolve().parents[1] / "src" / "ssao_torch" / "batch"




def _stamp(path: Path) -> tuple:
    st = path.stat()
    return path.read_bytes(), st.st_ino, st.st_mtime_ns


def test_overwrite_never_replaces_a_file_the_tool_did_not_write(tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    np.savez(d / "scan.npz", depth=_depth())
    np.save(d / "scan.npy", np.full((H, W), 7.0, np.float32))  # another depth map, same stem
    before = _stamp(d / "scan.npy")
    for extra in ((), ("--overwrite",)):
        status, out, err = _run(d / "scan.npz", "--out", d, "--format", "npy", "--fov", 60, *extra, capsys=capsys)
        assert status == 1, (out, err)
        assert "1 refused" in out and "0 done" in out and "a file this tool did not write" in err
        assert _stamp(d / "scan.npy") == before and np.load(d / "scan.npy").max() == 7.0


def test_overwrite_never_replaces_a_png_depth_map_beside_the_exr_inputs(tmp_path, capsys):
    from PIL import Image

    d = tmp_path / "d2"
    d.mkdir()
    io.write_depth(_depth(), d / "v1.exr", "exr")
    Image.fromarray(np.full((H, W), 3000, np.uint16)).save(d / "v1.png")
    before = _stamp(d / "v1.png")
    status, out, err = _run(d / "*.exr", "--out", d, "--fov", 60, "--overwrite", capsys=capsys)
    assert status == 1 and "1 refused" in out, (out, err)
    assert _stamp(d / "v1.png") == before


def test_the_record_describes_the_output(tmp_path, capsys):
    io.write_depth(_depth(), tmp_path / "a.npy")
    assert _run(tmp_path / "a.npy", "--out", tmp_path / "o", "--fov", 60, "--set", "angles=even",
                capsys=capsys)[0] == 0
    record = json.loads((tmp_path / "o" / manifest.MANIFEST_DIR / "a.png.json").read_text())
    assert record["input"]["file"]["path"] == str((tmp_path / "a.npy").resolve())
    assert record["input"]["file"]["size"] == (tmp_path / "a.npy").stat().st_size
    assert record["digest"] == manifest.file_digest(tmp_path / "o" / "a.png")
    assert record["job"]["method"] == "auerbach" and record["job"]["fov"] == 60.0
    assert record["job"]["settings"] == {"angles": "'even'"} and record["job"]["fmt"] == "png"


def _first_run(tmp_path, capsys, *extra) -> tuple[Path, Path, tuple]:
    src = tmp_path / "in" / "a.npy"
    src.parent.mkdir()
    io.write_depth(_depth(), src)
    args = (src, "--out", tmp_path / "o", "--fov", 60, "--format", "npy", *extra)
    assert _run(*args, capsys=capsys)[0] == 0
    return src, tmp_path / "o" / "a.npy", args


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_output_of_the_tool_is_recomputed(tmp_path, capsys, damage):
    src, out, args = _first_run(tmp_path, capsys)
    good = out.read_bytes()
    out.write_bytes(b"" if damage == "empty" else good[:100])
    status, stdout, err = _run(*args, capsys=capsys)
    assert status == 0 and "1 done, 0 skipped" in stdout and "damaged" in err, (stdout, err)
    assert out.read_bytes() == good


def test_same_size_corruption_is_caught_by_the_hash(tmp_path, capsys):
    src, out, args = _first_run(tmp_path, capsys)
    good = out.read_bytes()
    out.write_bytes(good[:-4] + b"\0\0\0\0")
    status, stdout, err = _run(*args, capsys=capsys)
    assert status == 0 and "1 done" in stdout and "hash" in err
    assert out.read_bytes() == good


def test_an_output_older_than_its_changed_input_is_recomputed(tmp_path, capsys):
    src, out, args = _first_run(tmp_path, capsys)
    io.write_depth(_depth(1), src)  # same size, new content and mtime
    status, stdout, err = _run(*args, capsys=capsys)
    assert status == 0 and "1 done" in stdout and "input or its sidecar changed" in err
    ssao_out = np.load(out)
    assert _run(src, "--out", tmp_path / "fresh", "--fov", 60, "--format", "npy", capsys=capsys)[0] == 0
    np.testing.assert_array_equal(ssao_out, np.load(tmp_path / "fresh" / "a.npy"))


def test_a_new_sidecar_or_other_options_recompute(tmp_path, capsys):
    src, out, args = _first_run(tmp_path, capsys)
    status, stdout, _ = _run(*args, "--set", "angles=even", capsys=capsys)
    assert status == 0 and "1 done" in stdout
    status, stdout, _ = _run(*args, "--set", "angles=even", capsys=capsys)
    assert status == 0 and "0 done, 1 skipped (up to date)" in stdout
    io.write_sidecar(np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]]), src.with_suffix(".json"))
    status, stdout, err = _run(*args, "--set", "angles=even", capsys=capsys)
    assert status == 0 and "1 done" in stdout and "sidecar changed" in err


def test_a_folder_at_the_output_name_is_refused_and_left_alone(tmp_path, capsys):
    src = tmp_path / "a.npy"
    io.write_depth(_depth(), src)
    (tmp_path / "o" / "a.png").mkdir(parents=True)
    (tmp_path / "o" / "a.png" / "keep.txt").write_text("mine")
    for extra in ((), ("--overwrite",)):
        status, stdout, err = _run(src, "--out", tmp_path / "o", "--fov", 60, *extra, capsys=capsys)
        assert status == 1 and "1 refused" in stdout and "a folder is at the output name" in err
        assert (tmp_path / "o" / "a.png" / "keep.txt").read_text() == "mine"


def test_a_foreign_empty_file_is_refused_not_skipped(tmp_path, capsys):
    src = tmp_path / "a.npy"
    io.write_depth(_depth(), src)
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "a.png").write_bytes(b"")
    status, stdout, _ = _run(src, "--out", tmp_path / "o", "--fov", 60, capsys=capsys)
    assert status == 1 and "0 skipped" in stdout and "1 refused" in stdout
    assert (tmp_path / "o" / "a.png").read_bytes() == b""


def test_overwrite_rewrites_an_up_to_date_output(tmp_path, capsys):
    src, out, args = _first_run(tmp_path, capsys)
    inode = out.stat().st_ino
    status, stdout, _ = _run(*args, "--overwrite", capsys=capsys)
    assert status == 0 and "1 done" in stdout and out.stat().st_ino != inode
    assert manifest.decide(out, src, manifest.read_record(out)["job"], overwrite=False) == ("done", "up to date")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            found.add(node.module or "")
            found.update(alias.name for alias in node.names if node.module is None)
    return found


def test_no_import_cycle_between_the_runners():
    """The local runner and the Ray one share plan/work/manifest; neither module imports the
    other at module level, and none of the shared modules imports a runner."""
    assert "run" not in _imports(SRC / "distributed.py")
    for shared in ("plan.py", "work.py", "manifest.py", "io.py"):
        assert not _imports(SRC / shared) & {"run", "distributed"}, shared
