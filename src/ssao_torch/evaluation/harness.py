"""The evaluation harness: every method on every built-in scene, against both references.

For each scene (:mod:`ssao_torch.truth.scenes`) at one resolution, the depth is rendered and the
references are computed (or read from the on-disk cache):

* ``ray-traced``: :func:`~ssao_torch.truth.reference.ray_traced_ao`, the ground truth;
* ``height field``: :func:`~ssao_torch.truth.reference.height_field_ao` with infinite thickness
  (the model of GTAO), normals reconstructed from depth;
* ``height field t=T``: the same with a finite thickness ``T`` (the model of the visibility
  bitmask; its default ``thickness`` of 1 radius is 0.5 units at the scenes' radius 0.5).

Every method of :data:`ssao_torch.METHODS` then runs at its defaults in the realistic
setting (``ssao(depth, K, method=m, radius=scene.radius)``, normals reconstructed from
depth; with ``true_normals`` the methods and the height fields get the scene's true
normals instead, as a G-buffer gives them) and is scored by PSNR (dB, peak 1) and mean absolute error over valid pixels
against each reference. Beside them: the all-visible guess (visibility 1 everywhere, the
floor any method should beat), the two height-field references scored against the
ray-traced one (what no screen-space method can recover), and a second ray-traced
reference with another seed (the reference's own Monte Carlo noise).

One diagnostic row stands beside the methods when ``gtao`` is scored: ``gtao, 4x steps``,
``gtao`` at its settings with four times its steps per side (:data:`DENSE_FACTOR`). It
tells the two causes of a gap between ``gtao`` and the infinite-thickness height field
apart: where the default misses the height field and the dense row does not, the gap is
the default's sampling (taps too sparse to find an occluder, e.g. a ridge foreshortened
at a grazing view); where the dense row misses it too, the gap is the model's (a tap is
its surface point and is dropped beyond the radius, Jimenez et al. 2016, sec. 4.3, while
the height field counts the solid behind it). :func:`gtao_gaps` states the rule and the
report's "gtao against the height field" section shows it per scene.

The scenes are the built-in ones (:data:`~ssao_torch.truth.scenes.SCENES`, where defaults were
tuned), the held-out ones (:data:`~ssao_torch.truth.scenes.HELD_OUT`, never used to choose a
default) or any list of names from both. The harness reports scores only; the project's
accuracy targets are assertions over the written reports (``tests/test_reports.py``).

Example:
    >>> results = evaluate(methods=("auerbach",), scenes=("corner",), height=12, width=16, rays=8,
    ...                    height_field_rays=4, cache_dir=None)
    >>> sorted(results.rows)[:2]
    ['all-visible', 'auerbach']
    >>> results.score("all-visible", "ray-traced").psnr > 0
    True
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor
from .._extras import require

__all__ = [
    "psnr",
    "mae",
    "Score",
    "SceneResult",
    "Results",
    "evaluate",
    "reference_images",
    "ray_traced_reference",
    "format_table",
    "gtao_gaps",
    "DENSE_FACTOR",
    "write_report",
    "write_figures",
    "add_arguments",
    "main",
]

RAY_TRACED = "ray-traced"
HEIGHT_FIELD = "height field"
ALL_VISIBLE = "all-visible"
RESEEDED = "ray-traced, seed + 1"
DEFAULT_CACHE = ".cache/ssao_torch"
#: the diagnostic row runs ``gtao`` with this many times its steps per side
DENSE_FACTOR = 4
#: the method the diagnostic row is of, and the row's name
DENSE_METHOD = "gtao"
DENSE = f"{DENSE_METHOD}, {DENSE_FACTOR}x steps"
#: a method within this many dB of its height field (PSNR against the ray tracer) counts as
#: reaching it: the tolerance of the project's target for ``gtao``
GAP_DB = 1.5


# --------------------------------------------------------------------------- scores


def _masked(pred: Tensor, ref: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    if pred.shape != ref.shape or valid.shape != ref.shape:
        raise ValueError(f"pred, ref and valid must have one shape, got {tuple(pred.shape)}, "
                         f"{tuple(ref.shape)} and {tuple(valid.shape)}")
    if not bool(valid.any()):
        raise ValueError("valid must select at least one pixel, got none")
    return pred[valid].double(), ref[valid].double()


def psnr(pred: Tensor, ref: Tensor, valid: Tensor) -> float:
    """Peak signal-to-noise ratio in dB with peak 1 over the valid pixels.

    Args:
        pred, ref: visibility images of one shape, e.g. ``(B, 1, H, W)``; valid: bool, same shape.

    Returns:
        ``10 log10(1 / MSE)``; ``inf`` when the images agree exactly.

    Example:
        >>> ref = torch.zeros(1, 1, 2, 2); valid = torch.ones(1, 1, 2, 2, dtype=torch.bool)
        >>> round(psnr(ref + 0.1, ref, valid), 4)
        20.0
    """
    p, r = _masked(pred, ref, valid)
    mse = float(((p - r) ** 2).mean())
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def mae(pred: Tensor, ref: Tensor, valid: Tensor) -> float:
    """Mean absolute error over the valid pixels (same arguments as :func:`psnr`)."""
    p, r = _masked(pred, ref, valid)
    return float((p - r).abs().mean())


@dataclasses.dataclass(frozen=True)
class Score:
    """PSNR (dB, peak 1) and mean absolute error of one image against one reference."""

    psnr: float
    mae: float


# --------------------------------------------------------------------------- references


def _fingerprint(scene) -> str:
    """A hash of a scene's geometry and camera, so that an edited scene misses the cache."""
    h = hashlib.sha256()
    for array in (scene.mesh.vertices, scene.mesh.faces, scene.pose):
        h.update(np.ascontiguousarray(array).tobytes())
    h.update(repr((scene.fov_degrees, scene.radius)).encode())
    return h.hexdigest()[:16]


