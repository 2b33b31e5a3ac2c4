"""``ssao-torch run``: good and bad files, resume, shards, formats, interruption, refusals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import ssao_torch
from ssao_torch import cli
from ssao_torch.batch import io, manifest
from ssao_torch.batch import run as batch
from ssao_torch.camera import intrinsics_from_fov

H, W, FOV = 12, 16, 60.0
BAD = {  # name -> words the error must contain
    "corrupt.npy": "not a .npy file",
    "truncated.npy": "cannot read .npy file",
    "rank3.npy": "expected one 2-D depth map",
    "empty.npy": "is empty",
    "nan.npy": "has no finite value",
    "background.npy": "is all background",
    "zero_bytes.npz": "cannot read .npz file",
    "bad_sidecar.npy": "bad_sidecar.json: needs 'K' or all of 'fx', 'fy', 'cx', 'cy'",
}


def _depth(seed: int, h: int = H, w: int = W) -> np.ndarray:
    """(h, w) float32: a tilted floor with a box, some background."""
    rng = np.random.default_rng(seed)
    d = 2.0 + np.linspace(0, 1, h)[:, None] + 0.2 * rng.random((h, w))
    d[h // 3: h // 2, w // 3: w // 2] -= 0.5
    d[0, 0] = 0.0
    return d.astype(np.float32)


def _good_folder(folder: Path, n: int = 4, prefix: str = "good") -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        paths.append(folder / f"{prefix}{i}.npy")
        np.save(paths[-1], _depth(i))
    return paths


def _bad_files(folder: Path) -> None:
    """Every kind of bad file of BAD."""
    (folder / "corrupt.npy").write_bytes(b"this is not numpy data")
    np.save(folder / "truncated.npy", _depth(9))
    data = (folder / "truncated.npy").read_bytes()
    (folder / "truncated.npy").write_bytes(data[: len(data) - 40])
    np.save(folder / "rank3.npy", np.ones((2, H, W), np.float32))
    np.save(folder / "empty.npy", np.ones((0, W), np.float32))
    np.save(folder / "nan.npy", np.full((H, W), np.nan, np.float32))
    np.save(folder / "background.npy", np.where(np.eye(H, W) > 0, -1.0, 0.0).astype(np.float32))
    (folder / "zero_bytes.npz").write_bytes(b"")
    np.save(folder / "bad_sidecar.npy", _depth(5))
    (folder / "bad_sidecar.json").write_text('{"fx": 1}')


def _run(*argv, capsys=None):
    status = cli.main(["run", *map(str, argv), "--no-progress"])
    captured = capsys.readouterr() if capsys else None
    return status, captured


def _expected(path: Path, K=None, method="auerbach", radius=None) -> np.ndarray:
    depth = torch.from_numpy(io.read_depth(path))[None, None]
    K = intrinsics_from_fov(FOV, H, W) if K is None else torch.as_tensor(K, dtype=torch.float32)
    return ssao_torch.ssao(depth, K, method=method, radius=radius)[0, 0].numpy()


def _leftovers(folder: Path) -> list[str]:
    """Hidden files other than the manifest's, and temporaries."""
    return [p.name for p in folder.rglob("*") if p.name.endswith(io.TEMP_SUFFIX) or
            (p.name.startswith(".") and p.name != manifest.MANIFEST_DIR)]


def _names(folder: Path) -> list[str]:
    """The visible files of a folder (the manifest folder is hidden)."""
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


def test_good_and_bad_files(tmp_path, capsys):
    good = _good_folder(tmp_path / "in")
    _bad_files(tmp_path / "in")
    for p in good[1:]:
        (tmp_path / "in" / f"{p.stem}.json").write_text(json.dumps({"fx": 20, "fy": 20, "cx": 7.5, "cy": 5.5}))
    status, out = _run(tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, "--format", "npy",
                       capsys=capsys)
    assert status == 1
    assert _names(tmp_path / "out") == [f"good{i}.npy" for i in range(4)]
    for i, p in enumerate(good):
        K = None if i == 0 else [[20, 0, 7.5], [0, 20, 5.5], [0, 0, 1]]  # fov, then sidecars
        np.testing.assert_allclose(np.load(tmp_path / "out" / p.name), _expected(p, K), atol=1e-6)
    for name, words in BAD.items():
        line = next((x for x in out.err.splitlines() if x.startswith(str(tmp_path / "in" / name))), "")
        assert words in line, (name, out.err)
    assert "4 done, 0 skipped (up to date), 0 refused, 8 failed, of 12 inputs" in out.out
    assert _leftovers(tmp_path) == []


