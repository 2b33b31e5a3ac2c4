"""The training-scene generator: deterministic, varied, usable views, cached, apart from the
built-in and held-out scenes."""

import numpy as np
import pytest
import torch
import trimesh

from ssao_torch.truth import generator, scenes
from ssao_torch.truth.generator import generated_sample, random_scene, view_is_usable
from ssao_torch.truth.scenes import HELD_OUT, SCENES, Scene, look_at

H, W, RAYS = 24, 32, 16


def _same_scene(a: Scene, b: Scene) -> bool:
    return (a.name == b.name and np.array_equal(a.mesh.vertices, b.mesh.vertices)
            and np.array_equal(a.mesh.faces, b.mesh.faces) and np.array_equal(a.pose, b.pose)
            and a.fov_degrees == b.fov_degrees and a.radius == b.radius)


class TestRandomScene:
    def test_same_seed_same_mesh_camera_and_radius(self):
        assert _same_scene(random_scene(5), random_scene(5))

    def test_seeds_differ(self):
        a, b = random_scene(0), random_scene(1)
        assert not np.array_equal(a.pose, b.pose) and a.radius != b.radius
        assert len(a.mesh.faces) != len(b.mesh.faces) or not np.array_equal(a.mesh.vertices, b.mesh.vertices)
        depth_a, depth_b = scenes.scene_views(a, H, W)[0], scenes.scene_views(b, H, W)[0]
        assert (depth_a - depth_b).abs().max() > 0.1

    def test_many_kinds_scales_and_fields_of_view(self):
        drawn = [random_scene(seed) for seed in range(6)]
        kinds = set()
        for scene in drawn:
            kinds |= {kind for kind in generator.KINDS if kind in scene.description}
        assert len(kinds) >= 6
        radii = [scene.radius for scene in drawn]
        assert max(radii) / min(radii) > 3  # scale and radius vary
        assert max(s.fov_degrees for s in drawn) - min(s.fov_degrees for s in drawn) > 10

    def test_names_never_collide_with_built_in_or_held_out(self):
        names = {random_scene(seed).name for seed in range(3)} | {f"generated-{seed}" for seed in range(1000)}
        assert not names & set(SCENES + HELD_OUT)
        with pytest.raises(ValueError, match="scene must be one of"):
            scenes.load_scene("generated-0")

    def test_never_builds_a_built_in_or_held_out_scene(self, monkeypatch):
        def forbidden(*args, **kwargs):
            raise AssertionError("the generator drew a built-in or held-out scene")

        monkeypatch.setattr(scenes, "load_scene", forbidden)
        for table in (scenes._BUILDERS, scenes._HELD_OUT_BUILDERS):
            for name, (_, description) in list(table.items()):
                monkeypatch.setitem(table, name, (forbidden, description))
        assert random_scene(2).name == "generated-2"

    @pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
    def test_rejects_bad_seeds(self, seed):
        with pytest.raises(ValueError, match="seed must be an int >= 0"):
            random_scene(seed)


class TestUsableView:
    def _room(self) -> trimesh.Trimesh:
        floor = trimesh.creation.box((10.0, 10.0, 0.2))
        floor.apply_translation((0, 0, -0.1))
        box = trimesh.creation.box((1.0, 1.0, 1.0))
        box.apply_translation((0, 0, 0.5))
        return scenes.merge_parts([floor, box])

    def _scene(self, eye, target) -> Scene:
        return Scene("test", self._room(), look_at(eye, target), 60.0, 1.0, "a box on a floor")

    def test_a_box_on_a_floor_is_usable(self):
        assert view_is_usable(self._scene((0.0, -3.0, 2.0), (0.0, 0.0, 0.3)))

    def test_sky_inside_a_part_and_nothing_to_occlude_are_not(self):
        assert not view_is_usable(self._scene((0.0, -3.0, 0.5), (0.0, -4.0, 5.0)))  # mostly sky
        assert not view_is_usable(self._scene((0.0, 0.0, 0.5), (0.0, 0.3, 0.5)))  # inside the box
        assert not view_is_usable(self._scene((4.0, -4.0, 1.0), (4.5, -4.5, 0.0)))  # open floor only