def _cached(cache_dir: Path | None, key: dict, compute: Callable[[], Tensor]) -> tuple[Tensor, bool]:
    """``compute()`` or its cached result; returns the image and whether it was computed."""
    if cache_dir is None:
        return compute(), True
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]
    path = cache_dir / f"{key['kind']}-{key['scene']}-{digest}.npz"
    if path.is_file():
        with np.load(path) as data:
            return torch.from_numpy(data["visibility"]), False
    image = compute()
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, visibility=image.numpy(), key=json.dumps(key, sort_keys=True))
    tmp.replace(path)  # atomic: a killed run never leaves a truncated cache file
    return image, True


def _base_key(scene, height: int, width: int) -> dict:
    from ..truth.reference import REFERENCE_VERSION

    return {"scene": scene.name, "geometry": _fingerprint(scene), "height": height, "width": width,
            "radius": scene.radius, "version": REFERENCE_VERSION}


def _traced_job(scene, K: Tensor, height: int, width: int, rays: int, seed: int) -> tuple[dict, Callable]:
    """The cache key (less the base) and the computation of one ray-traced reference."""
    from ..truth import reference

    def compute() -> Tensor:
        return reference.ray_traced_ao(scene.mesh, K, height, width, scene.radius, rays=rays, pose=scene.pose,
                                       seed=seed)

    return {"kind": "traced", "rays": rays, "seed": seed}, compute


def ray_traced_reference(scene, K: Tensor, height: int, width: int, *, rays: int = 256, seed: int = 0,
                         cache_dir: str | Path | None = DEFAULT_CACHE) -> Tensor:
    """The ray-traced reference of a scene view, from the harness's cache where possible.

    Returns:
        ``(1, 1, H, W)`` float32 (:func:`~ssao_torch.truth.reference.ray_traced_ao` at the scene's
        radius and pose).
    """
    key, compute = _traced_job(scene, K, height, width, rays, seed)
    cache = None if cache_dir is None else Path(cache_dir)
    return _cached(cache, {**_base_key(scene, height, width), **key}, compute)[0]


