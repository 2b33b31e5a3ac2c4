"""Where the defaults of ``"gtao"`` come from: accuracy and time of candidate settings.

For each candidate (slices x steps per side, with or without the nearest-texel candidate,
all with ``gtao``'s default ``denoise``) it prints the harness's mean PSNR against the
ray-traced reference (:func:`ssao_torch.evaluation.harness.evaluate`, 192 x 256, 256 rays, the
harness's cache) over the built-in scenes and over the held-out ones, and the time at
512 x 512 on the first built-in scene beside the 16-tap tutorial SSAO of
:mod:`benchmarks.tutorial` (row 2 of ``python -m benchmarks``): each candidate and the tutorial
run in turn ``--repeats`` times after a warm-up each (so that a change of load hits both
alike), and the table gives the candidate's median and its ratio to the tutorial's median
of the same runs. The default is the most accurate candidate under the tutorial's time.

Run: ``python benchmarks/gtao_defaults.py`` (a few minutes with the references cached).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from ssao_torch import ssao
from ssao_torch.evaluation.harness import RAY_TRACED, evaluate
from ssao_torch.truth.scenes import HELD_OUT, SCENES, load_scene, scene_views

if __package__:
    from .suite import interleaved_medians
    from .tutorial import tutorial_ssao
else:  # run as a script: import the benchmarks package from the repository's root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks.suite import interleaved_medians
    from benchmarks.tutorial import tutorial_ssao

#: (slices, steps, nearest_texel)
CANDIDATES = [(1, 4, False), (1, 4, True), (1, 6, False), (2, 4, False), (1, 8, False), (3, 3, True),
              (8, 8, False), (8, 8, True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    scene = load_scene(SCENES[0])
    depth, K, _ = scene_views(scene, 512, 512)
    tutorial = lambda: tutorial_ssao(depth, K, scene.radius, samples=16)  # noqa: E731
    print(f"512 x 512 on {SCENES[0]}; medians of {args.repeats} runs, each candidate in turn with the tutorial")
    print("| slices x steps | nearest_texel | built-in dB | held-out dB | ms | / tutorial |")
    print("|---|---|---|---|---|---|")
    for slices, steps, nearest in CANDIDATES:
        settings = {"slices": slices, "steps": steps, "nearest_texel": nearest}
        psnr = []
        for scenes in (SCENES, HELD_OUT):
            r = evaluate(methods=["gtao"], scenes=scenes, height=192, width=256, rays=256, height_field_rays=64,
                         steps=16, thickness=0.5, settings={"gtao": settings})
            psnr.append(r.score("gtao", RAY_TRACED).psnr)
        with torch.no_grad():
            ours, theirs = interleaved_medians(
                [lambda: ssao(depth, K, method="gtao", radius=scene.radius, **settings), tutorial], args.repeats)
        print(f"| {slices} x {steps} | {nearest} | {psnr[0]:.2f} | {psnr[1]:.2f} | {ours * 1e3:.0f} | {ours / theirs:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
