"""Inputs and options of ``ssao-torch run`` checked before any work: non-regular files,
multi-page TIFFs, boolean sidecar entries, --max-depth, usage errors at planning."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
import torch

import ssao_torch
from ssao_torch.batch import io
from ssao_torch.camera import intrinsics_from_fov

from cli_runs import H, W
from cli_runs import depth_map as _depth
from cli_runs import run_cli as _run




def _within(seconds: float, call):
    """``call()``'s result or exception, failing the test if it does not return in time."""
    box: dict = {}

    def target():
        try:
            box["value"] = call()
        except BaseException as err:  # noqa: BLE001 - handed back to the test
            box["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still blocked after {seconds} s"
    if "error" in box:
        raise box["error"]
    return box["value"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs (POSIX)")
def test_a_fifo_input_or_sidecar_is_refused_without_opening_it(tmp_path):
    os.mkfifo(tmp_path / "x.npy")
    with pytest.raises(io.DepthFileError, match="is a FIFO, not a regular file"):
        _within(10, lambda: io.read_depth(tmp_path / "x.npy"))
    os.mkfifo(tmp_path / "y.json")
    with pytest.raises(io.DepthFileError, match="is a FIFO"):
        _within(10, lambda: io.read_sidecar(tmp_path / "y.json"))


def test_a_folder_named_like_an_input_is_refused(tmp_path):
    (tmp_path / "x.npy").mkdir()
    with pytest.raises(io.DepthFileError, match="is a folder, not a regular file"):
        io.read_depth(tmp_path / "x.npy")


def test_a_two_page_tiff_is_refused(tmp_path):
    import tifffile

    with tifffile.TiffWriter(tmp_path / "two.tiff") as tif:
        tif.write(_depth(0))
        tif.write(_depth(1))
    with pytest.raises(io.DepthFileError, match="holds 2 TIFF pages"):
        io.read_depth(tmp_path / "two.tiff")
    tifffile.imwrite(tmp_path / "one.tiff", _depth(0))
    np.testing.assert_array_equal(io.read_depth(tmp_path / "one.tiff"), _depth(0))


@pytest.mark.parametrize("text", ['{"fx": true, "fy": 20, "cx": 7.5, "cy": 5.5}',
                                  '{"K": [[20, 0, 7.5], [0, 20, 5.5], [0, 0, true]]}',
                                  '{"fx": "20", "fy": 20, "cx": 7.5, "cy": 5.5}'])
def test_a_sidecar_entry_that_is_no_number_is_refused(tmp_path, text):
    (tmp_path / "s.json").write_text(text)
    with pytest.raises(io.DepthFileError, match="intrinsics must be numbers"):
        io.read_sidecar(tmp_path / "s.json")


def test_a_sidecar_k_off_the_intrinsics_pattern_is_refused(tmp_path):
    (tmp_path / "s.json").write_text('{"K": [[20, 0, 7.5], [3, 20, 5.5], [0, 0, 1]]}')
    with pytest.raises(io.DepthFileError, match=r"K must be finite, \[\[fx, s, cx\], \[0, fy, cy\]"):
        io.read_sidecar(tmp_path / "s.json")


def test_max_depth_makes_a_stored_sky_background(tmp_path, capsys):
    depth = _depth()
    depth[:4] = np.finfo(np.float32).max  # a sky stored as a huge constant
    np.save(tmp_path / "sky.npy", depth)
    status, out, err = _run(tmp_path / "sky.npy", "--out", tmp_path / "o", "--fov", 60, "--format", "npy",
                            "--max-depth", 100, capsys=capsys)
    assert status == 0, (out, err)
    vis = np.load(tmp_path / "o" / "sky.npy")
    cleared = torch.from_numpy(np.where(depth > 100, 0.0, depth).astype(np.float32))[None, None]
    expected = ssao_torch.ssao(cleared, intrinsics_from_fov(60.0, H, W), method="auerbach", radius=None)[0, 0]
    np.testing.assert_allclose(vis, expected.numpy(), atol=1e-6)
    assert (vis[:4] == 1).all() and np.isfinite(vis).all()


def test_max_depth_leaving_nothing_fails_the_file(tmp_path, capsys):
    np.save(tmp_path / "far.npy", _depth() + 50)
    status, _, err = _run(tmp_path / "far.npy", "--out", tmp_path / "o", "--fov", 60, "--max-depth", 10,
                          capsys=capsys)
    assert status == 1 and "no pixel with a depth in (0, --max-depth 10]" in err


@pytest.mark.parametrize("argv, words", [
    (["--fov", "60", "--set", "temperature=-1"], "temperature must be"),
    (["--fov", "60", "--set", "temperature=0"], "temperature must be"),
    (["--fx", "100", "--cx", "nan"], "cx must be finite"),
    (["--fx", "100", "--cy", "inf"], "cy must be finite"),
    (["--fov", "1e-300"], "fov must give a finite focal length"),
    (["--fov", "60", "--max-depth", "0"], "max_depth must be finite and > 0"),
    (["--fov", "60", "--max-depth", "nan"], "max_depth must be finite and > 0"),
    (["--fov", "60", "--out", ""], "argument --out: expected a folder name"),
])
def test_bad_options_fail_at_planning_with_status_2(tmp_path, capsys, monkeypatch, argv, words):
    np.save(tmp_path / "a.npy", _depth())
    monkeypatch.chdir(tmp_path)  # '' would have meant this folder
    status, out, err = _run(tmp_path / "a.npy", "--out", tmp_path / "o", *argv, capsys=capsys)
    assert status == 2 and words in err, (out, err)
    assert "Traceback" not in err and not (tmp_path / "o").exists() and not (tmp_path / "a.png").exists()


def test_a_regular_file_as_out_is_a_usage_error(tmp_path, capsys):
    np.save(tmp_path / "a.npy", _depth())
    (tmp_path / "o").write_text("not a folder")
    status, _, err = _run(tmp_path / "a.npy", "--out", tmp_path / "o", "--fov", 60, capsys=capsys)
    assert status == 2 and "--out" in err and "is not a folder" in err
    assert (tmp_path / "o").read_text() == "not a folder"
