"""``python -m benchmarks.reference_speed --out docs/REFERENCE_SPEED.md``: the ray tracer's speed.

:func:`ssao_torch.truth.reference.ray_traced_ao` end to end (primary rays, the rays'
directions, copies for Embree, the shadow-ray queries, the counts) against Embree alone:
the intersector's own throughput on the very same rays, cut into the same chunks, already
in Embree's float32 layout (the rays of one end-to-end call are recorded, then replayed
straight into ``embreex``'s ``EmbreeScene.run``). Both run on 1 thread and on every usable
core (``threads=`` of ``ray_traced_ao``, torch's threads set to the same count; Embree alone
replays the chunks on a thread pool of that size). Throughput is traced rays (valid
pixels x rays per pixel) per second of the fastest of ``--repeats`` calls. The machine may
be shared, so the numbers carry its load; the ratio of the two columns is what the code
controls.
"""

from __future__ import annotations

import argparse
import datetime
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from benchmarks.suite import machine, memory_note
from ssao_torch.cli.threads import usable_cores

__all__ = ["measure", "report", "main"]


def _record(scene, height: int, width: int, rays: int) -> list[tuple]:
    """The shadow-ray chunks of one ``ray_traced_ao`` call, in Embree's shifted float32 layout."""
    from ssao_torch.truth import reference
    from ssao_torch.truth.scenes import RayCaster

    chunks = []
    occluded = RayCaster.occluded

    def recording(self, origins, directions, max_distance):
        n = len(origins)
        chunks.append((self._scene, np.asarray(origins - self._shift, dtype=np.float32),
                       np.asarray(directions, dtype=np.float32), np.full(n, max_distance, dtype=np.float32)))
        return occluded(self, origins, directions, max_distance)

    RayCaster.occluded = recording
    try:
        reference.ray_traced_ao(scene.mesh, scene.intrinsics(height, width), height, width, scene.radius, rays=rays,
                                pose=scene.pose, threads=1)
    finally:
        RayCaster.occluded = occluded
    return chunks


def _fastest(call, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def measure(name: str, height: int, width: int, rays: int, threads: int, repeats: int) -> dict[str, float]:
    """Rays per second of one scene view on ``threads`` threads: end to end and Embree alone.

    Returns:
        ``{"rays": traced rays, "end_to_end": rays/s, "embree": rays/s}``.
    """
    from ssao_torch.truth.reference import ray_traced_ao
    from ssao_torch.truth.scenes import load_scene

    scene = load_scene(name)
    chunks = _record(scene, height, width, rays)
    traced = sum(len(c[1]) for c in chunks)
    K = scene.intrinsics(height, width)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        def end_to_end():
            ray_traced_ao(scene.mesh, K, height, width, scene.radius, rays=rays, pose=scene.pose, threads=threads)

        def embree_alone():
            def run(chunk):
                embree, o, d, tfar = chunk
                return embree.run(o, d, dists=tfar, query="OCCLUDED")

            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(run, chunks) if threads > 1 else map(run, chunks))

        end_to_end()  # warm-up
        seconds = {"end_to_end": _fastest(end_to_end, repeats), "embree": _fastest(embree_alone, repeats)}
    finally:
        torch.set_num_threads(before)
    return {"rays": traced, **{key: traced / s for key, s in seconds.items()}}


def report(rows: list[tuple[str, int, dict]], height: int, width: int, rays: int, repeats: int,
           load: tuple[float, ...], seconds: float) -> str:
    """The markdown report of :func:`main`'s measurements."""
    info = machine()
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Speed of the ray-traced reference",
        "",
        f"Written by `python -m benchmarks.reference_speed --out docs/REFERENCE_SPEED.md` "
        f"(benchmarks/reference_speed.py). `ray_traced_ao` at {height} x {width}, {rays} rays per pixel, on each "
        f"scene's camera; the fastest of {repeats} calls after a warm-up. *End to end* is the whole call (primary "
        "rays, directions, copies, queries); *Embree alone* replays the same shadow rays, in the same chunks, already "
        "in Embree's float32 layout, straight into embreex. M rays/s = traced rays (valid pixels x rays) / 1e6 / s.",
        "",
        f"- Machine: {info['cpu']}, {usable_cores()} cores usable; torch {info['torch']}, numpy {info['numpy']}",
        f"- Memory: {memory_note(info)}",
        f"- Date: {date}; the whole run took {seconds:.0f} s",
        f"- Load average before the run: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (the machine may be shared: "
        "both columns carry that load; their ratio is what the code controls)",
        "",
        "| scene | threads | traced rays | end to end, M rays/s | Embree alone, M rays/s | end to end / Embree |",
        "|---|---|---|---|---|---|",
    ]
    for name, threads, got in rows:
        lines.append(f"| {name} | {threads} | {got['rays']:,} | {got['end_to_end'] / 1e6:.2f} | "
                     f"{got['embree'] / 1e6:.2f} | {got['end_to_end'] / got['embree']:.2f} |")
    lines += [
        "",
        "Threads: embreex releases the GIL while Embree traces a chunk, so `ray_traced_ao(threads=N)` traces N "
        "chunks at once (by default `torch.get_num_threads()`); its result is the same for every thread count "
        "(tests/test_reference.py). The rays are those of the earlier, slower code bit for bit (same test file).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="contact,thin,terrain", help="comma-separated scene names")
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--rays", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per point (the fastest)")
    parser.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    args = parser.parse_args(argv)
    load = os.getloadavg()
    start = time.perf_counter()
    rows = []
    for name in args.scenes.split(","):
        for threads in sorted({1, usable_cores()}):
            got = measure(name, args.height, args.width, args.rays, threads, args.repeats)
            rows.append((name, threads, got))
            print(f"{name} threads={threads}: end to end {got['end_to_end'] / 1e6:.2f} M rays/s, "
                  f"Embree alone {got['embree'] / 1e6:.2f} M rays/s", flush=True)
    text = report(rows, args.height, args.width, args.rays, args.repeats, load, time.perf_counter() - start)
    if args.out is not None:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
