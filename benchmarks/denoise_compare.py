"""Depth-aware denoise: our separable cross-bilateral blur against kornia's joint bilateral filter.

Both filter the noisy output of ``crytek`` and ``hemisphere`` at 8 samples on the built-in
scenes (from the harness, :func:`ssao_torch.evaluation.harness.evaluate`), guided by depth, and are
scored by PSNR (dB) against the ray-traced reference; then both are timed.

* ours: :func:`ssao_torch.denoise.depth_aware_blur` (two 1-D passes, relative depth
  weight ``exp(-(dz / (0.02 z))^2 / 2)``, spatial sigma ``radius / 2``, no background weight);
* kornia: :func:`kornia.filters.joint_bilateral_blur` over the full ``(2r + 1)^2`` window with
  the same spatial sigma, guided by ``log z`` so that its colour distance is the relative
  depth difference, ``sigma_color`` 0.02 (the same edge scale as ours) and 0.05.

Run: ``python benchmarks/denoise_compare.py``.
"""

from __future__ import annotations

import torch
from kornia.filters import joint_bilateral_blur
from torch.utils import benchmark

from ssao_torch.camera import fill_background
from ssao_torch.denoise import depth_aware_blur
from ssao_torch.evaluation.harness import RAY_TRACED, evaluate, psnr

RADII = (2, 4)  # pixels


def kornia_blur(vis: torch.Tensor, depth: torch.Tensor, radius: int, sigma: float) -> torch.Tensor:
    """kornia's joint bilateral filter guided by log depth (relative depth differences)."""
    return joint_bilateral_blur(vis, torch.log(depth), 2 * radius + 1, sigma, (radius / 2.0, radius / 2.0),
                                border_type="replicate")


def filters(radius: int):
    return {
        f"ours r={radius}": lambda v, d, m: depth_aware_blur(v, d, m, radius),
        f"kornia r={radius} s=0.02": lambda v, d, m: kornia_blur(v, d, radius, 0.02),
        f"kornia r={radius} s=0.05": lambda v, d, m: kornia_blur(v, d, radius, 0.05),
    }


def quality() -> None:
    methods = ("crytek", "hemisphere")
    results = evaluate(methods=methods, settings={m: {"samples": 8} for m in methods})
    names = ["raw"] + [name for r in RADII for name in filters(r)]
    print("PSNR (dB) against the ray-traced reference, 192 x 256, methods at samples=8; mean over scenes")
    for m in methods:
        totals = dict.fromkeys(names, 0.0)
        for scene in results.scenes:
            valid = torch.from_numpy(scene.valid).view(1, 1, *scene.valid.shape)
            depth = fill_background(torch.from_numpy(scene.depth).view_as(valid).float(), valid)
            vis = torch.from_numpy(scene.predictions[m]).view_as(depth)
            ref = torch.from_numpy(scene.references[RAY_TRACED]).view_as(depth)
            totals["raw"] += psnr(vis, ref, valid)
            for r in RADII:
                for name, fn in filters(r).items():
                    totals[name] += psnr(fn(vis, depth, valid).clamp(0, 1), ref, valid)
        n = len(results.scenes)
        print(f"  {m:10s} " + "  ".join(f"{k}: {v / n:.2f}" for k, v in totals.items()))


def speed() -> None:
    print(f"time per call (median), float32, {torch.get_num_threads()} CPU thread(s)")
    for h, w in ((192, 256), (480, 640)):
        depth = 1.0 + torch.rand(1, 1, h, w)
        vis, valid = torch.rand(1, 1, h, w), depth > 0
        for r in RADII:
            cells = []
            for name, fn in filters(r).items():
                if "0.05" in name:
                    continue  # same cost as s=0.02
                timer = benchmark.Timer("fn(vis, depth, valid)",
                                        globals={"fn": fn, "vis": vis, "depth": depth, "valid": valid})
                t = timer.blocked_autorange(min_run_time=1.0)
                cells.append(f"{name}: {t.median * 1e3:.1f} ms")
            print(f"  {h} x {w}  " + "  ".join(cells))


if __name__ == "__main__":
    torch.set_num_threads(1)
    quality()
    speed()
