"""Check the seed kernel's three claims (M. Auerbach, 2008) against Crytek SSAO (Mittring 2007).

The original text claims that depth-ratio SSAO is

1. about 65 % faster than Crytek's SSAO even with twice the samples: timed here against
   ``crytek`` with half its 16 taps (``samples=8``), the method function alone on a
   prepared frame and the whole ``ssao()`` call, median and minimum over rounds that
   interleave the configurations (``torch.utils.benchmark`` timers), so that load from
   other processes on a shared machine hits all of them alike;
2. "equivalent" in quality: PSNR of both against the ray-traced reference on the built-in
   scenes (the harness, :func:`ssao_torch.evaluation.harness.evaluate`), and of one against the other;
3. free of occlusion on surfaces seen at grazing angles: the mean occlusion ``1 - V`` and
   the share of pixels with ``1 - V > 0.05`` on a single plane seen at decreasing angles
   between the view axis and the surface (a plane's true visibility is 1 everywhere),
   over the image without a 10 % border (at the border every method reads clamped edge
   texels, which is a screen-edge effect, not the grazing one); and, where there *is*
   occlusion at a grazing angle, the mean occlusion on the built-in ``grazing`` scene (a
   tunnel with ridges seen at a shallow angle) against the ray-traced one, with its PSNR
   in the table of 2.

Run: ``python benchmarks/seed_claims.py`` (a few minutes the first time, while the harness
computes and caches its references; ``--quick`` for a small smoke run).
"""

from __future__ import annotations

import argparse
import math
import statistics

import torch
from torch.utils import benchmark

from ssao_torch import ssao
from ssao_torch.api import prepare
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.evaluation.harness import evaluate, psnr

RADIUS = 0.5  # scene units, the built-in scenes' radius
PLANE_DISTANCE = 3.0  # scene units along the view axis to the plane's centre point


def plane_depth(angle_degrees: float, height: int, width: int, K: torch.Tensor) -> torch.Tensor:
    """``(1, 1, H, W)`` linear depth of a plane through ``(0, 0, PLANE_DISTANCE)`` seen at
    ``angle_degrees`` between the view axis and the surface (90 = facing the camera);
    the plane tilts about the x axis, its far side at the top. 0 where the ray misses it."""
    a = math.radians(angle_degrees)
    n = torch.tensor([0.0, math.cos(a), -math.sin(a)], dtype=torch.float64)  # unit plane normal
    c = float(n[2]) * PLANE_DISTANCE  # n . X = c
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    rays = torch.linalg.solve(K.double(), torch.stack((u, v, torch.ones_like(u))).reshape(3, -1))  # (3, H*W)
    denom = n @ rays
    z = torch.where(denom.abs() > 1e-12, c / denom, torch.zeros_like(denom))
    z = torch.where(z > 0, z, torch.zeros_like(z))  # rays parallel to or away from the plane: background
    return z.view(1, 1, height, width).float()


def speed(height: int, width: int, rounds: int) -> None:
    K = intrinsics_from_fov(60.0, height, width)
    depth = plane_depth(30.0, height, width, K) + 0.05 * torch.rand(1, 1, height, width)
    configs = (("auerbach (16 taps)", "auerbach", {}), ("crytek samples=8", "crytek", {"samples": 8}),
               ("crytek samples=16", "crytek", {"samples": 16}))
    timers = {}
    for label, method, settings in configs:
        call = prepare(depth, K, method=method, radius=RADIUS, **settings)
        timers[label] = (
            benchmark.Timer(stmt="fn(frame, radius, settings, ops)",
                            globals={"fn": call.method.visibility, "frame": call.frame, "radius": call.radius,
                                     "settings": call.settings, "ops": call.ops}),
            benchmark.Timer(stmt="ssao(depth, K, method=method, radius=radius, **settings)",
                            globals={"ssao": ssao, "depth": depth, "K": K, "method": method, "radius": RADIUS,
                                     "settings": settings}))
    # rounds interleave the configurations, so that load from other processes hits all alike
    times = {label: ([], []) for label in timers}
    for _ in range(rounds):
        for label, (alone, whole) in timers.items():
            times[label][0].append(alone.timeit(1).mean * 1e3)
            times[label][1].append(whole.timeit(1).mean * 1e3)
    print(f"\n1. speed, {height} x {width}, float32, {torch.get_num_threads()} CPU thread(s), "
          f"{rounds} interleaved rounds: median (min) ms")
    med = {}
    for label, (alone, whole) in times.items():
        med[label] = (statistics.median(alone), statistics.median(whole))
        print(f"   {label:20s} method alone {med[label][0]:8.1f} ({min(alone):7.1f})   "
              f"whole ssao() {med[label][1]:8.1f} ({min(whole):7.1f})")
    a, c = med["auerbach (16 taps)"], med["crytek samples=8"]
    print(f"   crytek(8) / auerbach time (medians): method alone {c[0] / a[0]:.2f}x, whole call {c[1] / a[1]:.2f}x "
          "(the claim '65 % faster' would be 1.65x)")


