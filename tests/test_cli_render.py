"""``ssao-torch render``: depth maps, sidecars and reference AO of a mesh, then ``run`` on them."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from ssao_torch import cli
from ssao_torch.batch import io
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.truth.reference import ray_traced_ao
from ssao_torch.truth.render import orbit_poses, read_poses
from ssao_torch.truth.scenes import look_at, render_depth

H, W, FOV = 12, 16, 60.0


@pytest.fixture
def mesh_file(tmp_path):
    """A box on a floor, as a PLY file."""
    floor = trimesh.creation.box((4.0, 4.0, 0.2))
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.apply_translation((0.0, 0.0, 0.6))
    path = tmp_path / "scene.ply"
    trimesh.util.concatenate([floor, box]).export(path)
    return path


def test_orbit_poses_look_at_the_centre_from_the_fitting_distance():
    centre = np.array([1.0, 2.0, 3.0])
    poses = orbit_poses(centre, 2.0, 5, fov_degrees=60.0, elevation_degrees=20.0)
    for pose in poses:
        to_centre = centre - pose[:3, 3]
        assert np.isclose(np.linalg.norm(to_centre), 2.0 / np.sin(np.radians(30.0)))
        np.testing.assert_allclose(pose[:3, 2], to_centre / np.linalg.norm(to_centre), atol=1e-12)
        assert np.isclose(np.degrees(np.arcsin(-to_centre[2] / np.linalg.norm(to_centre))), 20.0)
    with pytest.raises(ValueError, match="count must be >= 1, got 0"):
        orbit_poses(centre, 1.0, 0, fov_degrees=60.0)


def test_read_poses(tmp_path):
    pose = look_at((0, -5, 1), (0, 0, 0))
    (tmp_path / "a.json").write_text(json.dumps([pose.tolist()]))
    (tmp_path / "b.json").write_text(json.dumps({"poses": [pose.tolist(), pose.tolist()]}))
    (tmp_path / "c.json").write_text(json.dumps([np.eye(3).tolist()]))
    np.testing.assert_array_equal(read_poses(tmp_path / "a.json")[0], pose)
    assert len(read_poses(tmp_path / "b.json")) == 2
    with pytest.raises(ValueError, match=r"pose 0 must be a finite 4 x 4 matrix"):
        read_poses(tmp_path / "c.json")


def test_render_then_run(tmp_path, mesh_file, capsys):
    pose = look_at((0.0, -4.0, 3.0), (0.0, 0.0, 0.3))
    (tmp_path / "poses.json").write_text(json.dumps([pose.tolist()]))
    views = tmp_path / "views"
    argv = ["render", str(mesh_file), "--out", str(views), "--poses", str(tmp_path / "poses.json"),
            "--width", str(W), "--height", str(H), "--fov", str(FOV), "--reference", "--radius", "0.5",
            "--rays", "8", "--format", "npy"]
    assert cli.main(argv) == 0
    K = intrinsics_from_fov(FOV, H, W, dtype=torch.float64).numpy()
    mesh = trimesh.load(mesh_file, force="mesh")
    np.testing.assert_array_equal(np.load(views / "view_000.npy"), render_depth(mesh, K, H, W, pose=pose)[0, 0])
    np.testing.assert_allclose(io.read_sidecar(views / "view_000.json"), K)
    assert json.loads((views / "view_000.json").read_text())["pose"] == pose.tolist()
    reference = ray_traced_ao(mesh, K, H, W, 0.5, rays=8, pose=pose)[0, 0].numpy()
    np.testing.assert_array_equal(np.load(views / "reference" / "view_000.npy"), reference)
    assert "1 views rendered" in capsys.readouterr().out
    assert cli.main(argv) == 0 and "0 views rendered, 1 skipped" in capsys.readouterr().out
    # the rendered folder is a valid `run` input: intrinsics from the sidecar, no --fov needed
    assert cli.main(["run", str(views), "--out", str(tmp_path / "ao"), "--format", "npy", "--no-progress"]) == 0
    assert (tmp_path / "ao" / "view_000.npy").exists()


def test_render_orbit_in_exr(tmp_path, mesh_file, capsys):
    argv = ["render", str(mesh_file), "--out", str(tmp_path / "v"), "--orbit", "2", "--width", str(W),
            "--height", str(H), "--depth-format", "exr"]
    assert cli.main(argv) == 0
    depth = io.read_depth(tmp_path / "v" / "view_001.exr")
    assert depth.shape == (H, W) and (depth > 0).any()


def test_render_usage_errors(tmp_path, mesh_file, capsys):
    (tmp_path / "bad.obj").write_text("this is no mesh")
    assert cli.main(["render", str(tmp_path / "bad.obj"), "--out", str(tmp_path / "v"), "--orbit", "1"]) == 2
    assert "bad.obj" in capsys.readouterr().err
    assert cli.main(["render", str(mesh_file), "--out", str(tmp_path / "v"), "--orbit", "1", "--reference"]) == 2
    assert "--reference needs --radius" in capsys.readouterr().err
