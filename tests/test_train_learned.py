"""The training of method "learned" (benchmarks.train_learned): its mirrored views are exact."""

from __future__ import annotations

import pytest
import torch

from benchmarks import train_learned
from benchmarks.train_learned import load_split, mirrored, sample_features
from ssao_torch.frame import build_frame
from ssao_torch.methods.learned import FEATURES, SAMPLES
from ssao_torch.truth.generator import generated_sample

X_NEGATED = torch.tensor([-1.0, 1.0, 1.0]).view(1, 3, 1, 1)
#: the mirror's signs of the normal's features and of its cosine to the eye (which follow the taps')
X_OR_FACING = torch.tensor([-1.0, 1.0, 1.0, 1.0]).view(1, 4, 1, 1)
#: pixels off the image's edge: there the normals' one-sided differences have one side only
INNER = (..., slice(1, -1), slice(1, -1))


def test_mirrored_view_is_the_scene_in_a_mirror():
    # an off-centre principal point and a skew: a mirror that ignored either would move the points
    s = generated_sample(5000, 24, 32, rays=4)
    K = s.K.clone()
    K[0, 1], K[0, 2], K[1, 2] = 0.3, 12.25, 10.5
    depth, K2 = mirrored(s.depth, K)
    a, b = build_frame(s.depth, K.unsqueeze(0)), build_frame(depth, K2.unsqueeze(0))
    torch.testing.assert_close(b.points, (a.points * X_NEGATED).flip(-1))
    torch.testing.assert_close(b.normals[INNER], (a.normals * X_NEGATED).flip(-1)[INNER])
    torch.testing.assert_close(mirrored(depth, K2)[1], K)


def test_training_mirrors_views_not_feature_images(monkeypatch, tmp_path):
    # the flipped batches' features are those of the mirrored view: its per-pixel geometry (the
    # normal, x negated, and its cosine to the eye) is the original's flipped, and every feature
    # is what the method computes from that view's depth
    monkeypatch.setattr(train_learned, "SIZE", (24, 32))
    monkeypatch.setattr(train_learned, "CACHE", tmp_path)
    feats, vis, mask, mirror_feats = load_split(range(5000, 5002), 4, mirror=True)
    assert feats.shape == mirror_feats.shape == (2, FEATURES, 24, 32) and feats.dtype == torch.float16
    for i, seed in enumerate((5000, 5001)):
        s = generated_sample(seed, 24, 32, rays=4, cache_dir=tmp_path)
        torch.testing.assert_close(mirror_feats[i:i + 1], sample_features(*mirrored(s.depth, s.K), s.radius).half())
        torch.testing.assert_close(vis[i:i + 1], s.visibility)
    # the normal with x negated, not the normal flipped as an image: the same on all but the few
    # pixels where the reconstruction's one-sided differences tie (a silhouette), which the mirror
    # breaks the other way
    valid = mask.flip(-1)[INNER].expand(-1, 4, -1, -1)
    same = (mirror_feats[:, 3 * SAMPLES:3 * SAMPLES + 4].float()[INNER]
            - (feats[:, 3 * SAMPLES:3 * SAMPLES + 4].float() * X_OR_FACING).flip(-1)[INNER]).abs() < 2e-3
    assert float(same[valid].float().mean()) > 0.98
    # the cache returns the same tensors (mirrored and not under different names)
    again = load_split(range(5000, 5002), 4, mirror=True)
    torch.testing.assert_close(again[3], mirror_feats, atol=0, rtol=0)
    assert len(list(tmp_path.glob("features-*.pt"))) == 4


def test_log_loss_is_the_negated_mean_psnr_and_mse_pools_pixels():
    g = torch.Generator().manual_seed(0)
    target = torch.rand(3, 1, 8, 10, generator=g)
    pred = (target + 0.05 * torch.randn(3, 1, 8, 10, generator=g)).requires_grad_()
    valid = torch.rand(3, 1, 8, 10, generator=g) < 0.7
    valid[2, :, :4] = False  # images with different valid counts: the two losses weigh them differently
    log = train_learned.batch_loss(pred, target, valid, "log")
    torch.testing.assert_close(-float(log.detach()), train_learned.psnr(pred.detach(), target, valid), atol=0.02, rtol=0)
    mse = train_learned.batch_loss(pred, target, valid, "mse")
    torch.testing.assert_close(mse, ((pred - target) ** 2)[valid].mean())
    log.backward()
    assert torch.isfinite(pred.grad).all() and bool((pred.grad[~valid] == 0).all())
    with pytest.raises(ValueError, match="loss must be one of"):
        train_learned.batch_loss(pred, target, valid, "l1")
