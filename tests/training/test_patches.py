import dataclasses
from pathlib import Path

import numpy as np
import pytest

from service.patches import extract_patches
from training.augment import (
    NO_AUGMENTATION,
    AugmentConfig,
    hsv_jitter,
    random_affines,
    sensor_crop,
    warp_offsets,
    warp_patches,
)
from training.backgrounds import PHOTO_POOLS
from training.bop import BopDataset
from training.network import preset
from training.patches import (
    TRAIN_BACKGROUND_PHOTOS,
    FrameCrop,
    FramePool,
    SamplingConfig,
    corner_reachability,
    crop_frame,
    load_background_photos,
    sample_batch,
)
from training.symmetry import ObjectSymmetry

from .fake_bop import OBJ_ID, write_fake_bop

NET = preset("cpu")


def _pool(rng: np.random.Generator, n: int = 3) -> FramePool:
    crops = []
    for _ in range(n):
        rgb = rng.integers(0, 255, (200, 220, 3), dtype=np.uint8)
        mask = np.zeros((200, 220), bool)
        mask[60:140, 70:150] = True
        corners = rng.uniform(50, 160, (8, 2))
        crops.append(FrameCrop(rgb, mask, corners, np.array([38, 28, 182, 172])))
    return FramePool(crops)


def test_identity_warp_is_the_runtime_patch_cut() -> None:
    rng = np.random.default_rng(0)
    im = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    centres = np.array([[40, 30], [3, 5], [79, 59]])
    M = np.repeat(np.eye(2)[None], 3, axis=0)
    np.testing.assert_array_equal(warp_patches(im, centres, M, 32), extract_patches(im, centres, 32))


def test_warped_offsets_follow_the_warped_image() -> None:
    im = np.zeros((200, 200, 3), np.uint8)
    centre = np.array([[100, 100]])
    dot = np.array([120.0, 90.0])
    im[90, 120] = 255
    M = random_affines(1, np.random.default_rng(3), AugmentConfig(rotation_deg=30, scale_range=(0.8, 1.2)))
    patch = warp_patches(im, centre, M, 64)[0, :, :, 0].astype(float)
    y, x = np.unravel_index(np.argmax(patch), patch.shape)
    expected = warp_offsets((dot - centre)[None].astype(float), M)[0, 0] + 32
    assert np.hypot(x - expected[0], y - expected[1]) <= 1.0


def test_hsv_jitter_keeps_shape_and_changes_colours() -> None:
    rng = np.random.default_rng(1)
    p = rng.integers(0, 255, (4, 32, 32, 3), dtype=np.uint8)
    out = hsv_jitter(p, rng, AugmentConfig())
    assert out.shape == p.shape
    assert out.dtype == np.uint8
    assert not np.array_equal(out, p)


def test_sample_batch_targets_peak_at_the_corners_of_on_object_patches() -> None:
    rng = np.random.default_rng(2)
    pool = _pool(rng)
    cfg = SamplingConfig(batch_size=24, frames_per_batch=3, background_photo_fraction=0.0, augment=NO_AUGMENTATION)
    b = sample_batch(pool, [], NET, cfg, rng)
    assert b.patches.shape == (24, 3, 32, 32)
    assert b.patches.dtype == np.float32
    assert b.targets_scaled.shape == (24, 8, 64, 64)
    assert b.on_object.any()
    uniform = np.all(np.isclose(b.targets_scaled, 1.0), axis=(1, 2, 3))
    np.testing.assert_array_equal(uniform, ~b.on_object)
    mass = b.targets_scaled[b.on_object].sum(axis=(2, 3)) / 4096
    assert np.all(mass <= 1.0 + 1e-5)


def test_background_photo_patches_get_uniform_targets() -> None:
    rng = np.random.default_rng(4)
    photos = load_background_photos(TRAIN_BACKGROUND_PHOTOS[:2])
    cfg = SamplingConfig(batch_size=20, frames_per_batch=2, background_photo_fraction=0.5)
    b = sample_batch(_pool(rng), photos, NET, cfg, rng)
    np.testing.assert_allclose(b.targets_scaled[10:], 1.0)
    assert not b.on_object[10:].any()


def test_background_photos_are_never_from_the_test_pool() -> None:
    assert not set(TRAIN_BACKGROUND_PHOTOS) & set(PHOTO_POOLS["test"])