class TestGeneratedSample:
    @pytest.mark.parametrize("seed", range(4))
    def test_views_are_valid_and_occluded(self, seed):
        sample = generated_sample(seed, H, W, rays=RAYS)
        valid = sample.depth > 0
        assert sample.depth.shape == (1, 1, H, W) and sample.normals.shape == (1, 3, H, W)
        assert sample.visibility.shape == (1, 1, H, W) and sample.K.shape == (3, 3)
        assert valid.float().mean() >= 0.4
        assert torch.isfinite(sample.depth).all() and torch.isfinite(sample.visibility).all()
        assert bool((sample.visibility >= 0).all() and (sample.visibility <= 1).all())
        assert bool((sample.visibility[~valid] == 1).all())
        norms = sample.normals.norm(dim=1, keepdim=True)[valid]
        assert torch.allclose(norms, torch.ones_like(norms), atol=1e-5)
        vis = sample.visibility[valid]
        assert vis.mean() < 0.99 and vis.min() < 0.75  # something to learn

    def test_cache_returns_the_same_arrays(self, tmp_path, monkeypatch):
        first = generated_sample(3, H, W, rays=RAYS, cache_dir=tmp_path)
        assert len(list(tmp_path.glob("generated-3-*.npz"))) == 1

        def traced_again(*args, **kwargs):
            raise AssertionError("rendered again instead of read from the cache")

        monkeypatch.setattr(generator, "_render", traced_again)
        second = generated_sample(3, H, W, rays=RAYS, cache_dir=tmp_path)
        assert second.name == first.name == "generated-3" and second.radius == first.radius
        for field in ("depth", "K", "normals", "visibility"):
            assert torch.equal(getattr(first, field), getattr(second, field)), field
        with pytest.raises(AssertionError, match="rendered again"):  # another setting is another file
            generated_sample(3, H, W, rays=RAYS + 1, cache_dir=tmp_path)

    def test_cached_equals_uncached(self, tmp_path):
        cached = generated_sample(1, H, W, rays=RAYS, cache_dir=tmp_path)
        fresh = generated_sample(1, H, W, rays=RAYS)
        assert torch.equal(cached.visibility, fresh.visibility) and torch.equal(cached.depth, fresh.depth)


class TestWideDraw:
    """The training-only ``"wide"`` draw: another stream, height fields, concave kinds and grazing to far cameras."""

    def test_same_seed_same_scene_and_another_stream_than_base(self):
        a, b = random_scene(7, "wide"), random_scene(7, "wide")
        assert _same_scene(a, b) and a.name == "generated-wide-7"
        base = random_scene(7)
        assert base.name == "generated-7" and not np.array_equal(base.pose, a.pose)

    def test_height_fields_concave_kinds_and_camera_heights(self):
        drawn = [random_scene(seed, "wide") for seed in range(12)]
        kinds = {kind for scene in drawn for kind in ("pit", "room", "vessel") if kind in scene.description}
        assert kinds == {"pit", "room", "vessel"}
        # the ground: the flat floor (0.2 thick) or a height field (its base 1.5 below), in layout units
        lowest = [scene.mesh.bounds[0, 2] / float(scene.description.rsplit("scale ", 1)[1]) for scene in drawn]
        assert min(lowest) < -1.0 and max(lowest) > -0.3
        # eye heights relative to the distance to what it looks at: grazing and steep views
        pitches = [float(np.degrees(np.arcsin(-scene.pose[2, 2]))) for scene in drawn]  # camera z axis's drop
        assert min(pitches) < 5 and max(pitches) > 30

    def test_sample_cached_under_its_own_name(self, tmp_path):
        wide = generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path, draw="wide")
        base = generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path)
        assert wide.name == "generated-wide-2" and base.name == "generated-2"
        assert len(list(tmp_path.glob("generated-wide-2-*.npz"))) == 1 and len(list(tmp_path.glob("generated-2-*.npz"))) == 1
        assert not torch.equal(wide.depth, base.depth)
        assert float((wide.depth > 0).float().mean()) >= generator.MIN_VALID * 0.8

    def test_vessels_are_open_closed_solids_with_a_ball_inside(self):
        rng = np.random.default_rng(4)
        drawn = [generator._vessel(rng) for _ in range(16)]
        assert {len(pieces) for pieces in drawn} == {1, 2}  # with and without a ball
        for pieces in drawn:
            shell = pieces[0]
            assert shell.is_watertight and shell.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
            # open: a ray straight down the axis enters at the inner bottom, not at the rim's height
            hit = trimesh.ray.ray_triangle.RayMeshIntersector(shell).intersects_location(
                [[0.0, 0.0, 5.0]], [[0.0, 0.0, -1.0]])[0]
            assert hit[:, 2].max() < 0.1 < shell.bounds[1, 2]
            if len(pieces) == 2:  # the ball rests on the inner bottom, inside the rim
                ball = pieces[1]
                assert ball.is_watertight and ball.bounds[0, 2] == pytest.approx(hit[:, 2].max(), abs=1e-6)
                assert ball.bounds[1, :2].max() < shell.bounds[1, :2].max()

    def test_cache_keys_hold_each_draws_version(self, tmp_path, monkeypatch):
        # bumping the wide draw's version re-renders its samples and leaves the base draw's files alone
        generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path, draw="wide")
        generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path)
        monkeypatch.setitem(generator.DRAW_VERSIONS, "wide", generator.DRAW_VERSIONS["wide"] + 1)

        def traced_again(seed, *args, **kwargs):
            raise AssertionError(f"rendered again: {args[-1] if args else kwargs}")

        monkeypatch.setattr(generator, "_render", traced_again)
        assert generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path).name == "generated-2"
        with pytest.raises(AssertionError, match="rendered again"):
            generated_sample(2, H, W, rays=RAYS, cache_dir=tmp_path, draw="wide")

    @pytest.mark.parametrize("draw", ["", "Wide", None])
    def test_rejects_bad_draws(self, draw):
        with pytest.raises(ValueError, match="draw must be one of"):
            random_scene(1, draw)
        with pytest.raises(ValueError, match="draw must be one of"):
            generated_sample(1, H, W, rays=RAYS, draw=draw)
