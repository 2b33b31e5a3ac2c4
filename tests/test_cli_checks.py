"""``render`` and ``eval`` refuse bad options and unwritable outputs with status 2 before any work."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ssao_torch import cli
from ssao_torch.evaluation import harness

trimesh = pytest.importorskip("trimesh")


def _status(argv) -> int:
    try:
        return cli.main([str(a) for a in argv])
    except SystemExit as stop:  # argparse's usage errors
        return stop.code


@pytest.fixture
def mesh_file(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box().export(path)
    return path


@pytest.mark.parametrize("argv, words", [
    (["--reference", "--radius", "0.5", "--rays", "0"], "argument --rays"),
    (["--reference", "--radius", "0.5", "--rays", "-5"], "argument --rays"),
    (["--reference", "--radius", "inf"], "argument --radius"),
    (["--width", "0"], "argument --width"),
    (["--fov", "1e-300"], "focal length"),
])
def test_render_bad_options(tmp_path, mesh_file, capsys, argv, words):
    status = _status(["render", mesh_file, "--out", tmp_path / "v", "--orbit", 1, *argv])
    err = capsys.readouterr().err
    assert status == 2 and words in err and "Traceback" not in err
    assert not (tmp_path / "v").exists()


@pytest.mark.parametrize("rotation", [np.zeros((3, 3)), 2 * np.eye(3), np.diag([1.0, 1.0, -1.0])])
def test_render_refuses_a_pose_that_is_no_rotation(tmp_path, mesh_file, capsys, rotation):
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = (0, 0, -3)
    (tmp_path / "poses.json").write_text(json.dumps([pose.tolist()]))
    status = _status(["render", mesh_file, "--out", tmp_path / "v", "--poses", tmp_path / "poses.json"])
    err = capsys.readouterr().err
    assert status == 2 and "pose 0's 3 x 3 rotation must be orthonormal with determinant +1" in err
    assert not (tmp_path / "v").exists()


@pytest.mark.parametrize("keep", [0, 50, 100, -1])
def test_render_names_a_truncated_stl(tmp_path, mesh_file, capsys, keep):
    data = mesh_file.read_bytes()
    (tmp_path / "cut.stl").write_bytes(data[:keep])
    status = _status(["render", tmp_path / "cut.stl", "--out", tmp_path / "v", "--orbit", 1])
    err = capsys.readouterr().err
    assert status == 2 and f"mesh file {tmp_path / 'cut.stl'} is a truncated" in err


def test_render_refuses_an_unwritable_out_before_rendering(tmp_path, mesh_file, capsys, monkeypatch):
    (tmp_path / "v").write_text("a file")
    monkeypatch.setattr("ssao_torch.truth.render._render_view", lambda *a: pytest.fail("rendered"))
    status = _status(["render", mesh_file, "--out", tmp_path / "v", "--orbit", 1])
    assert status == 2 and "--out" in capsys.readouterr().err and (tmp_path / "v").read_text() == "a file"


@pytest.mark.parametrize("argv, words", [
    (["--height", "0"], "argument --height"),
    (["--rays", "0"], "argument --rays"),
    (["--steps", "0"], "argument --steps"),
    (["--height-field-rays", "0"], "argument --height-field-rays"),
    (["--thickness", "-1"], "argument --thickness"),
    (["--cache", "{tmp}/FILE"], "--cache"),
    (["--figures", "{tmp}/FILE"], "--figures"),
    (["--out", "{tmp}/FILE/report.md"], "--out"),
    (["--out", "{tmp}/DIR"], "--out"),
])
def test_eval_bad_options_before_any_work(tmp_path, capsys, monkeypatch, argv, words):
    (tmp_path / "FILE").write_text("a file")
    (tmp_path / "DIR").mkdir()
    argv = [a.format(tmp=tmp_path) for a in argv]
    monkeypatch.setattr(harness, "evaluate", lambda *a, **k: pytest.fail("evaluate ran"))
    defaults = ["--out", tmp_path / "r.md", "--figures", tmp_path / "fig", "--cache", tmp_path / "cache"]
    status = _status(["eval", "--methods", "auerbach", *defaults, *argv])
    err = capsys.readouterr().err
    assert status == 2 and words in err and "Traceback" not in err, err
    assert (tmp_path / "FILE").read_text() == "a file"


@pytest.mark.parametrize("damage", ["empty", "truncated", "folder"])
def test_render_redoes_a_view_whose_files_are_damaged(tmp_path, mesh_file, capsys, damage):
    argv = ["render", mesh_file, "--out", tmp_path / "v", "--orbit", 1, "--width", 16, "--height", 12]
    assert _status(argv) == 0
    depth = tmp_path / "v" / "view_000.npy"
    good = depth.read_bytes()
    if damage == "folder":
        depth.unlink()
        depth.mkdir()
    else:
        depth.write_bytes(b"" if damage == "empty" else good[:100])
    capsys.readouterr()
    status = _status(argv)
    out, err = capsys.readouterr()
    if damage == "folder":  # never replaced: refused before any view is rendered
        assert status == 2 and "not a regular file at an output name" in err and depth.is_dir()
    else:
        assert status == 0 and "1 views rendered, 0 skipped" in out
        assert depth.read_bytes() == good