def reference_images(scene, depth: Tensor, K: Tensor, *, rays: int, height_field_rays: int, steps: int,
                     thickness: float, seed: int, cache_dir: Path | None,
                     normals: Tensor | None = None) -> tuple[dict[str, Tensor], int]:
    """The references of one scene view, from the cache where possible.

    Args:
        scene: a :class:`~ssao_torch.truth.scenes.Scene`; depth ``(1, 1, H, W)``, K ``(3, 3)``: its view.
        rays: ray-traced rays per pixel; height_field_rays, steps: of the height field.
        thickness: the finite thickness of the third reference, scene units.
        cache_dir: folder of ``.npz`` files, or None (no cache).
        normals: ``(1, 3, H, W)`` normals for the height fields' rays (the scene's true
            normals), or None: reconstructed from depth.

    Returns:
        ``{name: (1, 1, H, W) float32}`` for the ray-traced, the re-seeded ray-traced and the
        two height-field references, and how many of them were computed (not cached).
    """
    from ..truth import reference

    h, w = depth.shape[-2:]
    base = _base_key(scene, h, w)
    jobs = {RAY_TRACED: _traced_job(scene, K, h, w, rays, seed), RESEEDED: _traced_job(scene, K, h, w, rays, seed + 1)}
    for t in (math.inf, thickness):
        jobs[_height_field_name(t)] = (
            {"kind": "height", "rays": height_field_rays, "steps": steps, "seed": seed, "thickness": str(t),
             **({} if normals is None else {"normals": "true"})},
            lambda t=t: reference.height_field_ao(depth, K, scene.radius, thickness=t, rays=height_field_rays,
                                                  steps=steps, seed=seed, normals=normals))
    images, computed = {}, 0
    for name, (key, compute) in jobs.items():
        images[name], fresh = _cached(cache_dir, {**base, **key}, compute)
        computed += fresh
    return images, computed


def _height_field_name(thickness: float) -> str:
    return HEIGHT_FIELD if math.isinf(thickness) else f"{HEIGHT_FIELD} t={thickness:g}"


# --------------------------------------------------------------------------- harness


@dataclasses.dataclass(frozen=True)
class SceneResult:
    """Everything measured on one scene.

    Attributes:
        name: the scene; description: what it stresses; radius: its AO radius, scene units.
        valid: ``(H, W)`` bool foreground; depth: ``(H, W)`` float32.
        references: ``{reference name: (H, W)}`` visibility.
        predictions: ``{row: (H, W)}`` visibility of each method and of the all-visible guess.
        scores: ``{(row, reference name): Score}``; rows are methods, the all-visible guess,
            and (against the ray-traced reference only) the other references.
        milliseconds: ``{method: time of one ssao() call}``.
    """

    name: str
    description: str
    radius: float
    valid: np.ndarray
    depth: np.ndarray
    references: dict[str, np.ndarray]
    predictions: dict[str, np.ndarray]
    scores: dict[tuple[str, str], Score]
    milliseconds: dict[str, float]


@dataclasses.dataclass(frozen=True)
class Results:
    """The harness's output: settings, per-scene results, and means over scenes.

    Attributes:
        methods: the methods scored; references: the reference names, ray-traced first.
        scenes: one :class:`SceneResult` per scene.
        config: the harness settings (resolution, rays, thickness, seed, method settings).
        computed: how many reference images were computed rather than read from the cache.
        diagnostics: the diagnostic rows scored beside the methods (:data:`DENSE` when
            ``gtao`` is among the methods).
    """

    methods: tuple[str, ...]
    references: tuple[str, ...]
    scenes: tuple[SceneResult, ...]
    config: dict
    computed: int
    diagnostics: tuple[str, ...] = ()

    @property
    def rows(self) -> tuple[str, ...]:
        """Methods, the diagnostic rows, then the all-visible guess."""
        return (*self.methods, *self.diagnostics, ALL_VISIBLE)

    @property
    def reference_rows(self) -> tuple[str, ...]:
        """The rows scored against the ray-traced reference only: the other references."""
        return (*self.references[1:], RESEEDED)

    def score(self, row: str, reference: str, scene: str | None = None) -> Score:
        """One score; ``scene=None`` = the mean over scenes of PSNR (dB) and of MAE."""
        picked = [s for s in self.scenes if scene is None or s.name == scene]
        if not picked:
            raise ValueError(f"scene must be one of {[s.name for s in self.scenes]}, got {scene!r}")
        values = [s.scores[(row, reference)] for s in picked]
        return Score(float(np.mean([v.psnr for v in values])), float(np.mean([v.mae for v in values])))


