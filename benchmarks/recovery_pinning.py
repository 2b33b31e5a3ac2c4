"""The ``pinning`` section of ``python -m benchmarks.recovery``: where a shape's height
information lives in its AO image, and whether a larger radius adds it (docs/RECOVERY_PINNING.md).

Two tables.

* **Where the loss lives.** At the half-shape start, the soft loss against the true shape's
  soft image at each radius of :data:`RADII`, and the share of it on each region of
  :func:`regions`: the pixels where the shape is convex (as seen from the camera: the cap
  of a bump, the rim of a box), concave (its foot, the plane against a box's wall), flat
  inside the footprint (a box's plateau) and outside the footprint. A region whose share
  is near 0 carries no height information at that radius: there the image of the half
  shape already equals the truth's. A method that integrates over the hemisphere above the
  tangent plane sees nothing above a convex cap or a plateau, so its height can only be
  read from the concave foot and the plane around it.
* **A larger radius in the recovery.** :func:`~ssao_torch.inverse.recover_depth` from half
  the shape with the configurations of :data:`PINNING_CONFIGS`: the best multi-radius
  configuration of docs/RECOVERY_MULTI.md, the same with a radius of 2 added (the screen
  search radius bound ``max_radius_fraction`` raised so that radius 2 is not cut), with
  twice the iterations, and with a lighter prior (``smoothness`` 0.3 and 0.1): at weight 1
  the prior of a sharp box can outweigh the whole data term at the half start, so that the
  objective ranks a rounded box below the true one. Besides the errors each row gives the
  recovered height (the offset from the plane over the footprint, over the truth's), how far
  the fit dug a surface behind both the truth and the plane (a trench around the shape
  deepens its foot's occlusion as raising the shape would), and the objective of the result
  beside the truth's.

``hbao`` and ``bitmask`` cost minutes per recovery here; the committed report leaves them
out with ``--methods`` (their rows at smoothness 1 are in docs/RECOVERY_MULTI.md).

The screen search radius of ``"gtao"`` and ``"bitmask"`` is ``radius * fx / z`` pixels, at
most ``max_radius_fraction`` (default 0.5) of the larger image side
(:mod:`ssao_torch.methods.slices`): :func:`screen_radius` gives it for the set-up.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ssao_torch import ssao
from ssao_torch.camera import valid_mask
from ssao_torch.inverse.priors import laplacian

from .recovery_cases import Case
from .recovery_multi import FIT_COLUMNS, TRENCH_COLUMNS, TRENCH_TERMS, trench_row

__all__ = ["RADII", "REGIONS", "PINNING_CONFIGS", "BOUNDED", "regions", "loss_shares", "screen_radius", "pinning_md"]

#: (radius, max_radius_fraction or None for the method's default) of the loss-share table
RADII: tuple[tuple[float, float | None], ...] = ((0.25, None), (0.5, None), (1.0, None), (2.0, None), (2.0, 2.0))

#: the regions of :func:`regions`, in table order
REGIONS = ("convex", "concave", "flat inside", "outside")

_MULTI = {"prior": "huber", "scale": 2, "lr": 0.01}
#: (name, radii, recover_depth arguments, method settings, iteration multiplier, methods or
#: None for all): docs/RECOVERY_MULTI.md holds the first configuration as it is there; radius 2
#: at the default bound is left out (its screen radius is cut to about radius 1's)
PINNING_CONFIGS: tuple[tuple[str, tuple[float, ...], dict[str, Any], dict[str, Any], int, tuple[str, ...] | None],
                       ...] = (
    ("three radii, huber, scale 2", (0.25, 0.5, 1.0), _MULTI, {}, 1, None),
    ("+ radius 2, max_radius_fraction 2", (0.25, 0.5, 1.0, 2.0), _MULTI, {"max_radius_fraction": 2.0}, 1,
     ("gtao",)),
    ("three radii, huber, scale 2, 2x iterations", (0.25, 0.5, 1.0), _MULTI, {}, 2, ("gtao",)),
    ("three radii, huber, scale 2, smoothness 0.3", (0.25, 0.5, 1.0), {**_MULTI, "smoothness": 0.3}, {}, 1,
     ("gtao",)),
    ("three radii, huber, scale 2, smoothness 0.1", (0.25, 0.5, 1.0), {**_MULTI, "smoothness": 0.1}, {}, 1, None),
)

#: methods whose settings have ``max_radius_fraction`` (the slice methods)
BOUNDED = ("gtao", "bitmask")


def regions(case: Case) -> dict[str, Tensor]:
    """``(1, 1, H, W)`` bool masks of :data:`REGIONS`, from the 5-point Laplacian of the true
    depth: convex where it exceeds ``tol``, concave below ``-tol``, flat otherwise (split into
    inside and outside the footprint). ``tol`` is 1 % of the largest ``|Laplacian|``; the
    image's outermost pixels count as flat."""
    lap, _ = laplacian(case.true, valid_mask(case.true))  # (1, 1, H-2, W-2)
    lap = torch.nn.functional.pad(lap, (1, 1, 1, 1))  # (1, 1, H, W), 0 on the edge
    tol = 0.01 * float(lap.abs().max())
    convex, concave = lap > tol, lap < -tol
    flat = ~(convex | concave)
    return {"convex": convex, "concave": concave, "flat inside": flat & case.footprint,
            "outside": flat & ~case.footprint}


