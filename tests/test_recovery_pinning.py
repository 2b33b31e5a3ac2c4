"""The pinning section of the recovery benchmark (benchmarks/recovery_pinning.py): its regions
partition the image as the shapes are built, and where the height information lives for a
normal-reading method on real cases (24 x 32)."""

from __future__ import annotations

import pytest
import torch

from benchmarks import recovery
from benchmarks.recovery_cases import make_case
from benchmarks.recovery_pinning import REGIONS, loss_shares, regions, screen_radius
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")


def test_regions_partition_the_image_by_curvature():
    bump, box = make_case("bump", 24, 32), make_case("box", 24, 32)
    for case in (bump, box):
        masks = regions(case)
        assert tuple(masks) == REGIONS
        assert bool((sum(m.long() for m in masks.values()) == 1).all()), "each pixel in exactly one region"
    b = regions(bump)
    assert bool(b["convex"][0, 0, 12, 16]) and bool(b["concave"][0, 0, 12, 16 + 6])  # the cap, the foot
    x = regions(box)
    assert bool(x["flat inside"][0, 0, 12, 16]) and bool(x["outside"][0, 0, 2, 2])  # the plateau, the plane
    assert not bool((x["convex"] & ~box.footprint).any()) and not bool((x["concave"] & box.footprint).any())


def test_a_box_plateau_carries_no_height_for_gtao_its_surroundings_do():
    # Above a flat plateau nothing rises over the tangent plane at any height, so the
    # plateau's image is the same at the half and the true height; the walls, seen from the
    # plane around the box, carry the height.
    case = make_case("box", 24, 32)
    r = loss_shares(case, "gtao", 0.5, quality="fast", denoise=0)
    assert r["loss"] > 1e-5
    assert sum(r[k] for k in REGIONS) == pytest.approx(1.0, abs=1e-6)
    assert r["flat inside"] + r["convex"] < 1e-3 and r["outside"] + r["concave"] > 0.999


def test_screen_radius_is_cut_at_the_bound():
    case = make_case("box", 48, 64)  # fx = 60, z = 2
    assert screen_radius(case, 0.5) == pytest.approx(15.0)
    assert screen_radius(case, 2.0) == pytest.approx(32.0)  # half of the larger side
    assert screen_radius(case, 2.0, 2.0) == pytest.approx(60.0)


def test_pinning_section_writes_its_own_report(tmp_path):
    out = tmp_path / "PIN.md"
    assert recovery.main(["--quick", "--methods", "auerbach", "--sections", "pinning", "--out", str(out)]) == 0
    text = out.read_text()
    assert "## Where the height information lives" in text and "## A larger radius in the recovery" in text
    assert "| auerbach | box | 0.5 | - |" in text
    assert "| auerbach | box | three radii, huber, scale 2, smoothness 0.1 | 3 |" in text