def evaluate(methods: Sequence[str] | None = None, scenes: Sequence[str] | None = None, *, height: int = 192,
             width: int = 256, rays: int = 256, height_field_rays: int = 64, steps: int = 16,
             thickness: float = 0.5, seed: int = 0, cache_dir: str | Path | None = DEFAULT_CACHE,
             settings: dict[str, dict] | None = None, true_normals: bool = False,
             log: Callable[[str], None] | None = None) -> Results:
    """Score every method on every scene against the ray-traced and height-field references.

    Args:
        methods: names from :data:`ssao_torch.METHODS` (None = all of them).
        scenes: names from :data:`ssao_torch.truth.scenes.SCENES` or :data:`~ssao_torch.truth.scenes.HELD_OUT`
            (None = the built-in :data:`~ssao_torch.truth.scenes.SCENES`).
        height, width: image size in pixels.
        rays: ray-traced rays per pixel; height_field_rays, steps: of the height field.
        thickness: the finite height-field thickness in scene units (> 0).
        seed: the references' seed.
        cache_dir: folder caching the references as ``.npz`` (keyed by scene geometry,
            resolution, radius, rays, steps, seed, thickness, the height fields' normals and
            the reference code version), or None for no cache.
        settings: optional ``{method: {setting: value}}`` passed to :func:`ssao_torch.ssao`.
        true_normals: give every method (and the height fields) the scene's true normals, as
            a renderer's G-buffer would, instead of normals reconstructed from depth: the
            difference is what the reconstruction costs.
        log: called with a line of progress per scene (None = silent).

    Returns:
        :class:`Results`, with the diagnostic row :data:`DENSE` (``gtao`` with
        :data:`DENSE_FACTOR` times its steps, at the given settings otherwise) when ``gtao``
        is among the methods. A method that raises is not caught: methods must work.

    Raises:
        ValueError: unknown method or scene, or a setting for a method not evaluated.
    """
    from .. import METHODS, ssao
    from ..api import make_settings
    from ..truth.scenes import HELD_OUT, SCENES, load_scene, scene_views

    methods = tuple(METHODS if methods is None else methods)
    scenes = tuple(SCENES if scenes is None else scenes)
    settings = dict(settings or {})
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"methods must be among {METHODS}, got {m!r}")
    for s in scenes:
        if s not in SCENES + HELD_OUT:
            raise ValueError(f"scenes must be among {SCENES + HELD_OUT}, got {s!r}")
    if set(settings) - set(methods):
        raise ValueError(f"settings given for methods not evaluated: {sorted(set(settings) - set(methods))}")
    if not (thickness > 0 and math.isfinite(thickness)):
        raise ValueError(f"thickness must be finite and > 0, got {thickness}")
    cache = None if cache_dir is None else Path(cache_dir)
    names = (RAY_TRACED, _height_field_name(math.inf), _height_field_name(thickness))
    diagnostics = {}
    if DENSE_METHOD in methods:
        own = settings.get(DENSE_METHOD, {})
        base = make_settings(DENSE_METHOD, **own)
        diagnostics[DENSE] = (DENSE_METHOD, {**own, "slices": base.slice_count,
                                             "steps": DENSE_FACTOR * base.step_count})

    results, computed = [], 0
    for name in scenes:
        start = time.perf_counter()
        scene = load_scene(name)
        depth, K, true = scene_views(scene, height, width)
        normals = true if true_normals else None
        refs, fresh = reference_images(scene, depth, K, rays=rays, height_field_rays=height_field_rays,
                                       steps=steps, thickness=thickness, seed=seed, cache_dir=cache, normals=normals)
        computed += fresh
        valid = depth > 0
        predictions, ms = {}, {}
        for m in methods:
            with torch.no_grad():
                t0 = time.perf_counter()
                predictions[m] = ssao(depth, K, method=m, radius=scene.radius, normals=normals, **settings.get(m, {}))
                ms[m] = 1e3 * (time.perf_counter() - t0)
        for row, (m, row_settings) in diagnostics.items():
            with torch.no_grad():
                predictions[row] = ssao(depth, K, method=m, radius=scene.radius, normals=normals, **row_settings)
        predictions[ALL_VISIBLE] = torch.ones_like(depth)
        scores = {(row, ref): Score(psnr(pred, refs[ref], valid), mae(pred, refs[ref], valid))
                  for row, pred in predictions.items() for ref in names}
        for row in (*names[1:], RESEEDED):
            scores[(row, RAY_TRACED)] = Score(psnr(refs[row], refs[RAY_TRACED], valid),
                                              mae(refs[row], refs[RAY_TRACED], valid))
        results.append(SceneResult(
            name=name, description=scene.description, radius=scene.radius, valid=valid[0, 0].numpy(),
            depth=depth[0, 0].numpy(),
            references={k: v[0, 0].numpy() for k, v in refs.items()},
            predictions={k: v[0, 0].numpy() for k, v in predictions.items()},
            scores=scores, milliseconds=ms))
        if log is not None:
            log(f"{name}: {time.perf_counter() - start:.1f} s ({fresh} reference images computed)")
    config = {"height": height, "width": width, "rays": rays, "height_field_rays": height_field_rays,
              "steps": steps, "thickness": thickness, "seed": seed, "settings": settings, "true_normals": true_normals}
    return Results(methods=methods, references=names, scenes=tuple(results), config=config, computed=computed,
                   diagnostics=tuple(diagnostics))


