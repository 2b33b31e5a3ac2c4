"""Timings behind the chunk cap, the component products and the grid layout, on this machine.

1. ``"gtao"`` at its defaults at 512 x 512 with forward chunks capped at several sizes
   (:data:`ssao_torch.sampling.FAST_CHUNK_BYTES`): best and median of 9 calls after a
   warm-up, and the minor page faults per call (``getrusage``).
2. Products of ``(1, 3, 512, 512)`` vectors along the channel dimension: ``vec3.dot3`` and
   ``vec3.cross3`` against ``(a * b).sum(1)``, ``linalg.vector_norm(dim=1)`` and
   ``linalg.cross(dim=1)``.
3. The ``grid_sample`` grid of one band of slice taps, ``(1, 8, 40, 512)`` taps along each
   pixel's screen line, with the band of input rows it reads: built by arithmetic on an
   interleaved last dimension of size 2 (the offsets
   ``dist * screen``, their rows' range, then ``base + offsets * 2 / size``), against two
   coordinate planes stacked as :func:`ssao_torch.sampling.sample_lines` builds them (the
   range from the search radius per pixel); and ``grid_sample`` reading either grid.

Run: ``python benchmarks/chunks.py``; it prints its tables.
"""

from __future__ import annotations

import resource
import time

import torch
import torch.nn.functional as F

import ssao_torch.sampling as sampling
from ssao_torch import ssao
from ssao_torch.truth.scenes import SCENES, load_scene, scene_views
from ssao_torch.vec3 import cross3, dot3


def _timed(fn, repeats: int = 9) -> tuple[float, float, float]:
    """Best and median ms of ``repeats`` calls after a warm-up, and minor faults per call."""
    fn()
    times, faults = [], 0
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
        faults += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    times.sort()
    return times[0], times[len(times) // 2], faults / repeats


def main() -> None:
    scene = load_scene(SCENES[0])
    depth, K, _ = scene_views(scene, 512, 512)
    default = sampling.FAST_CHUNK_BYTES
    print(f"## gtao defaults at 512 x 512 ({SCENES[0]}), by forward chunk cap\n")
    print("| cap MiB | ms best / median | minor faults per call |\n|---|---|---|")
    with torch.no_grad():
        for mib in (8, 16, 32, 64, 256):
            sampling.FAST_CHUNK_BYTES = mib * 2**20
            best, median, faults = _timed(lambda: ssao(depth, K, method="gtao", radius=scene.radius))
            print(f"| {mib} | {best:.0f} / {median:.0f} | {faults:.0f} |", flush=True)
        sampling.FAST_CHUNK_BYTES = default

        a, b = torch.rand(1, 3, 512, 512), torch.rand(1, 3, 512, 512)
        print("\n## products over the channel dimension, (1, 3, 512, 512)\n\n| op | ms best / median |\n|---|---|")
        for label, fn in (("dot3", lambda: dot3(a, b)), ("(a * b).sum(1)", lambda: (a * b).sum(1)),
                          ("sqrt(dot3(a, a))", lambda: torch.sqrt(dot3(a, a))),
                          ("linalg.vector_norm(a, dim=1)", lambda: torch.linalg.vector_norm(a, dim=1)),
                          ("cross3", lambda: cross3(a, b)), ("linalg.cross(dim=1)", lambda: torch.linalg.cross(a, b, dim=1))):
            best, median, _ = _timed(fn)
            print(f"| {label} | {best:.2f} / {median:.2f} |", flush=True)

        dist = torch.rand(1, 8, 40, 512) * 20 - 10
        angle = torch.rand(1, 40, 512) * 6.283
        screen = torch.stack((torch.cos(angle), torch.sin(angle)), dim=-1)  # (1, 40, 512, 2), interleaved
        su, sv = screen[..., 0].unsqueeze(1), screen[..., 1].unsqueeze(1)  # (1, 1, 40, 512) planes
        base = torch.rand(40, 512, 2) * 2 - 1
        scale = torch.tensor([2.0 / 512, 2.0 / 120])
        image = torch.rand(8, 2, 120, 512)

        reach = torch.full((1, 1, 40, 512), 10.0)

        def interleaved():
            offsets = dist.unsqueeze(-1) * screen.unsqueeze(1)  # (1, 8, 40, 512, 2)
            torch.aminmax(offsets[..., 1])
            return torch.addcmul(base, offsets, scale)

        def planar():
            (reach * sv.abs()).amax()
            gu = torch.addcmul(base[..., 0], dist, su * scale[0])
            gv = torch.addcmul(base[..., 1], dist, sv * scale[1])
            return torch.stack((gu, gv)).movedim(0, -1)  # a view of the two planes

        print("\n## the grid of one band of slice taps, (1, 8, 40, 512)\n\n| op | ms best / median |\n|---|---|")
        grids = {"interleaved": interleaved()[0], "planar": planar()[0]}
        for label, fn in (("build, interleaved", interleaved), ("build, planes", planar),
                          ("grid_sample, interleaved grid",
                           lambda: F.grid_sample(image, grids["interleaved"], align_corners=False)),
                          ("grid_sample, planar grid", lambda: F.grid_sample(image, grids["planar"], align_corners=False))):
            best, median, _ = _timed(fn)
            print(f"| {label} | {best:.2f} / {median:.2f} |", flush=True)


if __name__ == "__main__":
    main()