def test_no_intrinsics_fails_the_file(tmp_path, capsys):
    (path,) = _good_folder(tmp_path / "in", 1)
    status, out = _run(path, "--out", tmp_path / "out", capsys=capsys)
    assert status == 1 and f"{path}: has no intrinsics: no sidecar good0.json and none of --fov, --fx" in out.err
    assert _names(tmp_path / "out") == []


def test_rerun_skips_done_work_and_overwrite_recomputes(tmp_path, capsys):
    _good_folder(tmp_path / "in", 3)
    args = (tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV)
    assert _run(*args, capsys=capsys)[0] == 0
    def stamps():  # a rename into place makes a new inode
        return {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (tmp_path / "out").glob("*.png")}

    first = stamps()
    status, out = _run(*args, capsys=capsys)
    assert status == 0 and "0 done, 3 skipped" in out.out
    assert stamps() == first
    status, out = _run(*args, "--overwrite", capsys=capsys)
    assert status == 0 and "3 done, 0 skipped" in out.out
    assert all(stamps()[p][0] != first[p][0] for p in first)


def test_shards_are_disjoint_and_cover_everything(tmp_path, capsys):
    _good_folder(tmp_path / "in", 7)
    done = []
    for i in range(3):
        out = tmp_path / f"out{i}"
        assert _run(tmp_path / "in", "--out", out, "--fov", FOV, "--shard", f"{i}/3", capsys=capsys)[0] == 0
        done.append(set(_names(out)))
    assert sum(len(d) for d in done) == 7 and set().union(*done) == {f"good{i}.png" for i in range(7)}
    assert batch.shard(list(range(10)), 2, 4) == [2, 6]
    with pytest.raises(ValueError, match="0 <= I < N, got '3/3'"):
        batch.parse_shard("3/3")


@pytest.mark.parametrize("fmt, tolerance", [("png", 0.5 / 255), ("png16", 0.5 / 65535), ("tiff", 1e-7),
                                            ("npy", 1e-7)])
def test_each_output_format(tmp_path, capsys, fmt, tolerance):
    (path,) = _good_folder(tmp_path / "in", 1)
    assert _run(path, "--out", tmp_path / "out", "--fov", FOV, "--format", fmt, capsys=capsys)[0] == 0
    (out,) = (tmp_path / "out").glob("good0*")
    assert out.name == "good0" + io.OUTPUT_FORMATS[fmt]
    np.testing.assert_allclose(io.read_visibility(out), _expected(path), atol=tolerance + 1e-6, rtol=0)


def test_each_input_format_gives_the_same_visibility(tmp_path, capsys):
    import tifffile
    from PIL import Image

    d = np.round(_depth(0) * 1000) / 1000  # exactly representable in millimetres
    folder = tmp_path / "in"
    folder.mkdir()
    np.save(folder / "a.npy", d)
    np.savez(folder / "b.npz", depth=d, other=d)
    Image.fromarray(np.round(d * 1000).astype(np.uint16)).save(folder / "c.png")
    tifffile.imwrite(folder / "d.tiff", d)
    import OpenEXR

    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Z": d}) as f:
        f.write(str(folder / "e.exr"))
    status, _ = _run(folder, "--out", tmp_path / "out", "--fov", FOV, "--format", "npy", capsys=capsys)
    assert status == 1  # the PNG needs --depth-scale, which would scale the others too
    assert _names(tmp_path / "out") == ["a.npy", "b.npy", "d.npy", "e.npy"]
    assert _run(folder / "c.png", "--out", tmp_path / "out", "--fov", FOV, "--format", "npy",
                "--depth-scale", 0.001, capsys=capsys)[0] == 0
    reference = np.load(tmp_path / "out" / "a.npy")
    for name in "bcde":
        np.testing.assert_allclose(np.load(tmp_path / "out" / f"{name}.npy"), reference, atol=2e-5)