def test_crop_frame_moves_corners_with_the_crop() -> None:
    rgb = np.zeros((240, 320, 3), np.uint8)
    mask = np.zeros((240, 320), bool)
    mask[100:140, 150:200] = True
    corners = np.array([[150.0, 100.0]] * 8)
    c = crop_frame(rgb, mask, corners, (150, 100, 50, 40), near_margin_px=10, crop_margin_px=40)
    assert c.rgb.shape[:2] == c.mask_visib.shape == (120, 130)
    np.testing.assert_allclose(c.corners_2d[0], [40.0, 40.0])
    assert c.mask_visib[40, 40]
    assert not c.mask_visib[39, 39]
    np.testing.assert_array_equal(c.box_xyxy, [30, 30, 100, 90])


def test_pool_from_bop(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=3, n_test=1)
    ds = BopDataset(root, "train")
    info = ds.models_info[OBJ_ID]
    pool = FramePool.from_bop(ds, OBJ_ID, info.corners_3d(), ObjectSymmetry.none())
    assert len(pool) == 3
    for crop in pool.crops:
        assert crop.mask_visib.any()
        lo, hi = crop.corners_2d.min(axis=0), crop.corners_2d.max(axis=0)
        ys, xs = np.nonzero(crop.mask_visib)
        # the silhouette of a box is the hull of its projected corners
        assert lo[0] - 1 <= xs.min()
        assert xs.max() <= hi[0] + 1
        assert lo[1] - 1 <= ys.min()
        assert ys.max() <= hi[1] + 1
    with pytest.raises(ValueError, match="object 99"):
        FramePool.from_bop(ds, 99, info.corners_3d(), ObjectSymmetry.none())


def test_corner_reachability_counts_corners_inside_the_heatmap() -> None:
    mask = np.zeros((100, 100), bool)
    mask[45:55, 45:55] = True
    near = np.full((8, 2), 50.0)
    far = near.copy()
    far[:4, 0] += 300.0  # 300 px right of every patch: outside the +-128 px reach
    box = np.array([0, 0, 100, 100])
    pool = FramePool([FrameCrop(np.zeros((100, 100, 3), np.uint8), mask, near, box)])
    assert corner_reachability(pool, NET, np.random.default_rng(0)) == 1.0
    pool = FramePool([FrameCrop(np.zeros((100, 100, 3), np.uint8), mask, far, box)])
    assert corner_reachability(pool, NET, np.random.default_rng(0)) == 0.5


def test_sensor_crop_is_off_by_default_and_draws_nothing() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (40, 50, 3), dtype=np.uint8)
    rng = np.random.default_rng(9)
    assert sensor_crop(rgb, rng, AugmentConfig()) is rgb
    assert rng.random() == np.random.default_rng(9).random()  # the stream is where it was
    out = sensor_crop(rgb, np.random.default_rng(9), AugmentConfig(sensor_probability=1.0))
    assert out.shape == rgb.shape
    assert not np.array_equal(out, rgb)
    with pytest.raises(ValueError, match="sensor_probability"):
        AugmentConfig(sensor_probability=1.5)


def test_sample_batch_with_the_sensor_changes_the_patches_and_records_it() -> None:
    base = SamplingConfig(batch_size=16, frames_per_batch=2, background_photo_fraction=0.0)
    with_sensor = SamplingConfig(
        batch_size=16, frames_per_batch=2, background_photo_fraction=0.0, augment=AugmentConfig(sensor_probability=1.0)
    )
    pool = _pool(np.random.default_rng(2))
    a = sample_batch(pool, [], NET, base, np.random.default_rng(3))
    again = sample_batch(pool, [], NET, base, np.random.default_rng(3))
    np.testing.assert_array_equal(a.patches, again.patches)
    b = sample_batch(pool, [], NET, with_sensor, np.random.default_rng(3))
    assert b.patches.shape == a.patches.shape
    assert not np.array_equal(a.patches, b.patches)
    assert dataclasses.asdict(with_sensor)["augment"]["sensor_probability"] == 1.0  # what a checkpoint records
    assert dataclasses.asdict(with_sensor)["augment"]["sensor"]["jpeg_quality"] == (60, 95)