# --------------------------------------------------------------------------- output


def _fmt(score: Score) -> str:
    return f"{score.psnr:5.1f} / {score.mae:.3f}"


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def format_table(results: Results) -> str:
    """The mean-over-scenes table and the per-scene PSNR table, as Markdown.

    Returns:
        Two Markdown tables: rows x references with ``PSNR dB / MAE`` (means over scenes),
        and rows x scenes with PSNR against the ray-traced reference.
    """
    header = ["", *[f"vs {r}: PSNR / MAE" for r in results.references]]
    rows = [[f"**{m}**" if m in results.methods else m, *[_fmt(results.score(m, r)) for r in results.references]]
            for m in results.rows]
    rows += [[f"{r} (reference)", _fmt(results.score(r, RAY_TRACED)), *["" for _ in results.references[1:]]]
             for r in results.reference_rows]
    mean = _markdown(header, rows)
    names = [s.name for s in results.scenes]
    per_scene = _markdown(
        ["PSNR vs ray-traced", *names, "mean"],
        [[m, *[f"{results.score(m, RAY_TRACED, n).psnr:.1f}" for n in names],
          f"{results.score(m, RAY_TRACED).psnr:.1f}"]
         for m in (*results.rows, *results.reference_rows)])
    return mean + "\n\n" + per_scene


def gtao_gaps(results: Results, tolerance: float = GAP_DB) -> dict[str, tuple[float, float, str]]:
    """Per scene, how far ``gtao`` and its dense row fall below the infinite-thickness height field.

    A gap is the height field's PSNR against the ray-traced reference less the row's (dB;
    negative: the row scores above the height field). The verdict: ``"within"`` (``gtao``'s
    gap at most ``tolerance``), ``"sampling"`` (beyond it, but :data:`DENSE`'s gap within:
    more taps close it, so it is the default's) or ``"model"`` (both beyond: it stays as
    the taps grow, so it is what ``gtao``'s model, a tap is its surface point and is
    dropped beyond the radius, cannot see).

    Args:
        results: from :func:`evaluate` with ``gtao`` among the methods.
        tolerance: dB, >= 0.

    Returns:
        ``{scene: (gtao's gap, the dense row's gap, verdict)}``.

    Raises:
        ValueError: ``gtao`` (so its dense row) was not scored.
    """
    if DENSE not in results.rows:
        raise ValueError(f"results must score {DENSE_METHOD!r} (and so {DENSE!r}), got rows {results.rows}")
    field = _height_field_name(math.inf)
    out = {}
    for s in results.scenes:
        top = s.scores[(field, RAY_TRACED)].psnr
        gap = top - s.scores[(DENSE_METHOD, RAY_TRACED)].psnr
        dense = top - s.scores[(DENSE, RAY_TRACED)].psnr
        verdict = "within" if gap <= tolerance else ("sampling" if dense <= tolerance else "model")
        out[s.name] = (gap, dense, verdict)
    return out


def _gtao_section(results: Results) -> str:
    """The report's section on ``gtao``'s gap to the height field ("" without ``gtao``)."""
    if DENSE not in results.rows:
        return ""
    words = {"within": f"within {GAP_DB:g} dB",
             "sampling": f"the default's sampling ({DENSE_FACTOR}x steps within {GAP_DB:g} dB)",
             "model": f"the model's ({DENSE_FACTOR}x steps also beyond {GAP_DB:g} dB)"}
    field = _height_field_name(math.inf)
    rows = [[name, f"{results.score(field, RAY_TRACED, name).psnr:.1f}",
             f"{results.score(DENSE_METHOD, RAY_TRACED, name).psnr:.1f}",
             f"{results.score(DENSE, RAY_TRACED, name).psnr:.1f}", f"{gap:+.1f}", f"{dense:+.1f}", words[verdict]]
            for name, (gap, dense, verdict) in gtao_gaps(results).items()]
    table = _markdown(["scene", f"{field} dB", f"{DENSE_METHOD} dB", f"{DENSE} dB", f"{DENSE_METHOD} gap",
                       f"{DENSE_FACTOR}x steps gap", "verdict"], rows)
    return f"""## gtao against the height field: the default's sampling or the model

`{DENSE_METHOD}` against the infinite-thickness height field, both scored against the ray-traced
reference (PSNR, dB). A gap is the height field's score less the row's (negative: the row
scores higher). `{DENSE}` is `{DENSE_METHOD}` at the same settings with {DENSE_FACTOR} times its steps
per side: a gap it closes is the default's sampling (taps too sparse to find an occluder),
a gap it keeps is the model's (a tap is its surface point, dropped beyond the radius, where
the height field counts the solid behind it; Jimenez et al. 2016, sec. 4.3).

{table}

"""


