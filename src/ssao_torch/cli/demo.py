"""``ssao-torch demo``: every method on a built-in scene, beside a ray-traced reference.

What ``make demo`` runs on a fresh machine: a procedural trimesh scene (no downloads), its
depth rendered by ray casting (embree through trimesh), the ray-traced ambient visibility
as the reference, then every method in :data:`ssao_torch.METHODS` at its defaults with its
time and PSNR; a PNG figure (depth, reference, each method) is written atomically.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from .._extras import require

__all__ = ["add_arguments", "main", "run_demo"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo.png", help="PNG figure to write (default: demo.png)")
    parser.add_argument("--scene", default=None, help="built-in scene (default: the first of ssao_torch.truth.scenes.SCENES)")
    parser.add_argument("--height", type=int, default=192, help="image height in pixels (default: 192)")
    parser.add_argument("--width", type=int, default=256, help="image width in pixels (default: 256)")
    parser.add_argument("--rays", type=int, default=64, help="rays per pixel of the reference (default: 64)")
    parser.add_argument("--radius", type=float, default=None, help="AO radius in scene units (default: the scene's)")


def run_demo(out: str | Path = "demo.png", *, scene: str | None = None, height: int = 192, width: int = 256,
             rays: int = 64, radius: float | None = None, log=print) -> dict[str, dict[str, float]]:
    """Compute and plot every method on one scene.

    Returns:
        ``{method: {"ms": time in milliseconds, "psnr": dB against the reference}}``.
    """
    matplotlib = require("matplotlib", "viz")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from .. import METHODS, ssao
    from ..evaluation.harness import psnr
    from ..batch.io import atomic_write
    from ..truth.reference import ray_traced_ao
    from ..truth.scenes import SCENES, load_scene, scene_views

    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1, got {height} x {width}")
    name = scene or SCENES[0]
    if name not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {name!r}")
    sc = load_scene(name)
    r = float(radius if radius is not None else sc.radius)
    depth, K, _ = scene_views(sc, height, width)
    valid = depth > 0
    t0 = time.perf_counter()
    ref = ray_traced_ao(sc.mesh, K, height, width, r, rays=rays, pose=sc.pose)
    log(f"scene {name!r} at {width}x{height}, radius {r}: ray-traced reference ({rays} rays/pixel) "
        f"in {time.perf_counter() - t0:.1f} s")

    results: dict[str, dict[str, float]] = {}
    images = {}
    with torch.no_grad():
        for method in METHODS:
            ssao(depth, K, method=method, radius=r)  # warm-up
            t0 = time.perf_counter()
            vis = ssao(depth, K, method=method, radius=r)
            ms = 1e3 * (time.perf_counter() - t0)
            images[method] = vis
            results[method] = {"ms": ms, "psnr": float(psnr(vis, ref, valid))}
            log(f"  {method:<11} {ms:8.1f} ms   {results[method]['psnr']:6.2f} dB PSNR vs reference")

    panels = [("depth", depth), ("ray-traced reference", ref)]
    panels += [(f"{m}  {results[m]['psnr']:.1f} dB, {results[m]['ms']:.0f} ms", images[m]) for m in METHODS]
    cols = 3
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows))
    for ax in axes.flat:
        ax.axis("off")
    for ax, (title, img) in zip(axes.flat, panels):
        data = img[0, 0].float().cpu().numpy()
        if title == "depth":
            ax.imshow(data, cmap="magma_r")
        else:
            ax.imshow(data, cmap="gray", vmin=0.0, vmax=1.0)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"ssao_torch: scene '{name}', radius {r}", fontsize=11)
    fig.tight_layout()

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=80))
    finally:
        plt.close(fig)
    log(f"wrote {out.resolve()}")
    return results


def main(args: argparse.Namespace) -> int:
    run_demo(args.out, scene=args.scene, height=args.height, width=args.width, rays=args.rays, radius=args.radius)
    return 0
