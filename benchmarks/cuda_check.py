"""CUDA against the CPU for every method, and ``gtao`` timed at 1920x1080 on the GPU.

Run on a machine with a GPU: ``python benchmarks/cuda_check.py [--compile] [--out docs/BENCHMARKS_CUDA.md]``.
With ``--compile`` the CUDA side runs the fused path (``ssao(..., compile=True)``, Triton
kernels) against the CPU's eager path, in the same checks and timings.
For every method of :data:`ssao_torch.METHODS`, hard and soft, it runs the same float32
scene view on the CPU and on CUDA and reports the largest difference and the share of
pixels differing by more than 1e-3 (a comparison near a threshold may flip between
devices), then the soft gradients' agreement, then the median of 20 ``gtao`` runs at
1920x1080 after warm-up, at its defaults and at XeGTAO's High preset (``torch.cuda.synchronize`` around each; the report
sets XeGTAO's own published timing beside it, on another GPU). Exits with status 1 where a method disagrees.
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "BENCHMARKS_CUDA.md")
    parser.add_argument("--size", type=int, nargs=2, default=(96, 128), metavar=("H", "W"),
                        help="size of the agreement check")
    parser.add_argument("--compile", action="store_true",
                        help="the CUDA side runs ssao(..., compile=True) (the fused path)")
    args = parser.parse_args(argv)

    import torch

    from benchmarks.probe import synthetic_depth
    from ssao_torch import METHODS, ssao

    if not torch.cuda.is_available():
        print("no CUDA device: nothing to check", file=sys.stderr)
        return 2
    cuda = torch.device("cuda")
    h, w = args.size
    depth, K = synthetic_depth(h, w)
    lines = [f"| method | mode | max abs diff | pixels > 1e-3 | grad max abs diff |", "|---|---|---|---|---|"]
    failed = []
    for method in METHODS:
        for soft in (False, True):
            x_cpu = depth.clone().requires_grad_(soft)
            x_gpu = depth.to(cuda, copy=True).requires_grad_(soft)
            cpu = ssao(x_cpu, K, method=method, radius=0.5, soft=soft)
            gpu = ssao(x_gpu, K.to(cuda), method=method, radius=0.5, soft=soft, compile=args.compile)
            diff = (cpu.detach() - gpu.detach().cpu()).abs()
            flipped = float((diff > 1e-3).float().mean())
            grad = "-"
            if soft:
                cpu.sum().backward()
                gpu.sum().backward()
                gd = (x_cpu.grad - x_gpu.grad.cpu()).abs().max() / x_cpu.grad.abs().max().clamp_min(1e-12)
                grad = f"{float(gd):.1e} (relative)"
            ok = flipped < 0.01 and bool(torch.isfinite(gpu).all())
            if not ok:
                failed.append(f"{method} soft={soft}")
            lines.append(f"| {method} | {'soft' if soft else 'hard'} | {float(diff.max()):.1e} | {flipped:.2e} | {grad} |")

    depth_hd, K_hd = synthetic_depth(1080, 1920)
    depth_hd, K_hd = depth_hd.to(cuda), K_hd.to(cuda)
    timed = []
    for label, settings in (("defaults", {}), ('quality="high" (XeGTAO\'s High, 3 x 3), nearest_texel=True',
                                              {"quality": "high", "nearest_texel": True})):
        times = []
        torch.cuda.reset_peak_memory_stats()
        with torch.no_grad():
            for i in range(25):
                torch.cuda.synchronize()
                start = time.perf_counter()
                ssao(depth_hd, K_hd, method="gtao", radius=0.5, compile=args.compile, **settings)
                torch.cuda.synchronize()
                if i >= 5:
                    times.append(time.perf_counter() - start)
        peak = torch.cuda.max_memory_allocated() / 2**20
        timed.append(f"- {label}, forward, `torch.no_grad()`: median {1e3 * statistics.median(times):.2f} ms of 20 "
                     f"runs after 5 warm-up runs; peak allocated {peak:.0f} MiB.")
    report = "\n".join([
        "# CUDA check",
        "",
        f"Written by `python benchmarks/cuda_check.py{' --compile' if args.compile else ''}` on "
        f"{torch.cuda.get_device_name()} "
        f"(torch {torch.__version__}, CUDA {torch.version.cuda}), "
        f"{datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.",
        "",
        f"## CPU against CUDA{' (fused: compile=True)' if args.compile else ''} at {w}x{h} (float32, radius 0.5, "
        "synthetic depth)",
        "",
        *lines,
        "",
        "## gtao at 1920x1080 on the GPU",
        "",
        *timed,
        "- XeGTAO's published High preset: 0.56 ms at 1920x1080 on an RTX 2060 (a different GPU; compare "
        "with the High row, and mind that XeGTAO's shader reads a depth MIP chain and fuses everything).",
        "",
        f"Disagreeing: {', '.join(failed) if failed else 'none'}.",
        "",
    ])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report)
    print(report)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
