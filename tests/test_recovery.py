"""The depth-recovery benchmark (benchmarks/recovery.py) runs, and the recovery it reports holds.

The small case: the Gaussian bump on a plane at z = 2 at 24 x 32 (fx = 30), from half its
height, the target being the true bump's soft-mode image. Only methods that reduce the
footprint depth error at least 2x there are asserted; docs/RECOVERY.md holds every method.
"""

from __future__ import annotations

import pytest
import torch

from benchmarks import recovery
from benchmarks.recovery_cases import SHAPES, footprint_error, make_case
from ssao_torch import ssao
from ssao_torch.inverse import recover_depth
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")


def test_quick_benchmark_writes_its_report(tmp_path):
    out = tmp_path / "RECOVERY.md"
    assert recovery.main(["--quick", "--methods", "crytek", "--sections", "recovery,optimiser",
                          "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# Depth recovery from an AO image")
    assert "python -m benchmarks.recovery --quick" in text
    assert "## Recovery" in text and "## Optimiser choices" in text
    assert "| crytek | bump | half | no |" in text and "| crytek | box | half | yes |" in text
    assert "Plan: 3 iterations per run for crytek" in text  # the recovery section's plan


def test_benchmark_rejects_unknown_methods_and_sections():
    with pytest.raises(SystemExit, match="--methods"):
        recovery.main(["--quick", "--methods", "nope"])
    with pytest.raises(SystemExit, match="--sections"):
        recovery.main(["--quick", "--sections", "nope"])


def test_cases_put_every_shape_on_the_plane():
    for shape in SHAPES:
        case = make_case(shape, 12, 16)
        assert bool(case.footprint.any()) and bool(((case.true[~case.footprint] - 2.0).abs() < 1e-3).all())
        assert footprint_error(case.half, case) == pytest.approx(0.5 * footprint_error(case.plane, case), rel=1e-5)


@pytest.mark.parametrize("size", [(12, 16), (48, 64)])
def test_cases_start_from_the_truth_in_the_known_border(size):
    # a known border is known truth: the step reaches the image's edge and the bump's tail
    # crosses the border, so a start that held half the shape there pinned it at a wrong height
    for shape in SHAPES:
        case = make_case(shape, *size)
        for name in ("half", "plane"):
            start = getattr(case, name)
            assert bool(torch.equal(start[~case.free], case.true[~case.free])), f"{shape}: {name} differs off free"
        assert bool(((case.plane - 2.0)[case.free] == 0).all()), f"{shape}: the plane start is the bare plane"


def test_crytek_recovers_the_bump_2x_on_a_coarse_grid():
    # The per-pixel random kernel's gradient is noisy from pixel to pixel; a coarse
    # parameterisation (scale 2) averages it out and the bump comes back.
    case = make_case("bump", 24, 32)
    settings = dict(samples=16, denoise=0)  # the unblurred kernel this was measured at
    target = ssao(case.true, case.K, method="crytek", radius=0.5, soft=True, **settings)
    out = recover_depth(target, case.half, case.K, method="crytek", radius=0.5, iterations=40, lr=0.005,
                        scale=2, free=case.free, **settings)
    before, after = footprint_error(case.half, case), footprint_error(out.depth, case)
    assert after * 2 <= before, f"footprint error {before:.4f} -> {after:.4f}"
    assert bool(torch.equal(out.depth[~case.free], case.half[~case.free])), "known pixels must not move"


def test_nullspace_descent_only_lowers_the_loss_and_reports_its_section(tmp_path):
    from benchmarks.recovery_nullspace import descend, near_truth_loss

    case = make_case("bump", 24, 32)
    target = ssao(case.true, case.K, method="sao", radius=0.5, soft=True)
    r = descend(case, case.half, target, method="sao", radius=0.5, iterations=6)
    assert r["loss1"] < r["loss0"] and 0.0 < r["change"] < 0.1
    assert r["err0"] == pytest.approx(footprint_error(case.half, case))
    assert near_truth_loss(case, target, method="sao", radius=0.5, fraction=1.0) == 0.0
    out = tmp_path / "NULL.md"
    assert recovery.main(["--quick", "--methods", "auerbach", "--sections", "nullspace", "--out", str(out)]) == 0
    text = out.read_text()
    assert "## Does the loss pin the height?" in text and "| auerbach | bump | 3 |" in text
    assert "Plan:" not in text  # the recovery section's plan belongs to that section alone