def _config_line(results: Results) -> str:
    c = results.config
    return (f"{c['width']} x {c['height']} pixels; ray-traced reference {c['rays']} rays/pixel; height field "
            f"{c['height_field_rays']} rays x {c['steps']} steps, thickness inf and {c['thickness']:g}; seed "
            f"{c['seed']}; method settings: {c['settings'] or 'defaults'}; normals: "
            f"{'the true ones' if c.get('true_normals') else 'reconstructed from depth'}")


def write_report(results: Results, path: str | Path = "docs/ACCURACY.md", command: str = "ssao-torch eval",
                 figures: dict[str, Path] | None = None) -> Path:
    """Write the accuracy report (Markdown) with the exact command that produced it.

    Args:
        results: from :func:`evaluate`; path: the file to write (parents created).
        command: the command line to cite; figures: ``{scene: PNG path}`` to link.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [s.name for s in results.scenes]
    mae_table = _markdown(
        ["MAE vs ray-traced", *names, "mean"],
        [[m, *[f"{results.score(m, RAY_TRACED, n).mae:.3f}" for n in names], f"{results.score(m, RAY_TRACED).mae:.3f}"]
         for m in (*results.rows, *results.reference_rows)])
    timing = _markdown(
        ["method", *names],
        [[m, *[f"{s.milliseconds[m]:.0f}" for s in results.scenes]] for m in results.methods])
    from ..truth.scenes import HELD_OUT

    scene_lines = "\n".join(f"- `{s.name}`{' (held out)' if s.name in HELD_OUT else ''}: {s.description}"
                             for s in results.scenes)
    figure_lines = ""
    if figures:
        figure_lines = "\n## Figures\n\n" + "\n".join(
            f"- `{name}`: [{Path(p).name}]({_relative(Path(p), path.parent)})" for name, p in figures.items()) + "\n"
    settings_words = "settings above" if results.config["settings"] else "defaults"
    normals_words = ("the scene's true normals, as a G-buffer would give them (`--true-normals`)"
                     if results.config.get("true_normals") else "normals reconstructed from depth")
    text = f"""# Accuracy against ray-traced ambient occlusion

Generated by `ssao_torch.evaluation.harness` with:

```
{command}
```

{_config_line(results)}.

Ground truth (`docs/CONVENTIONS.md`): cosine-weighted ambient visibility with binary visibility
and rays of length `radius` (0.5 scene units in every scene), ray traced against
the full mesh about each pixel's geometric normal. The *height field* references trace the
same rays against the depth buffer instead (with the same normals as the methods), with
infinite thickness (the model of GTAO) and with a finite thickness (the model of the
visibility bitmask): their score against the ray-traced reference is what no screen-space
method can recover. Every method runs at its {settings_words}, with {normals_words}.
Scores: PSNR in dB (peak 1) / mean absolute error, over the valid (non-background) pixels;
means are over scenes (of the dB values). `all-visible` is visibility 1 everywhere, the
floor; `ray-traced, seed + 1` is a second ray-traced reference, i.e. its own noise.

Scenes (those marked "held out" were never used to choose a default):

{scene_lines}

## Mean over scenes

{format_table(results)}

{mae_table}

{_gtao_section(results)}## Time per ssao() call (ms, this machine, CPU)

