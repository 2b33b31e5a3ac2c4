"""recover_depth with the target at several radii and the edge-preserving prior
(ssao_torch.inverse.targets, ssao_torch.inverse.priors); the benchmark's multi section."""

from __future__ import annotations

import pytest
import torch

from benchmarks import recovery
from benchmarks.recovery_cases import footprint_error, make_case
from ssao_torch import ssao
from ssao_torch.inverse import huber_energy, recover_depth, smoothness_energy
from ssao_torch.inverse.targets import paired_targets
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

RADII = (0.25, 0.5, 1.0)


def _targets(case, method, radii=RADII):
    return [ssao(case.true, case.K, method=method, radius=r, soft=True) for r in radii]


def test_paired_targets_accepts_a_stack_or_a_list_and_names_bad_arguments():
    shape = (2, 1, 6, 8)
    radii, targets = paired_targets(torch.rand(2, 3, 6, 8), RADII, shape)
    assert radii == list(RADII) and [tuple(t.shape) for t in targets] == [shape] * 3
    radii, targets = paired_targets([torch.rand(shape)] * 2, [0.5, 1.0], shape)
    assert len(radii) == len(targets) == 2
    radii, targets = paired_targets(torch.rand(shape), 0.5, shape)
    assert radii == [0.5] and len(targets) == 1
    with pytest.raises(ValueError, match=r"target must have shape \(B, 3, H, W\).*got \(2, 2, 6, 8\)"):
        paired_targets(torch.rand(2, 2, 6, 8), RADII, shape)
    with pytest.raises(ValueError, match="one image per radius: 3 radius value.*got 2 image"):
        paired_targets([torch.rand(shape)] * 2, RADII, shape)
    with pytest.raises(ValueError, match=r"target image 1 \(radius 1.0\) must have init_depth's shape"):
        paired_targets([torch.rand(shape), torch.rand(2, 1, 6, 7)], (0.5, 1.0), shape)
    for bad in ((), (0.5, 0.0), (0.5, -1.0), (True,), ("0.5",)):
        with pytest.raises(ValueError, match="radius as a sequence must hold >= 1 positive floats"):
            paired_targets(torch.rand(shape), bad, shape)
    with pytest.raises(TypeError, match="target as a list must hold tensors"):
        paired_targets([torch.rand(shape), 1.0], (0.5, 1.0), shape)
    with pytest.raises(TypeError, match="target must be a tensor or a list"):
        paired_targets("image", 0.5, shape)


def test_one_radius_as_a_tuple_is_the_scalar_radius():
    case = make_case("bump", 12, 16)
    target = _targets(case, "crytek", (0.5,))[0]
    a = recover_depth(target, case.half, case.K, method="crytek", radius=0.5, iterations=3, free=case.free)
    b = recover_depth([target], case.half, case.K, method="crytek", radius=(0.5,), iterations=3, free=case.free)
    assert torch.equal(a.depth, b.depth) and torch.equal(a.losses, b.losses)


def test_several_radii_sum_their_losses_and_the_truth_costs_nothing():
    case = make_case("bump", 12, 16)
    targets = _targets(case, "crytek")
    at_truth = recover_depth(torch.cat(targets, dim=1), case.true, case.K, method="crytek", radius=RADII,
                             iterations=1, smoothness=0.0, free=case.free)
    # the targets (no gradient) are blurred by the native kernel, the recovery's forward by the
    # tensor code: equal to float rounding, so the truth's loss is rounding's (about 1e-14)
    assert float(at_truth.data_losses[0]) < 1e-12
    half = recover_depth(targets, case.half, case.K, method="crytek", radius=RADII, iterations=1,
                         smoothness=0.0, free=case.free)
    each = [float(recover_depth(t, case.half, case.K, method="crytek", radius=r, iterations=1, smoothness=0.0,
                                free=case.free).data_losses[0]) for r, t in zip(RADII, targets)]
    assert float(half.data_losses[0]) == pytest.approx(sum(each) / 3, rel=1e-5)


def test_recover_depth_rejects_a_bad_prior_and_a_mismatched_target():
    case = make_case("bump", 12, 16)
    target = _targets(case, "crytek", (0.5,))[0]
    with pytest.raises(ValueError, match=r"prior must be one of \('thin_plate', 'huber'\), got 'tv'"):
        recover_depth(target, case.half, case.K, method="crytek", radius=0.5, prior="tv")
    with pytest.raises(ValueError, match=r"target must have shape \(B, 2, H, W\)"):
        recover_depth(target, case.half, case.K, method="crytek", radius=(0.5, 1.0))
    with pytest.raises(ValueError, match=r"init_depth must have shape \(B, 1, H, W\)"):
        recover_depth(target, case.half[0], case.K, method="crytek", radius=0.5)


def test_huber_prior_is_the_thin_plate_on_gentle_shapes_and_cheaper_on_edges():
    bump, box = make_case("bump", 24, 32), make_case("box", 24, 32)
    valid = torch.ones_like(bump.true, dtype=torch.bool)
    gentle = bump.plane + 0.02 * (bump.true - bump.plane)  # every |Laplacian| below the threshold
    assert float(huber_energy(gentle, valid, 0.05)) == pytest.approx(float(smoothness_energy(gentle, valid)))
    # The box's edges: linear beyond delta, so raising the box costs less than under the thin plate.
    thin = float(smoothness_energy(box.true, valid)) / float(smoothness_energy(box.half, valid))
    huber = float(huber_energy(box.true, valid, 0.05)) / float(huber_energy(box.half, valid, 0.05))
    assert thin == pytest.approx(4.0, rel=1e-3) and huber < 2.5


# (method, image size, scale, iterations): the settings each was measured at
_RECOVERS = (("crytek", (48, 64), 2, 30), ("auerbach", (24, 32), 4, 40))


@pytest.mark.parametrize("method, size, scale, iterations", _RECOVERS)
def test_three_radii_with_the_huber_prior_recover_the_bump_2x(method, size, scale, iterations):
    # One radius at the defaults does not (docs/RECOVERY.md); the volume methods do with
    # the target at three radii, the Huber prior and a coarser unknown. The methods that
    # read normals do not (docs/RECOVERY_MULTI.md), so they are not asserted here.
    case = make_case("bump", *size)
    out = recover_depth(_targets(case, method), case.half, case.K, method=method, radius=RADII,
                        iterations=iterations, prior="huber", scale=scale, lr=0.01, free=case.free)
    before, after = footprint_error(case.half, case), footprint_error(out.depth, case)
    assert after * 2 <= before, f"{method}: footprint error {before:.4f} -> {after:.4f}"
    assert bool(torch.equal(out.depth[~case.free], case.half[~case.free])), "known pixels must not move"


def test_multi_section_writes_its_own_report(tmp_path):
    out = tmp_path / "MULTI.md"
    assert recovery.main(["--quick", "--methods", "crytek", "--sections", "multi", "--out", str(out)]) == 0
    text = out.read_text()
    assert "python -m benchmarks.recovery --quick --methods crytek --sections multi" in text
    assert "## Targets at several radii, an edge-preserving prior" in text
    assert "| crytek | box | three radii, huber, scale 2 | 3 |" in text and "saturated" in text