def quality(height: int, width: int, rays: int, height_field_rays: int):
    print(f"\n2. quality: PSNR (dB) against the ray-traced reference, {height} x {width}, {rays} rays")
    kw = dict(height=height, width=width, rays=rays, height_field_rays=height_field_rays)
    base = evaluate(methods=("auerbach", "crytek", "hemisphere"), **kw)
    eight = evaluate(methods=("crytek",), settings={"crytek": {"samples": 8}}, **kw)
    print(f"   {'scene':12s} {'auerbach':>9s} {'crytek16':>9s} {'crytek8':>9s} {'all-vis':>9s} {'aue-vs-cry8':>12s}")
    for s, e in zip(base.scenes, eight.scenes):
        valid = torch.from_numpy(s.valid)
        between = psnr(torch.from_numpy(s.predictions["auerbach"]), torch.from_numpy(e.predictions["crytek"]), valid)
        print(f"   {s.name:12s} {s.scores[('auerbach', 'ray-traced')].psnr:9.2f} "
              f"{s.scores[('crytek', 'ray-traced')].psnr:9.2f} {e.scores[('crytek', 'ray-traced')].psnr:9.2f} "
              f"{s.scores[('all-visible', 'ray-traced')].psnr:9.2f} {between:12.2f}")
    print(f"   {'mean':12s} {base.score('auerbach', 'ray-traced').psnr:9.2f} "
          f"{base.score('crytek', 'ray-traced').psnr:9.2f} {eight.score('crytek', 'ray-traced').psnr:9.2f} "
          f"{base.score('all-visible', 'ray-traced').psnr:9.2f}")
    return base


def grazing(height: int, width: int, results) -> None:
    K = intrinsics_from_fov(60.0, height, width)
    print(f"\n3. a single plane (true occlusion 0) at grazing angles, {height} x {width}, radius {RADIUS},"
          " 10 % border left out")
    inner = torch.zeros(1, 1, height, width, dtype=torch.bool)
    inner[..., height // 10: height - height // 10, width // 10: width - width // 10] = True
    print("   angle   mean occlusion (share of pixels with occlusion > 0.05)")
    methods = (("auerbach", {}), ("auerbach r=None", None), ("crytek samples=8", {"samples": 8}),
               ("crytek", {}), ("hemisphere", {}))
    print("   " + " ".join(f"{m:>22s}" for m, _ in methods))
    for angle in (90.0, 60.0, 30.0, 15.0, 8.0, 4.0, 2.0):
        depth = plane_depth(angle, height, width, K)
        valid = (depth > 0) & inner
        cells = []
        for label, settings in methods:
            if settings is None:
                vis = ssao(depth, K, method="auerbach", radius=None)
            else:
                vis = ssao(depth, K, method=label.split()[0], radius=RADIUS, **settings)
            occ = (1 - vis)[valid]
            cells.append(f"{float(occ.mean()):.3f} ({float((occ > 0.05).float().mean()):.2f})")
        print(f"   {angle:5.1f}  " + " ".join(f"{c:>22s}" for c in cells))
    scene = next(s for s in results.scenes if s.name == "grazing")
    truth = scene.references["ray-traced"][scene.valid]
    print(f"   the 'grazing' scene (a tunnel with ridges seen at a shallow angle): mean occlusion, "
          f"ray-traced {1 - truth.mean():.3f}; " + ", ".join(
              f"{m} {1 - scene.predictions[m][scene.valid].mean():.3f}" for m in ("auerbach", "crytek", "hemisphere")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small images and few rays (a smoke run)")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads for the timings (default 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.quick:
        speed(96, 128, 3)
        grazing(48, 64, quality(24, 32, 16, 8))
    else:
        speed(480, 640, 9)
        grazing(240, 320, quality(192, 256, 256, 128))  # the harness's defaults


if __name__ == "__main__":
    main()
