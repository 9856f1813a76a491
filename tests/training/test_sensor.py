import numpy as np
import pytest

from training.sensor import (
    EFFECTS,
    SensorConfig,
    UnknownEffectError,
    apply_params,
    apply_sensor,
    blur,
    exposure,
    gamma,
    jpeg,
    linear_to_srgb,
    parse_effects,
    sample_params,
    sensor_noise,
    srgb_to_linear,
    vignetting,
    vignetting_gain,
    white_balance,
)


def photo(h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    """A smooth colourful image (JPEG-friendly) with every channel away from 0 and 255."""
    y, x = np.mgrid[0:h, 0:w]
    rgb = np.stack([40 + 150 * x / w, 60 + 120 * y / h, 200 - 100 * (x + y) / (w + h)], axis=-1)
    return np.rint(rgb + np.random.default_rng(seed).uniform(-3, 3, rgb.shape)).astype(np.uint8)


def test_the_srgb_transfer_function_round_trips_and_has_its_known_values() -> None:
    values = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(linear_to_srgb(srgb_to_linear(values)), values)
    assert srgb_to_linear(np.uint8(128)) == pytest.approx(0.2158605, abs=1e-6)
    assert srgb_to_linear(np.uint8(255)) == pytest.approx(1.0)
    assert linear_to_srgb(np.array(0.5)) == 188


def test_unit_parameters_are_the_identity() -> None:
    rgb = photo()
    np.testing.assert_array_equal(white_balance(rgb, (1.0, 1.0, 1.0)), rgb)
    np.testing.assert_array_equal(exposure(rgb, 0.0), rgb)
    np.testing.assert_array_equal(gamma(rgb, 1.0), rgb)
    np.testing.assert_array_equal(vignetting(rgb, 0.0), rgb)
    np.testing.assert_array_equal(blur(rgb, 0.0), rgb)
    np.testing.assert_array_equal(sensor_noise(rgb, np.random.default_rng(0), 0.0, 0.0), rgb)


def test_white_balance_scales_linear_light_per_channel() -> None:
    rgb = np.full((2, 2, 3), 128, np.uint8)
    out = white_balance(rgb, (2.0, 1.0, 0.5))
    lin = srgb_to_linear(np.uint8(128))
    np.testing.assert_array_equal(out[0, 0], linear_to_srgb(np.array([2 * lin, lin, 0.5 * lin])))
    assert out[0, 0, 0] > 128 > out[0, 0, 2]
    with pytest.raises(ValueError, match="gains"):
        white_balance(rgb, (1.0, 0.0, 1.0))


def test_exposure_one_stop_doubles_linear_light_and_clips() -> None:
    rgb = np.array([[[50, 100, 250]]], np.uint8)
    out = exposure(rgb, 1.0)
    np.testing.assert_array_equal(out, linear_to_srgb(2 * srgb_to_linear(rgb)))
    assert out[0, 0, 2] == 255
    np.testing.assert_array_equal(exposure(np.zeros((3, 3, 3), np.uint8), 2.0), 0)


def test_gamma_keeps_black_and_white_and_brightens_below_one() -> None:
    rgb = np.array([[[0, 64, 255]]], np.uint8)
    out = gamma(rgb, 0.5)
    assert out[0, 0, 0] == 0
    assert out[0, 0, 2] == 255
    assert out[0, 0, 1] == round(255 * (64 / 255) ** 0.5)


def test_vignetting_leaves_the_centre_and_darkens_the_corners() -> None:
    g = vignetting_gain((5, 7), 0.4)
    assert g[2, 3] == pytest.approx(1.0)
    for corner in (g[0, 0], g[0, -1], g[-1, 0], g[-1, -1]):
        assert corner == pytest.approx(0.6)
    rgb = np.full((5, 7, 3), 200, np.uint8)
    out = vignetting(rgb, 0.4)
    np.testing.assert_array_equal(out[2, 3], rgb[2, 3])
    expected_corner = linear_to_srgb(np.array(0.6 * srgb_to_linear(np.uint8(200))))
    assert out[0, 0, 0] == expected_corner < 200
    with pytest.raises(ValueError, match="strength"):
        vignetting(rgb, 1.0)


def test_sensor_noise_has_the_stated_variance_and_is_seeded() -> None:
    rgb = np.full((200, 200, 3), 188, np.uint8)  # linear ~0.5
    x = srgb_to_linear(np.uint8(188))
    shot, read = 2e-3, 4e-3
    out = sensor_noise(rgb, np.random.default_rng(1), shot, read)
    lin = srgb_to_linear(out)
    assert np.std(lin) == pytest.approx(np.sqrt(shot * x + read**2), rel=0.05)
    assert np.mean(lin) == pytest.approx(x, abs=2e-3)
    np.testing.assert_array_equal(out, sensor_noise(rgb, np.random.default_rng(1), shot, read))
    assert not np.array_equal(out, sensor_noise(rgb, np.random.default_rng(2), shot, read))


def test_blur_keeps_a_constant_image_and_smooths_an_edge() -> None:
    flat = np.full((9, 9, 3), 77, np.uint8)
    np.testing.assert_array_equal(blur(flat, 1.0), flat)
    edge = np.zeros((9, 9, 3), np.uint8)
    edge[:, 5:] = 255
    out = blur(edge, 1.0)
    assert 0 < out[4, 4, 0] < 255
    assert 0 < out[4, 5, 0] < 255


def test_jpeg_at_100_is_near_identity_and_lower_quality_costs_more() -> None:
    rgb = photo()
    err100 = np.abs(jpeg(rgb, 100).astype(int) - rgb).mean()
    err60 = np.abs(jpeg(rgb, 60).astype(int) - rgb).mean()
    assert err100 < 1.5
    assert err60 > err100
    assert jpeg(rgb, 80).shape == rgb.shape
    assert jpeg(rgb, 80).dtype == np.uint8


def test_effects_reject_other_images() -> None:
    with pytest.raises(ValueError, match="uint8 image"):
        blur(np.zeros((4, 4), np.uint8), 1.0)
    with pytest.raises(ValueError, match="uint8 image"):
        jpeg(np.zeros((4, 4, 3), np.float32), 90)


def test_parse_effects() -> None:
    assert parse_effects("all") == EFFECTS
    assert parse_effects("jpeg,white_balance") == ("white_balance", "jpeg")
    with pytest.raises(UnknownEffectError):
        parse_effects("white_balance,sepia")
    with pytest.raises(UnknownEffectError):
        parse_effects(",")


def test_sample_params_stay_in_the_ranges() -> None:
    cfg = SensorConfig()
    rng = np.random.default_rng(0)
    draws = [sample_params(rng, cfg) for _ in range(200)]
    gains = np.array([d.white_balance_gains for d in draws])
    assert gains.min() >= 1 - cfg.white_balance_gain
    assert gains.max() <= 1 + cfg.white_balance_gain
    assert gains.min() < 0.75  # the at least +-25 %
    assert gains.max() > 1.25
    q = [d.jpeg_quality for d in draws]
    assert min(q) >= 60
    assert max(q) <= 95
    assert all(cfg.gamma[0] <= d.gamma <= cfg.gamma[1] for d in draws)
    with pytest.raises(ValueError, match="lo <= hi"):
        SensorConfig(jpeg_quality=(90, 60))


def test_composition_is_seeded_and_one_effect_matches_its_function() -> None:
    rgb = photo()
    a = apply_sensor(rgb, np.random.default_rng(5))
    np.testing.assert_array_equal(a, apply_sensor(rgb, np.random.default_rng(5)))
    assert a.shape == rgb.shape
    assert a.dtype == np.uint8
    assert not np.array_equal(a, rgb)
    p = sample_params(np.random.default_rng(7))
    np.testing.assert_array_equal(apply_params(rgb, p, ["white_balance"]), white_balance(rgb, p.white_balance_gains))
    np.testing.assert_array_equal(apply_params(rgb, p, ()), rgb)
    with pytest.raises(UnknownEffectError):
        apply_params(rgb, p, ["sepia"])
