"""One point of the scaling row: time and peak resident memory of one method in this process.

Run as ``python -m benchmarks.probe --method gtao --height 2160 --width 3840`` from the
repository root; prints one JSON line ``{"seconds", "min_seconds", "first_seconds", "peak_rss",
"import_rss"}`` (seconds; bytes). ``--compile`` runs ``ssao(..., compile=True)``: then
``first_seconds``, the untimed first call, includes the compilation; ``--floor-taps N`` adds
``floor_seconds``, the sampling floor of N taps per pixel timed in turn with the call.
The depth is synthetic (a tilted plane with bumps and a step, 3 to 6 scene units away) so
that no mesh is loaded or rendered in the measured process; ``--scene NAME`` renders a
built-in scene's view instead (before ``import_rss`` is read; its radius unless ``--radius``). ``peak_rss`` is
the process's own high-water mark (``VmHWM``; ``ru_maxrss`` elsewhere), torch included.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time


def _rss() -> int:
    """Peak resident memory of this process in bytes.

    On Linux ``VmHWM`` of ``/proc/self/status``: ``getrusage(RUSAGE_SELF).ru_maxrss`` is kept
    across ``execve``, so in a child of a large benchmark process it would report the
    parent's peak, not this process's.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024  # kB
    except OSError:
        pass
    factor = 1 if sys.platform == "darwin" else 1024  # ru_maxrss is bytes on macOS, KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * factor


def synthetic_depth(h: int, w: int):
    """``(1, 1, H, W)`` float32 depth and ``(3, 3)`` K (60 degree horizontal field of view)."""
    import torch

    from ssao_torch.camera import intrinsics_from_fov

    v = torch.linspace(0.0, 1.0, h).view(h, 1)
    u = torch.linspace(0.0, 1.0, w).view(1, w)
    depth = 3.0 + 2.0 * v + 0.2 * torch.sin(20.0 * u) * torch.cos(13.0 * v) + 0.5 * (u > 0.6)
    return depth.view(1, 1, h, w).float(), intrinsics_from_fov(60.0, h, w)


def floor_call(taps: int, h: int, w: int):
    """The sampling floor of ``taps`` taps per pixel at ``h x w``: a function running one
    ``grid_sample`` (bilinear, border, 1 channel) of that many random taps per pixel, the
    taps in the batch (the cost of the reads alone, row 3 of docs/BENCHMARKS.md)."""
    import torch
    import torch.nn.functional as F

    image = torch.rand(1, 1, h, w)
    grid = torch.rand(taps, h, w, 2) * 2.0 - 1.0
    src = image.expand(taps, 1, h, w)
    return lambda: F.grid_sample(src, grid, padding_mode="border", align_corners=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", required=True)
    parser.add_argument("--height", type=int, required=True)
    parser.add_argument("--width", type=int, required=True)
    parser.add_argument("--settings", default="{}", help="JSON object of the method's settings")
    parser.add_argument("--repeats", type=int, default=1, help="timed runs (the median is printed)")
    parser.add_argument("--no-warmup", action="store_true", help="no untimed first run (large frames)")
    parser.add_argument("--radius", type=float, default=None,
                        help="scene units (default 0.5, or the scene's own radius with --scene)")
    parser.add_argument("--scene", default=None, help="a built-in scene's view instead of the synthetic depth")
    parser.add_argument("--memory-budget", type=int, default=None, metavar="MIB",
                        help="ssao_torch.sampling.set_memory_budget in MiB (default: the library's)")
    parser.add_argument("--backward", action="store_true",
                        help="time and measure the soft mode's forward + backward (gradient w.r.t. depth)")
    parser.add_argument("--compile", action="store_true", help="ssao(..., compile=True): the fused kernels")
    parser.add_argument("--floor-taps", type=int, default=None, metavar="TAPS",
                        help="also time the sampling floor of TAPS taps per pixel, in turn with each timed run "
                             "(printed as floor_seconds, the median)")
    args = parser.parse_args(argv)

    import torch

    from ssao_torch import ssao
    from ssao_torch.sampling import set_memory_budget

    if args.memory_budget is not None:
        set_memory_budget(args.memory_budget * 2**20)

    if args.scene is None:
        (depth, K), radius = synthetic_depth(args.height, args.width), 0.5
    else:
        from ssao_torch.truth.scenes import load_scene, scene_views

        scene = load_scene(args.scene)
        (depth, K, _), radius = scene_views(scene, args.height, args.width), scene.radius
    radius = radius if args.radius is None else args.radius
    import_rss = _rss()
    settings = json.loads(args.settings)
    times = []

    def call():
        if not args.backward:
            with torch.no_grad():
                ssao(depth, K, method=args.method, radius=radius, compile=args.compile, **settings)
            return
        x = depth.clone().requires_grad_(True)
        ssao(x, K, method=args.method, radius=radius, soft=True, compile=args.compile, **settings).sum().backward()

    first = None
    if not args.no_warmup:
        start = time.perf_counter()
        call()
        first = time.perf_counter() - start
    floor = None if args.floor_taps is None else floor_call(args.floor_taps, args.height, args.width)
    floor_times = []
    if floor is not None:
        floor()  # its warm-up
    for _ in range(max(1, args.repeats)):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
        if floor is not None:  # in turn, so that a change of load hits both alike
            start = time.perf_counter()
            floor()
            floor_times.append(time.perf_counter() - start)
    result = {"seconds": statistics.median(times), "min_seconds": min(times), "first_seconds": first,
              "peak_rss": _rss(), "import_rss": import_rss}
    if floor_times:
        result["floor_seconds"] = statistics.median(floor_times)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
