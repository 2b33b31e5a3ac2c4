"""Where the ``denoise`` defaults of ``gtao`` (3) and ``bitmask`` (2) come from: harness PSNR at radius 0 to 4.

Each row is :func:`ssao_torch.evaluation.harness.evaluate` (192 x 256, 256 rays, the harness's
defaults and cache) of both methods with one ``denoise`` radius: the mean PSNR (dB)
against the ray-traced reference over the built-in scenes, on which the radius was
chosen, and over the held-out scenes, which only check the choice.

Run: ``python benchmarks/denoise_defaults.py`` (a few minutes with the references cached).
"""

from __future__ import annotations

from ssao_torch.evaluation.harness import RAY_TRACED, evaluate
from ssao_torch.truth.scenes import HELD_OUT, SCENES

METHODS = ("gtao", "bitmask")


def main() -> None:
    print("| denoise | " + " | ".join(f"{m}, built-in | {m}, held-out" for m in METHODS) + " |")
    print("|---|" + "---|" * (2 * len(METHODS)))
    for radius in (0, 2, 3, 4):
        cells = {}
        for label, scenes in (("built-in", SCENES), ("held-out", HELD_OUT)):
            r = evaluate(methods=list(METHODS), scenes=scenes, height=192, width=256, rays=256, height_field_rays=64,
                         steps=16, thickness=0.5, settings={m: {"denoise": radius} for m in METHODS})
            cells.update({(m, label): r.score(m, RAY_TRACED).psnr for m in METHODS})
        row = " | ".join(f"{cells[m, 'built-in']:.2f} | {cells[m, 'held-out']:.2f}" for m in METHODS)
        print(f"| {radius} | {row} |", flush=True)


if __name__ == "__main__":
    main()