def test_batches_match_single_maps_and_mixed_sizes(tmp_path, capsys):
    folder = tmp_path / "in"
    _good_folder(folder, 5)
    np.save(folder / "wide.npy", _depth(7, 8, 24))
    common = ("--fov", FOV, "--format", "npy", "--method", "hemisphere", "--radius", 0.5)
    assert _run(folder, "--out", tmp_path / "one", "--batch-size", 1, "--workers", 0, *common, capsys=capsys)[0] == 0
    assert _run(folder, "--out", tmp_path / "many", "--batch-size", 3, "--workers", 2, *common, capsys=capsys)[0] == 0
    for p in (tmp_path / "one").glob("*.npy"):
        np.testing.assert_allclose(np.load(tmp_path / "many" / p.name), np.load(p), atol=1e-6)


def test_depth_buffer_and_settings(tmp_path, capsys):
    (path,) = _good_folder(tmp_path / "in", 1)
    z = io.read_depth(path)
    near = 0.5
    buffer = np.where(z > 0, 1.0 - near / np.where(z > 0, z, 1.0), 1.0)  # infinite far plane, 1 = clear
    np.save(tmp_path / "in" / "buf.npy", (1.0 - buffer).astype(np.float32))  # reversed-Z
    common = ("--out", tmp_path / "out", "--fov", FOV, "--format", "npy", "--set", "angles=even",
              "--set", "strength=2")
    assert _run(path, *common, capsys=capsys)[0] == 0
    assert _run(tmp_path / "in" / "buf.npy", *common, "--depth-kind", "buffer", "--near", near, "--reversed-z",
                capsys=capsys)[0] == 0
    depth = torch.from_numpy(z)[None, None]
    expected = ssao_torch.ssao(depth, intrinsics_from_fov(FOV, H, W), method="auerbach", radius=None,
                               angles="even", strength=2.0)[0, 0].numpy()
    np.testing.assert_allclose(np.load(tmp_path / "out" / "good0.npy"), expected, atol=1e-6)
    np.testing.assert_allclose(np.load(tmp_path / "out" / "buf.npy"), expected, atol=1e-4)


@pytest.mark.parametrize("argv, words", [
    (["--method", "nope"], "method must be one of"),
    (["--set", "nonsense=1"], "unknown setting(s) ['nonsense']"),
    (["--method", "hbao"], "method 'hbao' needs a radius"),
    (["--depth-kind", "buffer"], "needs near"),
    (["--shard", "1/0"], "shard must be I/N"),
    (["--cx", "3"], "['cx'] given without fx"),
])
def test_bad_options_are_usage_errors(tmp_path, capsys, argv, words):
    _good_folder(tmp_path / "in", 1)
    status, out = _run(tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, *argv, capsys=capsys)
    assert status == 2 and words in out.err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_missing_input_is_a_usage_error(tmp_path, capsys):
    status, out = _run(tmp_path / "nothing*.npy", "--out", tmp_path / "out", capsys=capsys)
    assert status == 2 and "matches no depth-map file" in out.err


def test_an_input_is_never_overwritten(tmp_path, capsys):
    (path,) = _good_folder(tmp_path, 1)
    before = path.read_bytes()
    status, out = _run(tmp_path, "--out", tmp_path, "--fov", FOV, "--format", "npy", capsys=capsys)
    assert status == 2 and f"would overwrite input {path}" in out.err
    assert path.read_bytes() == before and sorted(tmp_path.iterdir()) == [path]


def test_same_stem_inputs_fail_the_later_one(tmp_path, capsys):
    _good_folder(tmp_path / "a", 1)
    _good_folder(tmp_path / "b", 1)
    status, out = _run(tmp_path / "a", tmp_path / "b", "--out", tmp_path / "out", "--fov", FOV, capsys=capsys)
    assert status == 1 and f"{tmp_path / 'b' / 'good0.npy'}: its output" in out.err
    assert _names(tmp_path / "out") == ["good0.png"]


def test_read_only_output_folder(tmp_path, capsys, monkeypatch):
    _good_folder(tmp_path / "in", 1)
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    if os.geteuid() == 0:  # root ignores permission bits: make file creation fail as it would for a user
        import tempfile

        def refuse(*args, dir=None, **kwargs):
            raise PermissionError(13, "Permission denied", str(dir))

        monkeypatch.setattr(tempfile, "mkstemp", refuse)
    try:
        status, captured = _run(tmp_path / "in", "--out", out, "--fov", FOV, capsys=capsys)
    finally:
        out.chmod(0o755)
    assert status == 2
    assert f"--out: cannot write to folder {out} (PermissionError: Permission denied)" in captured.err
    assert list(out.iterdir()) == []


