"""Where the defaults of ``"gtao"`` come from: accuracy and time of candidate settings.

For each candidate (slices x steps per side, with or without the nearest-texel candidate,
all with ``gtao``'s default ``denoise``) it prints the harness's mean PSNR against the
ray-traced reference (:func:`ssao_torch.evaluate.evaluate`, 192 x 256, 256 rays, the
harness's cache) over the built-in scenes and over the held-out ones, and the time at
512 x 512 on the first built-in scene beside the 16-tap tutorial SSAO of
:mod:`benchmarks.tutorial` (row 2 of ``ssao-torch bench``), both measured in this run as
the best and the median of ``--repeats`` calls after a warm-up. The default is the most
accurate candidate whose best time is under the tutorial's.

Run: ``python benchmarks/gtao_defaults.py`` (a few minutes with the references cached).
"""

from __future__ import annotations

import argparse
import time

import torch

from ssao_torch import ssao
from ssao_torch.evaluate import RAY_TRACED, evaluate
from ssao_torch.scenes import HELD_OUT, SCENES, load_scene, scene_views

try:
    from .tutorial import tutorial_ssao
except ImportError:  # run as a script
    from tutorial import tutorial_ssao

#: (slices, steps, nearest_texel)
CANDIDATES = [(1, 4, False), (1, 4, True), (1, 6, False), (2, 4, False), (1, 8, False), (3, 3, True),
              (8, 8, False), (8, 8, True)]


def _times(fn, repeats: int) -> tuple[float, float]:
    """Best and median seconds of ``repeats`` calls after one warm-up."""
    fn()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    out.sort()
    return out[0], out[len(out) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    scene = load_scene(SCENES[0])
    depth, K, _ = scene_views(scene, 512, 512)
    with torch.no_grad():
        best, median = _times(lambda: tutorial_ssao(depth, K, scene.radius, samples=16), args.repeats)
    print(f"tutorial, 16 taps: {best * 1e3:.0f} ms best, {median * 1e3:.0f} ms median (512 x 512, {SCENES[0]})")
    print("| slices x steps | nearest_texel | built-in dB | held-out dB | ms best / median |")
    print("|---|---|---|---|---|")
    for slices, steps, nearest in CANDIDATES:
        settings = {"slices": slices, "steps": steps, "nearest_texel": nearest}
        psnr = []
        for scenes in (SCENES, HELD_OUT):
            r = evaluate(methods=["gtao"], scenes=scenes, height=192, width=256, rays=256, height_field_rays=64,
                         steps=16, thickness=0.5, settings={"gtao": settings})
            psnr.append(r.score("gtao", RAY_TRACED).psnr)
        with torch.no_grad():
            best, median = _times(lambda: ssao(depth, K, method="gtao", radius=scene.radius, **settings), args.repeats)
        print(f"| {slices} x {steps} | {nearest} | {psnr[0]:.2f} | {psnr[1]:.2f} | {best * 1e3:.0f} / {median * 1e3:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
