"""ssao_torch.batch.io: depth-map files in (every format, every way a file can be bad), AO out."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import tifffile
from PIL import Image

from ssao_torch.batch import io

DEPTH = (1.0 + np.arange(12, dtype=np.float32).reshape(3, 4) / 8.0)  # (3, 4)


def _exr(path, channels):
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))


class TestReadDepth:
    def test_npy_shapes(self, tmp_path):
        for i, shape in enumerate([(3, 4), (1, 3, 4), (3, 4, 1), (1, 1, 3, 4)]):
            np.save(tmp_path / f"d{i}.npy", DEPTH.reshape(shape))
            np.testing.assert_array_equal(io.read_depth(tmp_path / f"d{i}.npy"), DEPTH)

    def test_npy_float64_kept(self, tmp_path):
        np.save(tmp_path / "d.npy", DEPTH.astype(np.float64) * 1e300)
        assert io.read_depth(tmp_path / "d.npy").dtype == np.float64

    def test_npz_keys(self, tmp_path):
        np.savez(tmp_path / "one.npz", anything=DEPTH)
        np.savez(tmp_path / "named.npz", depth=DEPTH, rgb=np.zeros((3, 4, 3)))
        np.savez(tmp_path / "two.npz", a=DEPTH, b=DEPTH * 2)
        np.testing.assert_array_equal(io.read_depth(tmp_path / "one.npz"), DEPTH)
        np.testing.assert_array_equal(io.read_depth(tmp_path / "named.npz"), DEPTH)
        np.testing.assert_array_equal(io.read_depth(tmp_path / "two.npz", npz_key="b"), DEPTH * 2)
        with pytest.raises(io.DepthFileError, match=r"two\.npz.*--npz-key"):
            io.read_depth(tmp_path / "two.npz")
        with pytest.raises(io.DepthFileError, match=r"no array 'c'.*\['a', 'b'\]"):
            io.read_depth(tmp_path / "two.npz", npz_key="c")

    def test_png16_scaled(self, tmp_path):
        stored = np.array([[0, 1000, 65535]], dtype=np.uint16)
        Image.fromarray(stored).save(tmp_path / "d.png")
        np.testing.assert_allclose(io.read_depth(tmp_path / "d.png", depth_scale=0.001), [[0.0, 1.0, 65.535]],
                                   rtol=1e-6)
        with pytest.raises(io.DepthFileError, match=r"d\.png: holds integers.*--depth-scale"):
            io.read_depth(tmp_path / "d.png")

    def test_png_8bit_and_rgb_refused(self, tmp_path):
        Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / "g.png")
        Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(tmp_path / "c.png")
        with pytest.raises(io.DepthFileError, match=r"g\.png: expected a 16-bit.*'L'.*too few"):
            io.read_depth(tmp_path / "g.png", depth_scale=1.0)
        with pytest.raises(io.DepthFileError, match=r"c\.png: expected a 16-bit.*'RGB'"):
            io.read_depth(tmp_path / "c.png", depth_scale=1.0)

    def test_tiff_float_and_integer(self, tmp_path):
        tifffile.imwrite(tmp_path / "f.tif", DEPTH)
        tifffile.imwrite(tmp_path / "i.tiff", np.array([[0, 2000]], np.uint16))
        np.testing.assert_array_equal(io.read_depth(tmp_path / "f.tif"), DEPTH)
        np.testing.assert_allclose(io.read_depth(tmp_path / "i.tiff", depth_scale=0.001), [[0.0, 2.0]])
        np.testing.assert_allclose(io.read_depth(tmp_path / "f.tif", depth_scale=2.0), 2 * DEPTH)

    def test_exr_channels(self, tmp_path):
        _exr(tmp_path / "z.exr", {"Z": DEPTH, "R": np.zeros_like(DEPTH)})
        _exr(tmp_path / "r.exr", {"R": DEPTH, "G": DEPTH})
        np.testing.assert_array_equal(io.read_depth(tmp_path / "z.exr"), DEPTH)
        np.testing.assert_array_equal(io.read_depth(tmp_path / "r.exr", exr_channel="G"), DEPTH)
        with pytest.raises(io.DepthFileError, match=r"r\.exr: has channels \['G', 'R'\].*--exr-channel"):
            io.read_depth(tmp_path / "r.exr")

    def test_exr_without_package_names_it(self, tmp_path, monkeypatch):
        import sys

        _exr(tmp_path / "z.exr", {"Z": DEPTH})
        monkeypatch.setitem(sys.modules, "OpenEXR", None)  # import OpenEXR -> ImportError
        with pytest.raises(io.DepthFileError, match=r"z\.exr: reading EXR needs the Python package 'openexr'"):
            io.read_depth(tmp_path / "z.exr")

    @pytest.mark.parametrize("suffix", [".npy", ".npz", ".png", ".tiff", ".exr"])
    def test_corrupt_truncated_empty_file(self, tmp_path, suffix):
        good = tmp_path / f"good{suffix}"
        if suffix == ".npy":
            np.save(good, np.ones((16, 16), np.float32))
        elif suffix == ".npz":
            np.savez_compressed(good, depth=np.random.default_rng(0).random((16, 16)))
        elif suffix == ".png":
            Image.fromarray(np.random.default_rng(0).integers(0, 65535, (16, 16)).astype(np.uint16)).save(good)
        elif suffix == ".tiff":
            tifffile.imwrite(good, np.ones((16, 16), np.float32))
        else:
            _exr(good, {"Z": np.random.default_rng(0).random((16, 16)).astype(np.float32)})
        data = good.read_bytes()
        variants = {"truncated": data[: len(data) // 2], "corrupt": b"not a depth map at all" * 3, "empty": b""}
        for name, content in variants.items():
            bad = tmp_path / f"{name}{suffix}"
            bad.write_bytes(content)
            with pytest.raises(io.DepthFileError, match=rf"{name}\{suffix}: "):
                io.read_depth(bad, depth_scale=1.0)

    def test_wrong_rank_empty_array_and_type(self, tmp_path):
        np.save(tmp_path / "rgb.npy", np.ones((4, 4, 3)))
        np.save(tmp_path / "vec.npy", np.ones(5))
        np.save(tmp_path / "none.npy", np.ones((0, 4)))
        np.save(tmp_path / "text.npy", np.array([["a", "b"]]))
        with pytest.raises(io.DepthFileError, match=r"rgb\.npy: expected one 2-D depth map.*\(4, 4, 3\)"):
            io.read_depth(tmp_path / "rgb.npy")
        with pytest.raises(io.DepthFileError, match=r"vec\.npy: expected one 2-D.*\(5,\)"):
            io.read_depth(tmp_path / "vec.npy")
        with pytest.raises(io.DepthFileError, match=r"none\.npy: is empty \(shape \(0, 4\)\)"):
            io.read_depth(tmp_path / "none.npy")
        with pytest.raises(io.DepthFileError, match=r"text\.npy: expected a numeric"):
            io.read_depth(tmp_path / "text.npy")

    def test_unsupported_suffix_and_missing_file(self, tmp_path):
        (tmp_path / "d.jpg").write_bytes(b"x")
        with pytest.raises(io.DepthFileError, match=r"d\.jpg: unsupported suffix '\.jpg'"):
            io.read_depth(tmp_path / "d.jpg")
        with pytest.raises(io.DepthFileError, match=r"gone\.npy: cannot read.*FileNotFoundError"):
            io.read_depth(tmp_path / "gone.npy")

    def test_bad_depth_scale(self, tmp_path):
        np.save(tmp_path / "d.npy", DEPTH)
        with pytest.raises(ValueError, match="depth_scale must be finite and > 0, got -1"):
            io.read_depth(tmp_path / "d.npy", depth_scale=-1.0)


class TestSidecar:
    def test_fx_fy_cx_cy_and_K(self, tmp_path):
        a, b = tmp_path / "a.json", tmp_path / "b.json"
        a.write_text(json.dumps({"fx": 10, "fy": 12, "cx": 1.5, "cy": 2.5, "note": "ignored"}))
        b.write_text(json.dumps({"K": [[10, 0, 1.5], [0, 12, 2.5], [0, 0, 1]]}))
        expected = [[10.0, 0.0, 1.5], [0.0, 12.0, 2.5], [0.0, 0.0, 1.0]]
        assert io.read_sidecar(a).tolist() == expected
        assert io.read_sidecar(b).tolist() == expected
        assert io.sidecar_path(tmp_path / "x.y.npy") == tmp_path / "x.y.json"

    @pytest.mark.parametrize("text, match", [
        ("{not json", "cannot read the intrinsics sidecar"),
        ("[1, 2]", "expected a JSON object"),
        ('{"fx": 1, "fy": 1}', r"missing \['cx', 'cy'\]"),
        ('{"fx": "a", "fy": 1, "cx": 0, "cy": 0}', "intrinsics must be numbers"),
        ('{"K": [[1, 0], [0, 1]]}', r"'K' must be 3 x 3, got shape \(2, 2\)"),
        ('{"fx": -1, "fy": 1, "cx": 0, "cy": 0}', "fx > 0"),
        ('{"K": [[1, 0, 0], [0, 1, 0], [0, 1, 1]]}', r"\[0, 0, 1\]\] with fx > 0"),
    ])
    def test_bad_sidecar_named(self, tmp_path, text, match):
        path = tmp_path / "s.json"
        path.write_text(text)
        with pytest.raises(io.DepthFileError, match=rf"s\.json: .*{match}"):
            io.read_sidecar(path)


class TestWrite:
    VIS = np.array([[0.0, 0.25, 0.5], [0.75, 0.999, 1.0]], np.float32)  # (2, 3)

    @pytest.mark.parametrize("fmt, tolerance", [("png", 0.5 / 255), ("png16", 0.5 / 65535), ("tiff", 0.0),
                                                ("npy", 0.0)])
    def test_round_trip(self, tmp_path, fmt, tolerance):
        path = io.output_path(tmp_path / "in" / "view.7.exr", tmp_path, fmt)
        assert path.name == "view.7" + io.OUTPUT_FORMATS[fmt]
        io.write_visibility(self.VIS, path, fmt)
        np.testing.assert_allclose(io.read_visibility(path), self.VIS, atol=tolerance + 1e-7, rtol=0)
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name])

    def test_png_bit_depths(self, tmp_path):
        io.write_visibility(self.VIS, tmp_path / "a.png", "png")
        io.write_visibility(self.VIS, tmp_path / "b.png", "png16")
        with Image.open(tmp_path / "a.png") as a, Image.open(tmp_path / "b.png") as b:
            assert a.mode == "L" and b.mode.startswith("I;16")

    def test_interrupted_write_leaves_old_file_and_no_temp(self, tmp_path, monkeypatch):
        path = tmp_path / "v.npy"
        io.write_visibility(self.VIS, path, "npy")
        before = path.read_bytes()

        def half_then_interrupt(vis, f):
            f.write(b"\x93NUMPY half")
            raise KeyboardInterrupt

        monkeypatch.setitem(io._ENCODERS, "npy", half_then_interrupt)
        with pytest.raises(KeyboardInterrupt):
            io.write_visibility(self.VIS * 0, path, "npy")
        assert path.read_bytes() == before
        assert [p.name for p in tmp_path.iterdir()] == ["v.npy"]

    def test_output_permissions_follow_umask(self, tmp_path):
        io.write_visibility(self.VIS, tmp_path / "v.npy", "npy")
        assert (tmp_path / "v.npy").stat().st_mode & 0o777 == 0o666 & ~io._umask()

    def test_stale_temp_files(self, tmp_path):
        import subprocess
        import sys

        dead = subprocess.Popen([sys.executable, "-c", "pass"])
        dead.wait()
        host = io._host()
        stale = tmp_path / f"{io.TEMP_PREFIX}{host}.{dead.pid}.x1y2{io.TEMP_SUFFIX}"
        kept = [tmp_path / f"{io.TEMP_PREFIX}{host}.{os.getpid()}.ab{io.TEMP_SUFFIX}",  # this (live) process
                tmp_path / f"{io.TEMP_PREFIX}{host}.{os.getppid()}.ab{io.TEMP_SUFFIX}",  # another live one
                tmp_path / f"{io.TEMP_PREFIX}otherhost.{dead.pid}.ab{io.TEMP_SUFFIX}",  # another host's
                tmp_path / f".a.png.{dead.pid}{io.TEMP_SUFFIX}",  # not this tool's pattern
                tmp_path / f"{io.TEMP_PREFIX}{host}.{dead.pid}.x1y2{io.TEMP_SUFFIX}.png"]  # an output's name
        for p in [stale, *kept]:
            p.write_bytes(b"")
        assert io.stale_temp_files(tmp_path) == [stale]

    def test_bad_arguments(self, tmp_path):
        with pytest.raises(ValueError, match=r"fmt must be one of .*got 'jpg'"):
            io.write_visibility(self.VIS, tmp_path / "v.jpg", "jpg")
        with pytest.raises(ValueError, match=r"visibility must have shape \(H, W\), got \(1, 2, 3\)"):
            io.write_visibility(self.VIS[None], tmp_path / "v.npy", "npy")


class TestWriteDepth:
    @pytest.mark.parametrize("fmt", sorted(io.DEPTH_FORMATS))
    def test_round_trip(self, tmp_path, fmt):
        depth = np.where(DEPTH > 1.5, DEPTH, 0.0).astype(np.float32)  # with background
        path = tmp_path / ("d" + io.DEPTH_FORMATS[fmt])
        io.write_depth(depth, path, fmt)
        np.testing.assert_array_equal(io.read_depth(path), depth)
        assert [p.name for p in tmp_path.iterdir()] == [path.name]

    def test_sidecar_round_trip(self, tmp_path):
        K = np.array([[30.0, 0.0, 7.5], [0.0, 31.0, 5.5], [0.0, 0.0, 1.0]])
        io.write_sidecar(K, tmp_path / "d.json", pose=np.eye(4).tolist())
        np.testing.assert_array_equal(io.read_sidecar(tmp_path / "d.json"), K)
        assert json.loads((tmp_path / "d.json").read_text())["pose"] == np.eye(4).tolist()