def test_simulated_ctrl_c_leaves_complete_outputs_and_resumes(tmp_path, capsys, monkeypatch):
    _good_folder(tmp_path / "in", 6)
    args = (tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, "--format", "tiff", "--batch-size", 1)
    real = io._ENCODERS["tiff"]
    calls = []

    def interrupted_on_the_third(vis, f):
        calls.append(1)
        if len(calls) == 3:
            f.write(b"II*\x00 half a tiff")
            raise KeyboardInterrupt
        real(vis, f)

    monkeypatch.setitem(io._ENCODERS, "tiff", interrupted_on_the_third)
    status, out = _run(*args, capsys=capsys)
    assert status == 130 and "interrupted" in out.out
    assert _names(tmp_path / "out") == ["good0.tiff", "good1.tiff"]
    assert _leftovers(tmp_path) == []
    monkeypatch.setitem(io._ENCODERS, "tiff", real)
    status, out = _run(*args, capsys=capsys)
    assert status == 0 and "4 done, 2 skipped" in out.out
    for p in sorted((tmp_path / "in").iterdir()):
        np.testing.assert_allclose(io.read_visibility(tmp_path / "out" / f"{p.stem}.tiff"), _expected(p),
                                   atol=1e-6)


@pytest.mark.parametrize("when", ["before", "after"])
def test_stop_at_an_outputs_rename_resumes_without_refusal(tmp_path, capsys, monkeypatch, when):
    """A stop just before or just after an output is renamed into place (its record is
    already written) leaves nothing a resumed run refuses: before, the name lacks the
    recorded file and is recomputed; after, output and record match and it is skipped."""
    _good_folder(tmp_path / "in", 3)
    args = (tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, "--format", "npy", "--batch-size", 1)
    real = os.replace

    def stopped_at_the_second_output(src, dst):
        if Path(dst).name == "good1.npy":
            if when == "after":
                real(src, dst)
            raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(os, "replace", stopped_at_the_second_output)
    status, out = _run(*args, capsys=capsys)
    assert status == 130 and "interrupted" in out.out
    assert (tmp_path / "out" / "good1.npy").exists() == (when == "after")
    monkeypatch.setattr(os, "replace", real)
    status, out = _run(*args, capsys=capsys)
    assert status == 0, out
    assert ("2 done, 1 skipped (up to date), 0 refused" if when == "before"
            else "1 done, 2 skipped (up to date), 0 refused") in out.out
    for p in sorted((tmp_path / "in").iterdir()):
        np.testing.assert_allclose(io.read_visibility(tmp_path / "out" / f"{p.stem}.npy"), _expected(p), atol=1e-6)


def test_sigterm_stops_like_ctrl_c_with_status_143(tmp_path, capsys, monkeypatch):
    _good_folder(tmp_path / "in", 3)
    real = io._ENCODERS["npy"]
    calls = []

    def terminated_on_the_second(vis, f):
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # what a scheduler sends; the handler raises here
        real(vis, f)

    monkeypatch.setitem(io._ENCODERS, "npy", terminated_on_the_second)
    before = signal.getsignal(signal.SIGTERM)
    status, out = _run(tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, "--format", "npy",
                       "--batch-size", 1, capsys=capsys)
    assert status == 143 and "interrupted: 1 done" in out.out
    assert _names(tmp_path / "out") == ["good0.npy"] and _leftovers(tmp_path) == []
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is put back


def test_stale_temp_files_of_a_killed_run_are_removed(tmp_path, capsys):
    _good_folder(tmp_path / "in", 1)
    (tmp_path / "out").mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    stale = tmp_path / "out" / f"{io.TEMP_PREFIX}{io._host()}.{dead.pid}.abc{io.TEMP_SUFFIX}"
    live = tmp_path / "out" / f"{io.TEMP_PREFIX}{io._host()}.{os.getppid()}.abc{io.TEMP_SUFFIX}"
    other_host = tmp_path / "out" / f"{io.TEMP_PREFIX}elsewhere.{dead.pid}.abc{io.TEMP_SUFFIX}"
    for p in (stale, live, other_host):
        p.write_bytes(b"half")
    assert _run(tmp_path / "in", "--out", tmp_path / "out", "--fov", FOV, capsys=capsys)[0] == 0
    assert _names(tmp_path / "out") == ["good0.png"]
    assert not stale.exists() and live.exists() and other_host.exists()


