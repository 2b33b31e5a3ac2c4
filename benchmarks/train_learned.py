"""Train the weights of method ``"learned"`` from scratch and write docs/LEARNED.md.

    OMP_NUM_THREADS=1 python -m benchmarks.train_learned

Data: generated scenes only (:func:`ssao_torch.truth.generator.generated_sample`), training
seeds ``TRAIN_SEEDS`` (``--wide N`` adds N scenes of the generator's training-only ``"wide"``
draw) and a disjoint validation split ``VAL_SEEDS`` of the base draw that picks the epoch
whose weights ship; the built-in and held-out scenes are used for neither (they score the
method, ``ssao-torch eval``). Samples are traced once and cached under ``.cache/learned``.
The features of :func:`ssao_torch.methods.learned.learned_features` (its ``gtao`` prior
included) have no parameters, so they are computed once per sample (normals reconstructed
from depth, as the method sees them by default) and cached there in float16, under a name
that hashes the feature code; only the network is trained: Adam on a loss (``--loss``, :data:`LOSSES`: the mean squared
error over valid pixels, or the mean over images of its logarithm) of a random ``CROP``
window per batch, a cosine learning-rate schedule,
every random draw from ``--seed`` (two runs give the same weights). Half the batches are
mirrored left to right: the mirror of a view is another valid view (:func:`mirrored`), whose
features are computed from the mirrored depth and cached like the others, since the features
are not mirror-symmetric (the kernel's taps and the prior's slices are not), and flipping the
feature images would show the network inputs that no depth buffer gives.

Writes ``src/ssao_torch/methods/learned_weights.pt``, docs/LEARNED.md and (with matplotlib)
docs/figures/learned_curve.png; then scores the shipped weights (``--score-only`` does only
this, rewriting the report's last section): the harness's PSNR against the ray tracer on the
built-in and held-out scenes at 192 x 256, next to ``gtao``, and the time of one call at
512 x 512 on one thread (CPU time) against ``gtao``'s default.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import inspect
import math
import time
from pathlib import Path

import torch

from ssao_torch.batch.io import atomic_write
from ssao_torch.camera import valid_mask
from ssao_torch.frame import build_frame
from ssao_torch.methods import learned
from ssao_torch.methods.learned import WEIGHTS_FILE, LearnedNet, learned_features
from ssao_torch.truth.generator import DRAW_VERSIONS, generated_sample

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / ".cache" / "learned"
REPORT = ROOT / "docs" / "LEARNED.md"
FIGURE = ROOT / "docs" / "figures" / "learned_curve.png"

#: training and validation scene seeds (disjoint; no built-in or held-out scene is generated)
TRAIN_SEEDS = range(1000, 1400)
VAL_SEEDS = range(5000, 5048)
#: sample size (rows, columns), reference rays per pixel of the training and of the validation split
SIZE, RAYS, VAL_RAYS = (128, 160), 64, 128
#: training crops (rows, columns): each batch is a random window of its images
CROP = (64, 80)


def mirrored(depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The same views seen in a mirror: the columns reversed and the camera's x axis negated.

    Pixel centres lie at integer coordinates (docs/CONVENTIONS.md), so column ``u`` becomes
    ``W - 1 - u``: the principal point ``cx`` becomes ``W - 1 - cx`` and the skew changes
    sign. Every back-projected point is then the original's with ``x`` negated, so the
    mirrored scene's ray-traced visibility is the original's, flipped (the reference of the
    mirrored view needs no new tracing).

    Args:
        depth: ``(..., H, W)`` depth buffer; K: ``(..., 3, 3)`` intrinsics in pixels.

    Returns:
        ``(depth, K)`` of the mirrored views, the same shapes.
    """
    K = K.clone()
    K[..., 0, 1] = -K[..., 0, 1]
    K[..., 0, 2] = (depth.shape[-1] - 1) - K[..., 0, 2]
    return depth.flip(-1), K


@functools.lru_cache(maxsize=1)
def _feature_code() -> str:
    """The source of the code that computes the features (part of every cache key), read once."""
    return "".join(inspect.getsource(f) for f in (learned.learned_features, learned.prior_visibility,
                                                  learned.learned_kernel, mirrored))


