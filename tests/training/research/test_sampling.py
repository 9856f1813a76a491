"""Sampling rules measured against uniform sampling and not adopted, and the mask oracle
(training/research/sampling.py): mask centres, patch objectness, guided centres, and the samplers in the estimator."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import project
from service.grid import HeatmapGrid
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import Components, PoseEstimator
from service.pipeline.types import Region
from service.sampling import NoLatticePointError
from tests.service.pipeline.oracles import (
    Oracle,
    assert_pose_close,
    centred_region,
    coordinate_image,
    linemod_meta,
    patch_centres,
    true_pose,
    uniform_predict,
)
from training.research.sampling import (
    GivenCentres,
    GuidedSampler,
    NoEvidenceError,
    guided_centres,
    mask_centres,
    patch_objectness,
)

GRID = HeatmapGrid(height=64, width=64, scale_px=4)


def test_mask_centres_lie_on_the_mask_lattice() -> None:
    mask = np.zeros((120, 160), bool)
    mask[10:30, 40:61] = True  # lattice x 40..60, y 12..28: 6 x 5 points
    mask[70, 90] = True  # not a lattice point
    c = mask_centres(mask, 30, GRID, np.random.default_rng(0))
    assert c.shape == (30, 2)
    assert c.dtype == np.int64
    assert not (c % 4).any()
    assert mask[c[:, 1], c[:, 0]].all()
    assert len(np.unique(c, axis=0)) == 30  # all of them, without replacement
    more = mask_centres(mask, 100, GRID, np.random.default_rng(0))
    assert mask[more[:, 1], more[:, 0]].all()  # with replacement once exhausted
    np.testing.assert_array_equal(c, mask_centres(mask, 30, GRID, np.random.default_rng(0)))


def test_mask_centres_reject_an_empty_lattice_and_bad_input() -> None:
    mask = np.zeros((120, 160), bool)
    mask[70, 90] = True
    with pytest.raises(NoLatticePointError):
        mask_centres(mask, 4, GRID, np.random.default_rng(0))
    with pytest.raises(ValueError, match="positive"):
        mask_centres(np.ones((8, 8), bool), 0, GRID, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        mask_centres(np.ones((8, 8, 1), bool), 4, GRID, np.random.default_rng(0))


def _gaussian(h: int, w: int, r: float, c: float, sigma: float) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    g = np.exp(-((yy - r) ** 2 + (xx - c) ** 2) / (2 * sigma**2))
    return g / g.sum()


def test_patch_objectness_known_values_and_ordering() -> None:
    h = w = 16
    u = 1.0 / (h * w)
    hm = np.full((5, 8, h, w), u, np.float32)  # 0: uniform
    hm[1, :, :8, :8] = 4 * u  # 1: uniform on a quarter of the cells -> exactly 4
    hm[1, :, 8:, :] = 0
    hm[1, :, :, 8:] = 0
    hm[2] = hm[1]
    hm[2, 4:] = u  # 2: half the corners on a quarter, half uniform -> geometric mean 2
    hm[3] = _gaussian(h, w, 8, 8, 1.0)  # 3: a Gaussian of 1 cell -> h w / (2 pi e)
    hm[4] = 0.5 * _gaussian(h, w, 4, 9, 1.0) + 0.5 * _gaussian(h, w, 11, 3, 1.0)  # 4: ambiguous, two modes
    obj = patch_objectness(hm)
    assert obj.shape == (5,)
    assert obj.dtype == np.float64
    np.testing.assert_allclose(obj, [1.0, 4.0, 2.0, h * w / (2 * np.pi * np.e), h * w / (4 * np.pi * np.e)], rtol=1e-3)
    assert obj[3] > obj[4] > obj[1] > obj[2] > obj[0]
    np.testing.assert_allclose(patch_objectness(hm * (h * w)), obj, rtol=1e-6)  # scale-free


def test_patch_objectness_clips_negative_outputs() -> None:
    h = w = 16
    g = _gaussian(h, w, 7, 7, 1.5)
    neg = np.where(g > 1e-3, g, -1e-3)  # the same peak on a slightly negative floor
    hm = np.stack([np.broadcast_to(g, (8, h, w)), np.broadcast_to(neg, (8, h, w))])
    obj = patch_objectness(hm)
    assert obj[1] > 1.0
    np.testing.assert_allclose(obj[1], patch_objectness(np.where(hm[:1] > 1e-3, hm[:1], 0.0))[0], rtol=1e-9)
    dead = np.full((1, 8, h, w), -0.01)  # no positive value anywhere: no evidence
    np.testing.assert_allclose(patch_objectness(dead), [1.0])


def test_patch_objectness_weighs_mass_not_one_cell() -> None:
    h = w = 64
    u = 1.0 / (h * w)
    spike = np.full((1, 8, h, w), u)
    spike[0, :, 10, 20] = 100 * u  # a one-cell artefact, 2 % of the mass
    weak = 0.1 * _gaussian(h, w, 30, 30, 1.0) + 0.9 * u  # 10 % of the mass on a corner
    assert patch_objectness(spike)[0] < patch_objectness(np.broadcast_to(weak, (1, 8, h, w)))[0]


def test_patch_objectness_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="shape"):
        patch_objectness(np.ones((8, 4, 4)))
    with pytest.raises(ValueError, match="shape"):
        patch_objectness(np.ones((2, 0, 4, 4)))
    bad = np.ones((2, 8, 4, 4))
    bad[1, 3, 2, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        patch_objectness(bad)


FIRST = np.array([[100, 100], [300, 100], [100, 300], [300, 300]], np.int64)
BOX = (0, 0, 640, 480)


def _chebyshev(c: np.ndarray, to: np.ndarray) -> np.ndarray:
    """Distance of each of ``c`` (M, 2) to its nearest point of ``to`` (K, 2)."""
    return np.abs(c[:, None, :] - to[None, :, :]).max(axis=2).min(axis=1)


def test_guided_centres_lie_near_the_kept_first_pass_centres() -> None:
    obj = np.array([50.0, 1.0, 20.0, 3.0])  # top half: centres 0 and 2
    c = guided_centres(FIRST, obj, BOX, (640, 480), 100, GRID, np.random.default_rng(0), radius_px=16)
    assert c.shape == (100, 2)
    assert c.dtype == np.int64
    assert not (c % 4).any()
    assert (_chebyshev(c, FIRST[[0, 2]]) <= 16).all()
    assert (_chebyshev(c, FIRST[[1, 3]]) > 16).all()
    assert len(np.unique(c, axis=0)) == 100  # 2 * (9 * 9 - 1) = 160 candidates: without replacement
    assert not (c[:, None, :] == FIRST[None]).all(axis=2).any()  # first-pass centres are not drawn again
    assert {tuple(p) for p in c[_chebyshev(c, FIRST[:1]) <= 16]}  # both kept centres are used
    assert {tuple(p) for p in c[_chebyshev(c, FIRST[2:3]) <= 16]}
    everything = guided_centres(FIRST, obj, BOX, (640, 480), 100, GRID, np.random.default_rng(0), 1.0, 16)
    assert (_chebyshev(everything, FIRST[[1, 3]]) <= 16).any()  # keep_fraction 1 keeps them all


def test_guided_centres_default_radius_and_seed() -> None:
    obj = np.array([5.0, 4.0, 3.0, 2.0])
    a = guided_centres(FIRST, obj, BOX, (640, 480), 64, GRID, np.random.default_rng(7))
    b = guided_centres(FIRST, obj, BOX, (640, 480), 64, GRID, np.random.default_rng(7))
    d = guided_centres(FIRST, obj, BOX, (640, 480), 64, GRID, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, d)
    assert (_chebyshev(a, FIRST[:2]) <= 16).all()  # default: 4 cells of 4 px
    assert (_chebyshev(a, FIRST[:2]) == 16).any()


def test_guided_centres_skip_patches_without_evidence() -> None:
    obj = np.array([1.0, 1.0, 7.0, 1.0])  # only centre 2 is above uniform
    c = guided_centres(FIRST, obj, BOX, (640, 480), 50, GRID, np.random.default_rng(1), keep_fraction=1.0)
    assert (_chebyshev(c, FIRST[2:3]) <= 16).all()
    for none in (np.ones(4), np.full(4, 1.0 + 1e-9), np.zeros(4)):
        with pytest.raises(NoEvidenceError):
            guided_centres(FIRST, none, BOX, (640, 480), 8, GRID, np.random.default_rng(0))
    with pytest.raises(NoEvidenceError):  # a caller's own evidence level
        guided_centres(FIRST, obj, BOX, (640, 480), 8, GRID, np.random.default_rng(0), min_objectness=10.0)


def test_guided_centres_draw_with_replacement_when_few_candidates() -> None:
    obj = np.array([9.0, 1.0, 1.0, 1.0])
    ring = {(100 + dx, 100 + dy) for dx in (-4, 0, 4) for dy in (-4, 0, 4)} - {(100, 100)}
    c = guided_centres(FIRST, obj, BOX, (640, 480), 8, GRID, np.random.default_rng(2), radius_px=4)
    assert {tuple(p) for p in c} == ring  # all 8 candidates, once each
    more = guided_centres(FIRST, obj, BOX, (640, 480), 30, GRID, np.random.default_rng(2), radius_px=4)
    assert len(more) == 30
    assert {tuple(p) for p in more} <= ring
    with pytest.raises(NoLatticePointError):  # radius 0: only the first-pass centre itself, already seen
        guided_centres(FIRST, obj, BOX, (640, 480), 4, GRID, np.random.default_rng(0), radius_px=0)


def test_guided_centres_stay_inside_box_and_image() -> None:
    first = np.array([[4, 472], [200, 200]], np.int64)
    obj = np.array([30.0, 1.0])
    c = guided_centres(first, obj, (-50, 300, 120, 400), (640, 480), 200, GRID, np.random.default_rng(3), 0.5, 16)
    assert (c >= 0).all()
    assert (c[:, 0] < 70).all()  # box right edge
    assert (c[:, 1] >= 456).all()  # within 16 px of y = 472
    assert (c[:, 1] < 480).all()  # image bottom edge
    assert len(np.unique(c, axis=0)) == 6 * 6 - 1  # x 0..20, y 456..476, less (4, 472): with replacement
    with pytest.raises(NoLatticePointError):  # the kept centre is far from the region
        guided_centres(first, obj, (300, 0, 100, 100), (640, 480), 4, GRID, np.random.default_rng(0))
    with pytest.raises(NoLatticePointError):
        guided_centres(first, obj, (700, 0, 50, 50), (640, 480), 4, GRID, np.random.default_rng(0))


def test_guided_centres_reject_bad_input() -> None:
    obj = np.array([5.0, 4.0, 3.0, 2.0])
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="positive"):
        guided_centres(FIRST, obj, BOX, (640, 480), 0, GRID, rng)
    for f in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="keep_fraction"):
            guided_centres(FIRST, obj, BOX, (640, 480), 8, GRID, rng, keep_fraction=f)
    with pytest.raises(ValueError, match="first-pass centres"):
        guided_centres(FIRST[:, :1], obj, BOX, (640, 480), 8, GRID, rng)
    with pytest.raises(ValueError, match="first-pass centres"):
        guided_centres(FIRST.astype(np.float64), obj, BOX, (640, 480), 8, GRID, rng)
    with pytest.raises(ValueError, match="first-pass centres"):
        guided_centres(FIRST[:0], obj[:0], BOX, (640, 480), 8, GRID, rng)
    with pytest.raises(ValueError, match="objectness of shape"):
        guided_centres(FIRST, obj[:3], BOX, (640, 480), 8, GRID, rng)
    with pytest.raises(ValueError, match="non-finite"):
        guided_centres(FIRST, np.array([5.0, np.nan, 3.0, 2.0]), BOX, (640, 480), 8, GRID, rng)
    with pytest.raises(ValueError, match="radius"):
        guided_centres(FIRST, obj, BOX, (640, 480), 8, GRID, rng, radius_px=-4)


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    return true_pose()


def test_guided_sampling_spends_the_second_half_on_the_object(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    seen: list[NDArray[np.int64]] = []

    def recording(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        seen.append(patch_centres(patches, meta))
        return oracle(patches)

    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    side = 256  # about three times the object: uniform sampling mostly misses it
    region = Region(x=round(cx - side / 2), y=round(cy - side / 2), w=side, h=side)
    guided = Components(sampler=GuidedSampler())
    est = PoseEstimator(meta, recording, PipelineConfig(num_patches=64), components=guided)
    (res,), _ = est.estimate(coordinate_image(), region=region, seed=5)
    first, second = seen
    assert (len(first), len(second)) == (32, 32)  # the budget split in two predict calls
    on_first, on_second = oracle.on_object(first).mean(), oracle.on_object(second).mean()
    assert on_first < 0.35  # the object covers a small part of the region
    assert on_second > 0.5  # the second pass went where the first found evidence
    kept = first[oracle.on_object(first)]
    assert len(kept) > 0
    cheb = np.abs(second[:, None, :] - kept[None, :, :]).max(axis=2).min(axis=1)
    assert (cheb <= meta.patch_size // 2).all()
    assert_pose_close(res, R, t)


def test_guided_sampling_without_evidence_samples_uniformly_and_is_reproducible() -> None:
    meta = linemod_meta()
    calls: list[int] = []

    def counting(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        calls.append(len(patches))
        return uniform_predict(patches)

    guided = Components(sampler=GuidedSampler())
    est = PoseEstimator(meta, counting, PipelineConfig(num_patches=15), components=guided)
    region = Region(x=100, y=100, w=160, h=160)
    first = est.estimate(coordinate_image(), region=region, seed=2)
    assert calls == [8, 7]  # ceil(15 / 2) uniform, then the rest (uniform too: nothing to be guided by)
    again = est.estimate(coordinate_image(), region=region, seed=2)
    assert [(r.R_m2c.tolist(), r.t_m2c.tolist()) for r in first[0]] == [
        (r.R_m2c.tolist(), r.t_m2c.tolist()) for r in again[0]
    ]
    calls.clear()
    est.estimate(coordinate_image(), region=region, num_patches=1, seed=2)
    assert calls == [1]  # under two patches: uniform alone, one call


def test_invalid_sampling_settings_are_rejected() -> None:
    assert GuidedSampler().keep_fraction == 0.5
    for frac in (0.0, 1.5):
        with pytest.raises(ValueError, match="guided_keep_fraction"):
            GuidedSampler(frac)


def test_given_centres_replace_the_sampling(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    seen: list[NDArray[np.int64]] = []

    def recording(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        seen.append(patch_centres(patches, meta))
        return oracle(patches)

    region = centred_region(meta, R, t)
    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    centres = HeatmapGrid(64, 64, 4).snap([[cx + dx, cy + dy] for dx in (-8, 0, 8) for dy in (-8, 0, 8)])
    (res,), _ = PoseEstimator(meta, recording).estimate(
        coordinate_image(), region=region, seed=0, sampler=GivenCentres(centres)
    )
    (got,) = seen
    np.testing.assert_array_equal(got, centres)  # exactly the given patches, no random ones
    assert_pose_close(res, R, t)
    assert res.region == region


def test_invalid_given_centres_are_rejected() -> None:
    est = PoseEstimator(linemod_meta(), uniform_predict)
    image, region = coordinate_image(), Region(200, 150, 160, 160)
    with pytest.raises(ValueError, match="multiples"):
        est.estimate(image, region=region, sampler=GivenCentres(np.array([[201, 200]])))
    with pytest.raises(ValueError, match="inside"):
        est.estimate(image, region=region, sampler=GivenCentres(np.array([[640, 200]])))
    with pytest.raises(ValueError, match="shape"):
        est.estimate(image, region=region, sampler=GivenCentres(np.zeros((0, 2), np.int64)))
    with pytest.raises(ValueError, match="needs the region"):
        est.estimate(image, sampler=GivenCentres(np.array([[200, 200]])))
