"""ModelMetadata: metadata_props round trip and typed errors (service/metadata.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.geometry import CORNER_ORDER, bbox_corners, diameter
from service.metadata import PREFIX, CornerNoise, MetadataError, ModelMetadata, RescaleCalibration
from tests.onnx_fixture import fixture_metadata


def linemod_meta() -> ModelMetadata:
    """The fixture model's metadata with a 120 x 90 x 80 mm box and a (trivial) discrete symmetry."""
    corners = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
    return fixture_metadata(
        "box",
        corners_3d_mm=tuple((float(a), float(b), float(c)) for a, b, c in corners),
        diameter_mm=diameter(corners),
        symmetry="discrete",
        symmetries_discrete=(tuple(float(v) for v in np.eye(4).ravel()),),
    )


def test_props_round_trip() -> None:
    meta = linemod_meta()
    props = meta.to_props()
    assert all(k.startswith(PREFIX) for k in props)
    assert json.loads(props[PREFIX + "patch_size"]) == 32
    assert json.loads(props[PREFIX + "corner_order"]) == CORNER_ORDER
    back = ModelMetadata.from_props({**props, "producer": "someone else"})
    assert back == meta
    np.testing.assert_array_equal(back.corners_3d(), bbox_corners((-60, -45, -40), (60, 45, 40)))
    np.testing.assert_array_equal(back.camera.K(), [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def test_no_patchpose_props() -> None:
    with pytest.raises(MetadataError, match="no patchpose metadata"):
        ModelMetadata.from_props({"producer": "x"})


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("patch_size", "not json"),
        ("patch_size", "-1"),
        ("corner_order", json.dumps("another order")),
        ("format", json.dumps("patchpose-onnx/2")),
        ("corners_3d_mm", json.dumps([[0, 0, 0]] * 7)),
    ],
)
def test_invalid_props_are_metadata_errors(key: str, value: str) -> None:
    props = linemod_meta().to_props()
    props[PREFIX + key] = value
    with pytest.raises(MetadataError):
        ModelMetadata.from_props(props)


def test_missing_field_is_a_metadata_error() -> None:
    props = linemod_meta().to_props()
    del props[PREFIX + "heatmap_scale_px"]
    with pytest.raises(MetadataError, match="heatmap_scale_px"):
        ModelMetadata.from_props(props)


def test_files_without_the_family_fields_are_patch_models() -> None:
    props = linemod_meta().to_props()
    del props[PREFIX + "family"], props[PREFIX + "input_size"]  # what files written before the fields carry
    meta = ModelMetadata.from_props(props)
    assert meta.family == "patch-heatmap"
    assert meta.input_size is None
    assert meta.output_shape == (8, 64, 64)


HOLISTIC = {"input_size": 64, "patch_size": 64, "heatmap_height": 16, "heatmap_width": 16, "heatmap_scale_px": 4}
CORNERS = {**HOLISTIC, "heatmap_height": 1, "heatmap_width": 1, "heatmap_scale_px": 64}


def test_holistic_families_round_trip_and_say_their_output() -> None:
    cpm = fixture_metadata("cpm", family="holistic-heatmap", **HOLISTIC)
    bb8 = fixture_metadata("bb8", family="holistic-corners", **CORNERS)
    for meta in (cpm, bb8):
        assert ModelMetadata.from_props(meta.to_props()) == meta
    assert cpm.output_shape == (8, 16, 16)
    assert bb8.output_shape == (16,)


@pytest.mark.parametrize(
    ("family", "fields", "match"),
    [
        ("patch-heatmap", {"input_size": 32}, "holistic model's field"),
        ("holistic-heatmap", {**HOLISTIC, "input_size": None}, "input_size equal to patch_size"),
        ("holistic-heatmap", {**HOLISTIC, "input_size": 32}, "input_size equal to patch_size"),
        ("holistic-heatmap", {**HOLISTIC, "heatmap_scale_px": 2}, "covers"),
        ("holistic-corners", HOLISTIC, "1 x 1"),
    ],
)
def test_inconsistent_family_geometry_is_a_metadata_error(family: str, fields: dict, match: str) -> None:
    props = fixture_metadata(family="patch-heatmap").to_props()
    props |= {PREFIX + k: json.dumps(v) for k, v in {**fields, "family": family}.items()}
    with pytest.raises(MetadataError, match=match):
        ModelMetadata.from_props(props)


def test_a_corner_noise_model_round_trips_and_only_patch_models_carry_one() -> None:
    noise = CornerNoise(median_error_px=(8.0, 6.5, 5.0, 5.0, 4.5, 4.0, 3.0, 3.5), measured_on="box/val", n_poses=40)
    meta = linemod_meta().model_copy(update={"corner_noise": noise})
    assert ModelMetadata.from_props(meta.to_props()).corner_noise == noise
    props = fixture_metadata(family="patch-heatmap").to_props()
    props |= {PREFIX + k: json.dumps(v) for k, v in {**HOLISTIC, "family": "holistic-heatmap"}.items()}
    props[PREFIX + "corner_noise"] = json.dumps(noise.model_dump())
    with pytest.raises(MetadataError, match="corner_noise"):
        ModelMetadata.from_props(props)


def test_calibrations_say_their_aggregation_rule_and_older_files_mean_the_mean() -> None:
    noise = CornerNoise(median_error_px=(4.0,) * 8, measured_on="box/val", n_poses=40, aggregation="proximity")
    meta = linemod_meta().model_copy(update={"corner_noise": noise})
    assert ModelMetadata.from_props(meta.to_props()).corner_noise.aggregation == "proximity"  # type: ignore[union-attr]
    older = {"median_error_px": [4.0] * 8, "measured_on": "box/val", "n_poses": 40}  # written before the field
    assert CornerNoise.model_validate(older).aggregation == "mean"
    rescale = {"distance_mm": 990.0, "passes": 1, "depth_bias": 0.02, "measured_on": "box/calib", "n_images": 9}
    assert RescaleCalibration.model_validate(rescale).aggregation == "mean"