def _features_path(seed: int, rays: int, mirror: bool, draw: str = "base") -> Path:
    """Cache file of one sample's features: its name hashes the sample's arguments and the feature code."""
    tag = "" if draw == "base" else f"{draw}-"  # the base draw's files keep their names
    key = f"{tag}{seed}-{SIZE}-{rays}-{DRAW_VERSIONS[draw]}-{learned.SAMPLES}-{learned.PRIOR}-{mirror}-{_feature_code()}".encode()
    return CACHE / f"features-{tag}{seed}-{hashlib.sha256(key).hexdigest()[:16]}.pt"


def sample_features(depth: torch.Tensor, K: torch.Tensor, radius: float) -> torch.Tensor:
    """:func:`~ssao_torch.methods.learned.learned_features` of one view (normals reconstructed from depth).

    Args:
        depth: ``(1, 1, H, W)``; K: ``(3, 3)``; radius: in scene units.

    Returns:
        ``(1, FEATURES, H, W)`` float32.
    """
    with torch.no_grad():
        return learned_features(build_frame(depth, K.unsqueeze(0)), torch.tensor([radius], dtype=torch.float32))


def _cached_features(seed: int, rays: int, mirror: bool, depth: torch.Tensor, K: torch.Tensor, radius: float,
                     draw: str = "base") -> torch.Tensor:
    """:func:`sample_features` in float16 (they lie in [-1, 1]), read from or written to the cache."""
    path = _features_path(seed, rays, mirror, draw)
    if path.is_file():
        return torch.load(path, weights_only=True)
    feats = sample_features(*(mirrored(depth, K) if mirror else (depth, K)), radius).half()
    atomic_write(path, lambda f: torch.save(feats, f))  # a killed run never leaves a truncated file
    return feats


def load_split(seeds: range, rays: int, mirror: bool = False, draw: str = "base") -> tuple[torch.Tensor, ...]:
    """Features, reference and valid mask of the samples of ``seeds`` (traced and computed on first use).

    Features are kept in float16 (they lie in [-1, 1]) and cached next to the samples.

    Args:
        seeds: the scenes; rays: reference rays per pixel; mirror: also return the
            features of the :func:`mirrored` views; draw: the generator's scene distribution
            (``generated_sample``'s ``draw``).

    Returns:
        ``(N, FEATURES, H, W)`` float16 features, ``(N, 1, H, W)`` visibility, ``(N, 1, H, W)``
        bool; with ``mirror`` then the mirrored views' features (the same shape; their
        visibility and mask are the first ones flipped left to right).
    """
    feats, mirror_feats, targets, masks = [], [], [], []
    for seed in seeds:
        s = generated_sample(seed, *SIZE, rays=rays, cache_dir=CACHE, draw=draw)
        feats.append(_cached_features(seed, rays, False, s.depth, s.K, s.radius, draw))
        if mirror:
            mirror_feats.append(_cached_features(seed, rays, True, s.depth, s.K, s.radius, draw))
        targets.append(s.visibility)
        masks.append(valid_mask(s.depth))
    split = (torch.cat(feats), torch.cat(targets), torch.cat(masks))
    return (*split, torch.cat(mirror_feats)) if mirror else split


def psnr(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> float:
    """Mean over images of the PSNR (dB, peak 1) over each image's valid pixels."""
    err = ((pred - target) ** 2 * valid).flatten(1).sum(1) / valid.flatten(1).sum(1).clamp_min(1)
    return float((-10.0 * torch.log10(err.clamp_min(1e-10))).mean())


#: training losses (``--loss``): ``mse`` is the mean squared error over the batch's valid pixels;
#: ``log`` is the mean over its images of ``10 log10`` of each image's mean squared error (the
#: negated PSNR that :func:`psnr` averages), floored at :data:`LOG_FLOOR`
LOSSES = ("mse", "log")
#: per-image mean squared error added inside the ``log`` loss's logarithm (a 50 dB floor), so a
#: crop that the network already fits, or one without valid pixels, gives no huge weight
LOG_FLOOR = 1e-5


def batch_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, loss: str) -> torch.Tensor:
    """The training loss of one batch (see :data:`LOSSES`).

    Args:
        pred, target: ``(B, 1, H, W)`` visibility; valid: ``(B, 1, H, W)`` bool; loss: one of :data:`LOSSES`.

    Returns:
        a scalar tensor.
    """
    err = (pred - target) ** 2 * valid
    if loss == "mse":
        return err.sum() / valid.sum().clamp_min(1)
    if loss == "log":
        per_image = err.flatten(1).sum(1) / valid.flatten(1).sum(1).clamp_min(1)
        return (10.0 * torch.log10(per_image + LOG_FLOOR)).mean()
    raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")


