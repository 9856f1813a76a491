"""The refinement's score (service/refinement/score.py): colour separation on hand-computed splits, the signed
distance, the parts' term."""

from __future__ import annotations

import numpy as np
import pytest

from service.refinement.score import (
    colour_codes,
    colour_separation,
    normalise_colours,
    part_interiors,
    part_separation,
    signed_distance,
)


def test_colour_separation_on_hand_computed_splits() -> None:
    codes = np.array([0, 0, 1, 1])
    inside = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    assert colour_separation(codes, 2, inside, 1.0 - inside) == pytest.approx(0.0)
    half = np.full(4, 0.5, np.float32)  # both regions hold half a pixel of each: 2 regions x 2 bins x 1 log(1 / 2)
    assert colour_separation(codes, 2, half, half) == pytest.approx(-4 * np.log(2), rel=1e-6)
    mixed = np.array([1.0, 0.0, 1.0, 0.0], np.float32)
    assert colour_separation(codes, 2, mixed, 1.0 - mixed) == pytest.approx(-4 * np.log(2))
    # pixels in neither region do not count: the pure split of the other two
    assert colour_separation(codes, 2, np.array([1.0, 0, 0, 0], np.float32), np.array([0, 0, 1.0, 0], np.float32)) == 0


def test_signed_distance_is_positive_inside_and_fractional_at_the_boundary() -> None:
    cover = np.zeros((20, 20), np.float32)
    cover[5:15, 5:15] = 1.0
    cover[5:15, 15] = 0.3  # the boundary crosses column 15
    sd = signed_distance(cover)
    assert sd[10, 10] == pytest.approx(4.5)  # 5 pixels from the outside, the edge half a pixel before
    assert sd[10, 15] == pytest.approx(-0.2)
    assert sd[10, 2] == pytest.approx(-2.5)
    assert (sd[cover == 1.0] > 0).all()
    assert (sd[cover == 0.0] < 0).all()


def test_part_separation_splits_the_inside_and_part_interiors_leave_their_boundaries_out() -> None:
    codes = np.array([0, 0, 1, 1])
    regions = np.array([0, 0, 1, 1])
    w = np.ones(4, np.float32)
    inside = (regions == 1).astype(np.float32)
    assert part_separation(codes, 2, regions, w, 2) == colour_separation(codes, 2, inside, 1.0 - inside) == 0.0
    assert part_separation(codes, 2, np.zeros(4, np.int64), w, 2) == pytest.approx(-4 * np.log(2))
    parts = np.zeros((5, 8), np.int64)
    parts[1:4, 1:4], parts[1:4, 4:7] = 1, 2
    interior = part_interiors(parts)
    assert interior[2, 2]
    assert interior[2, 6]
    assert not interior[2, 3]
    assert not interior[2, 4]
    assert not interior[0, 0]


def test_normalise_colours_none_is_the_image_itself() -> None:
    image = np.random.default_rng(0).integers(0, 256, (8, 9, 3), dtype=np.uint8)
    assert normalise_colours(image, "none") is image
    with pytest.raises(ValueError, match="unknown colour normalisation"):
        normalise_colours(image, "sepia")


def test_grey_world_cancels_a_per_channel_gain() -> None:
    """Gains of mean 1: no common factor is left (the grey mean stays where it was)."""
    image = np.random.default_rng(1).integers(40, 160, (30, 40, 3), dtype=np.uint8)
    balanced = np.rint(image * np.array([1.3, 1.0, 0.7])).astype(np.uint8)  # no clipping: at most 207
    a, b = normalise_colours(image, "grey_world"), normalise_colours(balanced, "grey_world")
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
    means = a.reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means, means.mean(), atol=0.6)


def test_rank_cancels_any_increasing_per_channel_curve() -> None:
    image = np.random.default_rng(2).integers(0, 128, (30, 40, 3), dtype=np.uint8)
    curved = image.copy()
    curved[..., 0] = 2 * image[..., 0] + 1  # each an injective increasing map of the values present
    curved[..., 1] = np.rint(255 * (image[..., 1] / 127.0) ** 0.6).astype(np.uint8)
    curved[..., 2] = image[..., 2] + 100
    np.testing.assert_array_equal(normalise_colours(curved, "rank"), normalise_colours(image, "rank"))
    assert not np.array_equal(colour_codes(curved, 32, 0.0), colour_codes(image, 32, 0.0))
    np.testing.assert_array_equal(
        colour_codes(normalise_colours(curved, "rank"), 32, 0.0),
        colour_codes(normalise_colours(image, "rank"), 32, 0.0),
    )
