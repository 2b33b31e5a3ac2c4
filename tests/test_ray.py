"""The run on a local Ray instance (ssao_torch.batch.distributed): same outputs as the local loop."""

from __future__ import annotations

import numpy as np
import pytest
import ray

from ssao_torch import cli
from ssao_torch.batch import manifest
from ssao_torch.batch.run import Job, collect_inputs, plan_tasks, run_tasks
from ssao_torch.batch.distributed import SSAOPredictor


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _folder(folder):
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i, (h, w) in enumerate([(12, 16), (12, 16), (12, 16), (8, 20)]):  # two sizes
        d = 2.0 + np.linspace(0, 1, h)[:, None] + 0.3 * rng.random((h, w))
        np.save(folder / f"view{i}.npy", d.astype(np.float32))
    (folder / "broken.npy").write_bytes(b"\x93NUMPY truncated")
    np.save(folder / "nan.npy", np.full((4, 4), np.nan, np.float32))


@pytest.mark.slow
def test_ray_matches_local_and_resumes(local_ray, tmp_path, capsys):
    _folder(tmp_path / "in")
    job = Job(method="auerbach", radius=0.5, fov=60.0, fmt="npy")
    local = run_tasks(plan_tasks(collect_inputs([tmp_path / "in"]), tmp_path / "local", job.fmt), job, progress=False)
    argv = ["run", str(tmp_path / "in"), "--out", str(tmp_path / "ray"), "--fov", "60", "--radius", "0.5",
            "--format", "npy", "--batch-size", "3", "--no-progress", "--ray"]
    status = cli.main(argv)
    out = capsys.readouterr()
    assert status == 1 and "4 done, 0 skipped (up to date), 0 refused, 2 failed, of 6 inputs" in out.out
    assert f"{tmp_path / 'in' / 'broken.npy'}: cannot read .npy file" in out.err
    assert f"{tmp_path / 'in' / 'nan.npy'}: has no finite value" in out.err
    assert len(local.done) == 4
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == sorted(p.name for p in (tmp_path / "local").iterdir())
    for p in (tmp_path / "local").glob("*.npy"):
        np.testing.assert_array_equal(np.load(tmp_path / "ray" / p.name), np.load(p))
    argv[1] = str(tmp_path / "in" / "view*.npy")
    assert cli.main(argv) == 0 and "0 done, 4 skipped" in capsys.readouterr().out


def test_predictor_is_a_map_batches_callable(tmp_path):
    """The callable class by itself, as Ray calls it: numpy columns in, status columns out."""
    _folder(tmp_path / "in")
    job = Job(method="auerbach", fov=60.0, fmt="npy")
    tasks = plan_tasks(collect_inputs([tmp_path / "in"]), tmp_path / "out", job.fmt)
    (tmp_path / "out").mkdir()
    predictor = SSAOPredictor(job)
    result = predictor({"input": np.array([str(t.input) for t in tasks]),
                        "output": np.array([str(t.output) for t in tasks])})
    reasons = dict(zip(result["input"], result["reason"]))
    assert [k for k, v in reasons.items() if v] == [str(tmp_path / "in" / n) for n in ("broken.npy", "nan.npy")]
    assert sorted(p.name for p in (tmp_path / "out").glob("*.npy")) == [f"view{i}.npy" for i in range(4)]
    assert sorted(p.name for p in (tmp_path / "out" / manifest.MANIFEST_DIR).glob("*.json")) == [
        f"view{i}.npy.json" for i in range(4)]


def test_ray_refuses_a_file_it_did_not_write(local_ray, tmp_path, capsys):
    _folder(tmp_path / "in")
    (tmp_path / "ray").mkdir()
    np.save(tmp_path / "ray" / "view0.npy", np.full((3, 3), 7.0, np.float32))  # not this tool's
    before = (tmp_path / "ray" / "view0.npy").read_bytes()
    status = cli.main(["run", str(tmp_path / "in" / "view*.npy"), "--out", str(tmp_path / "ray"), "--fov", "60",
                       "--format", "npy", "--no-progress", "--overwrite", "--ray"])
    out = capsys.readouterr()
    assert status == 1 and "3 done, 0 skipped (up to date), 1 refused, 0 failed" in out.out
    assert (tmp_path / "ray" / "view0.npy").read_bytes() == before