def evaluate(net: LearnedNet, feats, targets, masks) -> float:
    with torch.no_grad():
        pred = torch.cat([net(feats[i:i + 16].float()) for i in range(0, len(feats), 16)])
    return psnr(pred, targets, masks)


def train(args) -> dict:
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    train_x, train_y, train_m, mirror_x = load_split(TRAIN_SEEDS[:args.train], RAYS, mirror=True)
    if args.wide:  # the wide draw's scenes after the base ones (the same seeds, another stream)
        wide = load_split(range(TRAIN_SEEDS.start, TRAIN_SEEDS.start + args.wide), RAYS, mirror=True, draw="wide")
        train_x, train_y, train_m, mirror_x = (torch.cat(pair) for pair in zip((train_x, train_y, train_m, mirror_x), wide))
    val_x, val_y, val_m = load_split(VAL_SEEDS, VAL_RAYS)
    data_s = time.perf_counter() - t0
    net = LearnedNet(coarse=args.coarse)
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    steps_per_epoch = math.ceil(len(train_x) / args.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.epochs * steps_per_epoch)
    g = torch.Generator().manual_seed(args.seed)
    curve, best = [], (-math.inf, None, 0)
    t1 = time.perf_counter()
    for epoch in range(1, args.epochs + 1):
        order = torch.randperm(len(train_x), generator=g)
        total = 0.0
        for i in range(0, len(order), args.batch):
            idx = order[i:i + args.batch]
            top = int(torch.randint(SIZE[0] - CROP[0] + 1, (), generator=g))
            left = int(torch.randint(SIZE[1] - CROP[1] + 1, (), generator=g))
            window = (slice(None), slice(None), slice(top, top + CROP[0]), slice(left, left + CROP[1]))
            x, y, m = train_x[idx], train_y[idx], train_m[idx]
            if torch.rand((), generator=g) < 0.5:  # the mirrored views (see the module docstring)
                x, y, m = mirror_x[idx], y.flip(-1), m.flip(-1)
            x, y, m = x[window].float(), y[window], m[window]
            pred = net(x)
            loss = batch_loss(pred, y, m, args.loss)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(batch_loss(pred.detach(), y, m, "mse")) * len(idx)  # the curve's train PSNR
        val = evaluate(net, val_x, val_y, val_m)
        train_psnr = -10.0 * math.log10(max(total / len(train_x), 1e-10))
        curve.append((epoch, train_psnr, val, time.perf_counter() - t1))
        print(f"epoch {epoch:3d}  train {train_psnr:6.2f} dB  val {val:6.2f} dB  {curve[-1][3]:6.0f} s", flush=True)
        if val > best[0]:
            best = (val, {k: v.clone() for k, v in net.state_dict().items()}, epoch)
        if time.perf_counter() - t1 > args.minutes * 60:
            print(f"stopping after {args.minutes} minutes", flush=True)
            break
    return dict(params=params, curve=curve, best=best, data_s=data_s, train_s=time.perf_counter() - t1,
                n_train=len(train_x), n_val=len(val_x), net=net)


