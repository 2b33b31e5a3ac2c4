"""Why ``gtao``'s default is ``solid_behind=False``: both rules against both references.

For every built-in and held-out scene, :func:`ssao_torch.evaluation.harness.evaluate` (192 x 256, 256
rays, the harness's defaults and cache) scores ``gtao`` with the paper's rule (a tap is its
surface point) and with ``solid_behind=True`` (everything behind it on its eye ray, the
infinite-thickness height field's solid) against the ray-traced reference, beside that
height field's own score, both at ``quality="accurate"`` with the nearest-texel candidate
(the settings these figures were first measured at) and without the default denoise. The second rule tracks the height field (its own model of the
scene); the first scores higher against the ray tracer.

Run: ``python benchmarks/gtao_solid_behind.py`` (a few minutes with the references cached).
"""

from __future__ import annotations

from ssao_torch.evaluation.harness import HEIGHT_FIELD, RAY_TRACED, evaluate
from ssao_torch.truth.scenes import HELD_OUT, SCENES


def main() -> None:
    print("| scene | gtao | gtao, solid_behind | height field (infinite thickness) |")
    print("|---|---|---|---|")
    for label, scenes in (("built-in", SCENES), ("held-out", HELD_OUT)):
        kw = dict(scenes=scenes, height=192, width=256, rays=256, height_field_rays=64, steps=16, thickness=0.5)
        # No denoise in either row: the rows compare the two models of the scene.
        base = {"quality": "accurate", "nearest_texel": True, "denoise": 0}
        surface = evaluate(methods=["gtao"], settings={"gtao": base}, **kw)
        solid = evaluate(methods=["gtao"], settings={"gtao": {**base, "solid_behind": True}}, **kw)
        for name in (*scenes, None):
            cells = [surface.score("gtao", RAY_TRACED, name).psnr, solid.score("gtao", RAY_TRACED, name).psnr,
                     surface.score(HEIGHT_FIELD, RAY_TRACED, name).psnr]
            print(f"| {name or 'mean, ' + label} | " + " | ".join(f"{c:.2f}" for c in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