{timing}
{figure_lines}"""
    path.write_text(text)
    return path


def _relative(target: Path, start: Path) -> str:
    try:
        return str(target.resolve().relative_to(start.resolve()))
    except ValueError:
        return str(target)


def write_figures(results: Results, folder: str | Path) -> dict[str, Path]:
    """One PNG per scene: depth, the references and every method (top), errors against the
    ray-traced reference (bottom, signed: red = too bright, blue = too dark).

    Returns:
        ``{scene: path}``.
    """
    matplotlib = require("matplotlib", "viz")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Image = require("PIL.Image", "viz")

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for s in results.scenes:
        top = [("depth", s.depth), *[(r, s.references[r]) for r in results.references],
               *[(m, s.predictions[m]) for m in results.methods]]
        cols = len(top)
        h, w = s.depth.shape
        fig, axes = plt.subplots(2, cols, figsize=(2.2 * cols, 2 * 2.2 * h / w + 0.6), squeeze=False)
        for ax in axes.flat:
            ax.axis("off")
        truth = s.references[RAY_TRACED]
        for j, (name, image) in enumerate(top):
            ax = axes[0, j]
            if name == "depth":
                ax.imshow(np.where(s.valid, image, np.nan), cmap="viridis", interpolation="antialiased")
                ax.set_title(f"{s.name}: depth", fontsize=7)
                continue
            ax.imshow(np.where(s.valid, image, 1.0), cmap="gray", vmin=0, vmax=1, interpolation="antialiased")
            label = name if name == RAY_TRACED else f"{name}\n{s.scores[(name, RAY_TRACED)].psnr:.1f} dB"
            ax.set_title(label, fontsize=7)
            if name != RAY_TRACED:
                axes[1, j].imshow(np.where(s.valid, image - truth, 0.0), cmap="RdBu_r", vmin=-0.5, vmax=0.5,
                                  interpolation="antialiased")
                axes[1, j].set_title(f"error, MAE {s.scores[(name, RAY_TRACED)].mae:.3f}", fontsize=6)
        fig.tight_layout(pad=0.3)
        buffer = io.BytesIO()
        fig.savefig(buffer, dpi=72)
        plt.close(fig)
        path = folder / f"{s.name}.png"
        # a 256-colour octree palette keeps a figure of 11 panels well under 200 KB (and,
        # unlike median cut, keeps the greys grey)
        palette = Image.open(buffer).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE)
        palette.save(path, optimize=True)
        out[s.name] = path
    return out


# --------------------------------------------------------------------------- command line


def _names(text: str) -> list[str]:
    return [t for t in text.split(",") if t]


def _checked(allowed: tuple[str, ...], kind: str) -> Callable[[str], list[str]]:
    """An argparse ``type``: comma-separated names, each in ``allowed``, else a usage error."""
    def parse(text: str) -> list[str]:
        names = _names(text)
        unknown = [n for n in names if n not in allowed]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind} among {', '.join(allowed)}; "
                                             f"got {text!r}")
        return names
    return parse


def _setting(text: str) -> tuple[str, str, object]:
    """``METHOD.FIELD=VALUE`` -> ``(method, field, value)``: VALUE as a bool (true/false),
    None (none), an int, a float or else a string; the method and field are checked by
    :func:`_settings`."""
    name, sep, raw = text.partition("=")
    method, dot, field = name.partition(".")
    if not (sep and dot and method and field and raw):
        raise argparse.ArgumentTypeError(f"expected METHOD.FIELD=VALUE, e.g. gtao.quality=accurate; got {text!r}")
    value: object = raw
    if raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    elif raw.lower() == "none":
        value = None
    else:
        for kind in (int, float):
            try:
                value = kind(raw)
                break
            except ValueError:
                pass
    return method, field, value


def _settings(pairs: list[tuple[str, str, object]] | None,
              methods: list[str] | None = None) -> dict[str, dict] | None:
    """``--set`` values as ``{method: {field: value}}``, each checked by the method's settings
    class; a method outside ``methods`` (the ``--methods`` given, None = all) is a ValueError."""
    from ..api import make_settings

    if not pairs:
        return None
    out: dict[str, dict] = {}
    for method, field, value in pairs:
        if methods is not None and method not in methods:
            raise ValueError(f"{method}.{field} sets a method that --methods leaves out ({','.join(methods)})")
        out.setdefault(method, {})[field] = value
    for method, fields in out.items():
        make_settings(method, **fields)  # ValueError / TypeError naming the method or field
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``ssao-torch eval``."""
    from .. import METHODS
    from ..cli.checks import folder_name, positive_float, positive_int
    from ..truth.scenes import HELD_OUT, SCENES

    parser.add_argument("--methods", type=_checked(METHODS, "methods"), default=None,
                        help="comma-separated methods (default: all)")
    parser.add_argument("--scenes", type=_checked(("built-in", "held-out", "all", *SCENES, *HELD_OUT), "scenes"),
                        default=None,
                        help="comma-separated scene names or sets: built-in (the tuning scenes, default), held-out "
                             "(scenes no default was tuned on) or all")
    parser.add_argument("--height", type=positive_int, default=192, help="image height in pixels (default 192)")
    parser.add_argument("--width", type=positive_int, default=256, help="image width in pixels (default 256)")
    parser.add_argument("--rays", type=positive_int, default=256, help="ray-traced rays per pixel (default 256)")
    parser.add_argument("--height-field-rays", type=positive_int, default=64, help="height-field rays per pixel (default 64)")
    parser.add_argument("--steps", type=positive_int, default=16, help="height-field steps per ray (default 16)")
    parser.add_argument("--thickness", type=positive_float, default=0.5,
                        help="finite height-field thickness, scene units (default 0.5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the references (default 0)")
    parser.add_argument("--set", dest="settings", type=_setting, action="append", metavar="METHOD.FIELD=VALUE",
                        help="a method's setting instead of its default, e.g. gtao.quality=accurate (repeatable)")
    parser.add_argument("--out", type=folder_name, default="docs/ACCURACY.md", help="report to write (default docs/ACCURACY.md)")
    parser.add_argument("--figures", type=folder_name, default="docs/figures", help="folder of per-scene PNGs (default docs/figures)")
    parser.add_argument("--cache", type=folder_name, default=DEFAULT_CACHE, help=f"reference cache folder (default {DEFAULT_CACHE})")
    parser.add_argument("--no-cache", action="store_true", help="recompute the references, write no cache")
    parser.add_argument("--true-normals", action="store_true",
                        help="give the methods and height fields the true normals (a G-buffer's) instead of "
                             "reconstructing them from depth")


