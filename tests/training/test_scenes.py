"""Scene synthesis: asked occlusion is achieved, masks are consistent, poses are where they should be."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from service.geometry import project
from training.augment_image import NO_AUGMENT
from training.backgrounds import AppearancePool
from training.demo_objects import demo_mesh_path
from training.mesh import load_mesh
from training.occluders import occluder_meshes
from training.scenes import (
    SceneConfig,
    SceneError,
    SceneSynthesizer,
    sample_rotation,
    shift_mask,
    translation_through_pixel,
)

SMALL = {"width": 160, "height": 120, "intrinsics": (143.1, 143.4, 81.3, 60.5), "distance_mm": (300.0, 450.0)}


@pytest.fixture(scope="module")
def pool() -> AppearancePool:
    return AppearancePool.load("train")


def _synth(pool: AppearancePool, **kw: object) -> Iterator[SceneSynthesizer]:
    cfg = SceneConfig(**SMALL, **kw)  # type: ignore[arg-type]
    syn = SceneSynthesizer(cfg, load_mesh(demo_mesh_path("duck")), occluder_meshes(pool), pool)
    yield syn
    syn.release()


@pytest.mark.parametrize(("kind", "occlusion"), [("shapes", (0.2, 0.4)), ("objects", (0.3, 0.6)), ("both", (0.1, 0.3))])
def test_achieved_occlusion_is_in_the_asked_range(
    pool: AppearancePool, kind: str, occlusion: tuple[float, float]
) -> None:
    for syn in _synth(pool, occlusion=occlusion, occluders=kind):
        for i in range(4):
            s = syn.sample(np.random.default_rng([1, i]))
            assert not np.any(s.mask_visib & ~s.mask)
            occl = 1.0 - np.count_nonzero(s.mask_visib) / np.count_nonzero(s.mask)
            assert occl == pytest.approx(s.occlusion)
            assert occlusion[0] <= occl <= occlusion[1]


def test_no_occlusion_leaves_the_whole_silhouette_visible(pool: AppearancePool) -> None:
    for syn in _synth(pool, occlusion=(0.0, 0.0), max_distractors=3, with_depth=True):
        for i in range(3):
            s = syn.sample(np.random.default_rng([2, i]))
            np.testing.assert_array_equal(s.mask_visib, s.mask)
            assert s.occlusion == 0.0
            assert s.depth_mm is not None
            z = s.depth_mm[s.mask]
            r = syn.target_radius
            assert np.all(z > s.t_m2c[2] - r)
            assert np.all(z < s.t_m2c[2] + r)


def test_pose_follows_the_config(pool: AppearancePool) -> None:
    for syn in _synth(pool, augment=NO_AUGMENT):
        cfg = syn.config
        for i in range(5):
            s = syn.sample(np.random.default_rng([3, i]))
            assert cfg.distance_mm[0] <= np.linalg.norm(s.t_m2c) <= cfg.distance_mm[1]
            np.testing.assert_allclose(s.R_m2c @ s.R_m2c.T, np.eye(3), atol=1e-9)
            (uv,) = project(np.zeros((1, 3)), s.K, s.R_m2c, s.t_m2c)
            margin = cfg.margin_frac * min(cfg.width, cfg.height)
            assert margin <= uv[0] <= cfg.width - 1 - margin
            assert margin <= uv[1] <= cfg.height - 1 - margin
            assert s.rgb.shape == (cfg.height, cfg.width, 3)


def test_impossible_config_raises(pool: AppearancePool) -> None:
    for syn in _synth(pool, min_px=10**6, max_attempts=3):
        with pytest.raises(SceneError):
            syn.sample(np.random.default_rng(0))


def test_sample_rotation_is_a_rotation_and_covers_the_sphere() -> None:
    rng = np.random.default_rng(0)
    Rs = np.stack([sample_rotation(rng) for _ in range(2000)])
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-9)
    # viewing direction (model z in camera frame) spreads uniformly: mean ~ 0, each axis' second moment ~ 1/3
    z_axis = Rs[:, :, 2]
    np.testing.assert_allclose(z_axis.mean(axis=0), 0.0, atol=0.05)
    np.testing.assert_allclose((z_axis**2).mean(axis=0), 1 / 3, atol=0.03)
    upper = np.stack([sample_rotation(rng, (30.0, 90.0)) for _ in range(200)])
    cam_dir_model = -np.einsum("nij,nj->ni", upper.transpose(0, 2, 1), np.tile([0.0, 0.0, 1.0], (200, 1)))
    assert np.all(cam_dir_model[:, 2] >= np.sin(np.radians(30.0)) - 1e-9)


def test_translation_through_pixel_projects_back() -> None:
    K = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])
    t = translation_through_pixel(K, np.array([100.0, 400.0]), 750.0)
    assert np.linalg.norm(t) == pytest.approx(750.0)
    np.testing.assert_allclose(project(np.zeros((1, 3)), K, np.eye(3), t)[0], [100.0, 400.0])


def test_shift_mask() -> None:
    m = np.zeros((5, 6), bool)
    m[1, 2] = True
    assert np.argwhere(shift_mask(m, 3, -1)).tolist() == [[0, 5]]
    assert not shift_mask(m, 4, 0).any()
    assert not shift_mask(m, 10, 10).any()