def loss_shares(case: Case, method: str, radius: float, **settings: Any) -> dict[str, float]:
    """The soft loss of ``case.half`` against the true soft image at ``radius``, and its shares.

    Returns:
        ``loss`` (the mean squared visibility error over the image) and one share in [0, 1]
        per region of :data:`REGIONS` (they sum to 1 where the loss is not 0).
    """
    with torch.no_grad():
        target = ssao(case.true, case.K, method=method, radius=radius, soft=True, **settings)
        half = ssao(case.half, case.K, method=method, radius=radius, soft=True, **settings)
    err = (half - target) ** 2  # (1, 1, H, W)
    total = float(err.sum())
    out = {"loss": total / err.numel()}
    for name, mask in regions(case).items():
        out[name] = float(err[mask].sum()) / total if total > 0 else 0.0
    return out


def screen_radius(case: Case, radius: float, max_radius_fraction: float = 0.5) -> float:
    """The slice methods' screen search radius in pixels on the case's plane (``search_scale`` 1)."""
    h, w = case.true.shape[-2:]
    z = float(case.plane.flatten()[0])
    return min(radius * float(case.K[0, 0]) / z, max_radius_fraction * max(h, w))


def pinning_md(shares: list, recoveries: list, section: Any) -> list[str]:
    """The section's markdown; ``section`` is :func:`benchmarks.recovery._section`."""
    out: list[str] = []
    if shares:
        out += section("Where the height information lives",
                       "At the half-shape start, the soft loss against the true shape's soft image at each "
                       "radius, and the share of it on each region (from the true depth's Laplacian: convex = "
                       "a bump's cap or a box's rim, concave = the foot or the plane against a wall, flat "
                       "inside = a box's plateau, outside = the plane beyond the footprint). A share near 0: "
                       "that region's image does not change between the half and the true height. "
                       "`max_radius_fraction` only exists for gtao and bitmask (their screen search radius "
                       "is radius * fx / z pixels, at most that fraction of the larger image side).",
                       ["method", "shape", "radius", "screen px", "loss at half", *REGIONS])
        for method, shape, radius, px, r in shares:
            out.append(f"| {method} | {shape} | {radius} | {px} | {r['loss']:.2e} | "
                       + " | ".join(f"{r[k]:.3f}" for k in REGIONS) + " |")
    if recoveries:
        out += section("A larger radius in the recovery",
                       "From half the shape, soft mode, `recover_depth` with the configuration named "
                       "(`prior='huber', scale=2, lr=0.01` throughout; the radii of each row). loss = the "
                       f"mean per-radius soft loss. {TRENCH_TERMS} objective = "
                       "data + smoothness * prior, of the result and of the true depth (whose data term is 0): "
                       "where the result's is the lower, the objective itself ranks it above the truth.",
                       ["method", "shape", "configuration", "iterations", *FIT_COLUMNS, *TRENCH_COLUMNS])
        out += [trench_row(tuple(row), r) for *row, r in recoveries]
    return out