def test_real_sigint_then_resume(tmp_path):
    """A real ssao-torch process, stopped by SIGINT while blocked reading one file, resumed.

    The child's reader of ``.npy`` files sleeps on the file ``block.npy``, so the stop comes
    at a known point (a FIFO, which would block an open, is refused as a non-regular file).

    The child gets SIGINT's default action back before it starts: a shell starts a
    background job (``make test &``) with SIGINT ignored, children inherit that, and Python
    then installs no KeyboardInterrupt handler, so the run would never see the signal.
    """
    _good_folder(tmp_path / "a", 3)  # sorted before the pipe: done before the stop
    pipe = tmp_path / "m" / "block.npy"
    pipe.parent.mkdir()
    np.save(pipe, _depth(9))
    _good_folder(tmp_path / "z", 2, "late")  # sorted after the pipe: not started
    child = ("import sys, time\n"
             "from ssao_torch.batch import io\n"
             "real = io._READERS['.npy']\n"
             "def blocking(path, **kw):\n"
             "    if path.name == 'block.npy':\n"
             "        time.sleep(600)\n"
             "    return real(path, **kw)\n"
             "io._READERS['.npy'] = blocking\n"
             "from ssao_torch.cli import main\n"
             "sys.exit(main())\n")
    exe = Path(sys.executable).with_name("ssao-torch")
    common = ["--out", str(tmp_path / "out"), "--fov", str(FOV), "--workers", "0", "--batch-size", "1",
              "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-c", child, "run", str(tmp_path / "a"), str(pipe), str(tmp_path / "z"),
                             *common],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        # wait for the three outputs and their records: the child is then blocked on the pipe
        out = tmp_path / "out"
        while ((len(list(out.glob("good*.png"))) < 3 or len(list((out / ".ssao-manifest").glob("good*.png.json"))) < 3)
               and time.monotonic() < deadline):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        assert len(list((tmp_path / "out").glob("good*.png"))) == 3, "the first three outputs never came"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, (stdout, stderr)
    assert "interrupted: 3 done" in stdout and "3 not done" in stdout
    assert _names(tmp_path / "out") == [f"good{i}.png" for i in range(3)]
    resumed = subprocess.run([str(exe), "run", str(tmp_path / "a"), str(tmp_path / "z"), *common],
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert "2 done, 3 skipped" in resumed.stdout
    assert len(_names(tmp_path / "out")) == 5 and _leftovers(tmp_path) == []


@pytest.mark.parametrize("method", ["gtao", "bitmask"])
def test_compile_runs_the_fused_path_and_is_recorded(tmp_path, capsys, monkeypatch, method):
    (path,) = _good_folder(tmp_path / "in", 1)
    args = (path, "--fov", FOV, "--method", method, "--radius", 0.5, "--format", "npy")
    assert _run(*args, "--out", tmp_path / "plain", capsys=capsys)[0] == 0
    seen = []
    module = __import__(f"ssao_torch.methods.{method}", fromlist=["native_visibility"])
    real = module.native_visibility
    monkeypatch.setattr(module, "native_visibility", lambda *a: seen.append(True) or real(*a))
    assert _run(*args, "--out", tmp_path / "fused", "--compile", capsys=capsys)[0] == 0
    assert seen  # the native kernel made the image
    plain, fused = (np.load(tmp_path / folder / "good0.npy") for folder in ("plain", "fused"))
    assert np.abs(plain - fused).max() < 0.05 and np.mean(np.abs(plain - fused) > 1e-4) < 0.01
    assert "compile" not in manifest.read_record(tmp_path / "plain" / "good0.npy")["job"]  # old records still match
    assert manifest.read_record(tmp_path / "fused" / "good0.npy")["job"]["compile"] is True
    status, out = _run(*args, "--out", tmp_path / "plain", "--compile", capsys=capsys)
    assert status == 0 and "1 done, 0 skipped" in out.out  # another option: recomputed


def test_compile_must_be_a_bool():
    from ssao_torch.batch.plan import Job

    with pytest.raises(TypeError, match="compile must be a bool"):
        Job(method="gtao", radius=0.5, compile="yes")