def write_report(args, result: dict) -> None:
    val, state, epoch = result["best"]
    lines = [
        "# Method \"learned\": training",
        "",
        "Written by `OMP_NUM_THREADS=1 python -m benchmarks.train_learned` "
        f"(`--seed {args.seed} --epochs {args.epochs} --train {args.train} --wide {args.wide} --batch {args.batch} "
        f"--lr {args.lr} --loss {args.loss} --coarse {args.coarse}`).",
        "The method is described in `src/ssao_torch/methods/learned.py`; its scores against the ray tracer "
        "on the built-in and held-out scenes are in the harness's reports.",
        "",
        "## Data",
        "",
        f"- training: {args.train} generated scenes, seeds {TRAIN_SEEDS.start}..{TRAIN_SEEDS.start + args.train - 1} "
        f"of `ssao_torch.truth.generator.generated_sample`"
        + (f", and {args.wide} of its `draw=\"wide\"`, seeds {TRAIN_SEEDS.start}..{TRAIN_SEEDS.start + args.wide - 1}"
           if args.wide else "")
        + f", {SIZE[0]} x {SIZE[1]} pixels, {RAYS} rays per pixel; "
        f"each batch is a random {CROP[0]} x {CROP[1]} window of its images, and half the batches are the mirrored "
        "views (`mirrored`: columns reversed, features computed from the mirrored depth);",
        f"- validation (picks the epoch): {result['n_val']} generated scenes, seeds {VAL_SEEDS.start}..{VAL_SEEDS.stop - 1}, "
        f"same size, {VAL_RAYS} rays per pixel (whole images);",
        "- no built-in or held-out scene is used for training or model selection.",
        "",
        "## Network",
        "",
        f"- `LearnedNet(coarse={args.coarse})`: {result['params']} parameters; weights file "
        f"`src/ssao_torch/methods/{WEIGHTS_FILE.name}` ({WEIGHTS_FILE.stat().st_size} bytes).",
        f"- Adam, learning rate {args.lr} with a cosine schedule, batches of {args.batch} images, loss `{args.loss}` "
        + ("(mean squared error over the batch's valid pixels)." if args.loss == "mse" else
           "(mean over the batch's images of 10 log10 of each image's mean squared error over its valid pixels)."),
        "",
        "## Training curve",
        "",
        f"PSNR in dB (peak 1) over valid pixels; the shipped weights are epoch {epoch} (best validation, {val:.2f} dB). "
        "train: the PSNR of the mean squared error pooled over the epoch's training windows, which the worst "
        "windows dominate (with the wide draw, its far and grazing views); validation: the mean over its scenes "
        "of each scene's PSNR, the harness's measure.",
        "",
        "| epoch | train | validation | seconds |",
        "|---:|---:|---:|---:|",
    ]
    lines += [f"| {e} | {t:.2f} | {v:.2f} | {s:.0f} |" for e, t, v, s in result["curve"]]
    lines += ["", f"Wall time: data (trace or cache read, features) {result['data_s']:.0f} s, "
              f"training {result['train_s']:.0f} s.", ""]
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(5, 3.2))
        e = [c[0] for c in result["curve"]]
        ax.plot(e, [c[1] for c in result["curve"]], label="train")
        ax.plot(e, [c[2] for c in result["curve"]], label="validation")
        ax.set_xlabel("epoch")
        ax.set_ylabel("PSNR (dB)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(FIGURE, dpi=100)
        plt.close(fig)
        lines += [f"![training curve](figures/{FIGURE.name})", ""]
    except ImportError:
        pass
    REPORT.write_text("\n".join(lines))


SCORE_HEADING = "## Scores"
#: methods scored next to ``learned``
COMPARED = ("gtao", "hemisphere")


def _time_at_512(methods: tuple[str, ...], repeats: int = 3) -> dict[str, float]:
    """Least CPU time (ms) of one :func:`ssao_torch.ssao` call at 512 x 512 on the first built-in scene, one thread.

    The process's CPU time (:func:`time.process_time`), not wall time: on one thread it is the
    call's compute time, which the other processes of a shared machine do not inflate; the
    methods alternate, so a change of the machine's state reaches them alike.
    """
    from ssao_torch import ssao
    from ssao_torch.truth.scenes import SCENES, load_scene, scene_views

    scene = load_scene(SCENES[0])
    depth, K, _ = scene_views(scene, 512, 512)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    best = dict.fromkeys(methods, math.inf)
    try:
        with torch.no_grad():
            for _ in range(repeats):
                for method in methods:
                    t0 = time.process_time()
                    ssao(depth, K, method=method, radius=scene.radius)
                    best[method] = min(best[method], time.process_time() - t0)
    finally:
        torch.set_num_threads(threads)
    return {m: 1e3 * t for m, t in best.items()}


def score() -> None:
    """Rewrite the report's scores section (see the module docstring)."""
    from ssao_torch.evaluation.harness import RAY_TRACED, evaluate
    from ssao_torch.truth.scenes import HELD_OUT, SCENES

    methods = ("learned", *COMPARED)
    lines = [SCORE_HEADING, "",
             "PSNR (dB) against the ray-traced reference at 192 x 256 (`ssao_torch.evaluation.harness.evaluate`, "
             "its default rays and cached references), normals reconstructed from depth.", ""]
    from ssao_torch import ssao

    val = {m: 0.0 for m in methods}
    for seed in VAL_SEEDS:
        s = generated_sample(seed, *SIZE, rays=VAL_RAYS, cache_dir=CACHE)
        for m in methods:
            val[m] += psnr(ssao(s.depth, s.K, method=m, radius=s.radius), s.visibility, s.depth > 0) / len(VAL_SEEDS)
    lines += [f"On the validation split ({len(VAL_SEEDS)} generated scenes, {SIZE[0]} x {SIZE[1]}, mean over scenes): "
              + ", ".join(f"`{m}` {v:.2f}" for m, v in val.items()) + ".", ""]
    for title, scenes in (("built-in", SCENES), ("held-out", HELD_OUT)):
        results = evaluate(methods=list(methods), scenes=list(scenes))
        lines += [f"### {title} scenes", "", "| scene | " + " | ".join(methods) + " |",
                  "|---|" + "---:|" * len(methods)]
        means = {m: 0.0 for m in methods}
        for r in results.scenes:
            row = [r.scores[(m, RAY_TRACED)].psnr for m in methods]
            for m, v in zip(methods, row):
                means[m] += v / len(results.scenes)
            lines.append(f"| {r.name} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
        lines += ["| **mean** | " + " | ".join(f"**{means[m]:.2f}**" for m in methods) + " |", ""]
    lines += [f"### At the training size ({SIZE[0]} x {SIZE[1]})", "",
              "Mean PSNR (dB) of the same scenes rendered and traced at the training data's size: the gap to "
              "192 x 256 shows how much the score depends on the resolution.", "",
              "| scenes | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for title, scenes in (("built-in", SCENES), ("held-out", HELD_OUT)):
        results = evaluate(methods=list(methods), scenes=list(scenes), height=SIZE[0], width=SIZE[1])
        means = [sum(r.scores[(m, RAY_TRACED)].psnr for r in results.scenes) / len(results.scenes) for m in methods]
        lines.append(f"| {title} | " + " | ".join(f"{v:.2f}" for v in means) + " |")
    lines.append("")
    times = _time_at_512(("learned", "gtao"))
    lines += ["### Time", "",
              "Least CPU time of 3 calls at 512 x 512 on one thread (the first built-in scene), alternating, in the same run: "
              + ", ".join(f"`{m}` {t:.0f} ms" for m, t in times.items())
              + f" (ratio {times['learned'] / times['gtao']:.2f}).", ""]
    text = REPORT.read_text() if REPORT.is_file() else ""
    head = text.split(SCORE_HEADING)[0].rstrip("\n")
    REPORT.write_text(head + "\n\n" + "\n".join(lines))
    print("\n".join(lines))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=14)
    parser.add_argument("--train", type=int, default=400, help="training scenes (from the first seed)")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--wide", type=int, default=400,
                        help="training scenes of the generator's wide draw, added to --train (from the first seed)")
    parser.add_argument("--coarse", type=int, default=0,
                        help="channels of the network's coarse branch (LearnedNet; default 0: none, as shipped)")
    parser.add_argument("--loss", choices=LOSSES, default="log", help="training loss (LOSSES)")
    parser.add_argument("--minutes", type=float, default=45.0, help="stop after this much training wall time")
    parser.add_argument("--no-write", action="store_true", help="train and print only")
    parser.add_argument("--score-only", action="store_true", help="only score the shipped weights")
    args = parser.parse_args(argv)
    if args.score_only:
        score()
        return
    result = train(args)
    if args.no_write:
        return
    _, state, _ = result["best"]
    net = result["net"]
    torch.save({"state_dict": state, "hidden": net.hidden, "context": net.context, "coarse": net.coarse}, WEIGHTS_FILE)
    write_report(args, result)
    print(f"wrote {WEIGHTS_FILE} and {REPORT}")
    score()


if __name__ == "__main__":
    main()
