"""ModelMetadata: metadata_props round trip and typed errors (service/metadata.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.geometry import CORNER_ORDER, bbox_corners, diameter
from service.metadata import PREFIX, MetadataError, ModelMetadata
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