def _scene_names(names: list[str] | None) -> tuple[str, ...] | None:
    """``--scenes`` with the set names built-in, held-out and all expanded (None stays None)."""
    from ..truth.scenes import HELD_OUT, SCENES

    sets = {"built-in": SCENES, "held-out": HELD_OUT, "all": SCENES + HELD_OUT}
    return None if names is None else tuple(n for name in names for n in sets.get(name, (name,)))


def _command(args: argparse.Namespace) -> str:
    """The full command line, every option explicit, that reproduces ``args``."""
    parts = ["ssao-torch eval"]
    if args.methods is not None:
        parts.append("--methods " + ",".join(args.methods))
    if args.scenes is not None:
        parts.append("--scenes " + ",".join(args.scenes))
    parts += [f"--height {args.height}", f"--width {args.width}", f"--rays {args.rays}",
              f"--height-field-rays {args.height_field_rays}", f"--steps {args.steps}",
              f"--thickness {args.thickness:g}", f"--seed {args.seed}"]
    parts += [f"--set {m}.{f}={str(v).lower() if isinstance(v, bool) or v is None else v}"
              for m, f, v in args.settings or ()]
    if args.true_normals:
        parts.append("--true-normals")
    parts += [f"--out {args.out}", f"--figures {args.figures}"]
    return " ".join(parts)


def _output_problem(args: argparse.Namespace) -> str | None:
    """None, or why the report, the figures' folder or the cache cannot be written: checked
    before the computation, whose results would otherwise be lost at the end."""
    from ..cli.checks import file_problem, folder_problem

    return (file_problem(args.out, "--out") or folder_problem(args.figures, "--figures")
            or (None if args.no_cache else folder_problem(args.cache, "--cache")))


def main(args: argparse.Namespace) -> int:
    """Run the harness, print the tables, write the report and the figures."""
    start = time.perf_counter()
    try:
        settings = _settings(args.settings, args.methods)
    except (TypeError, ValueError) as err:
        print(f"ssao-torch eval: error: --set: {err}", file=sys.stderr)
        return 2
    problem = _output_problem(args)
    if problem:
        print(f"ssao-torch eval: error: {problem}", file=sys.stderr)
        return 2
    results = evaluate(args.methods, _scene_names(args.scenes), height=args.height, width=args.width, rays=args.rays,
                       height_field_rays=args.height_field_rays, steps=args.steps, thickness=args.thickness,
                       seed=args.seed, cache_dir=None if args.no_cache else args.cache, settings=settings,
                       true_normals=args.true_normals, log=print)
    figures = write_figures(results, args.figures)
    path = write_report(results, args.out, command=_command(args), figures=figures)
    print(format_table(results))
    print(f"wrote {path} and {len(figures)} figures to {args.figures} in {time.perf_counter() - start:.1f} s")
    return 0
