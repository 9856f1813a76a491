"""service.model: loading an ONNX file, checking it against its metadata, predicting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.metadata import ModelMetadata
from service.model import MODEL_FILE, ModelLoadError, OnnxModel, find_model_files
from tests.onnx_fixture import MESH_FILE, build_fixture_model, fixture_graph, fixture_metadata, write_model


def test_load_reads_the_metadata_it_was_written_with(tmp_path: Path) -> None:
    path = build_fixture_model(tmp_path, "ape", obj_id=7)
    model = OnnxModel.load(path)
    assert model.meta == fixture_metadata("ape", obj_id=7)
    assert model.meta.camera.K()[0, 0] == pytest.approx(572.4114)
    assert model.mesh_path is None


def test_mesh_path_points_beside_the_onnx_file(tmp_path: Path) -> None:
    path = build_fixture_model(tmp_path, mesh_file=MESH_FILE)
    model = OnnxModel.load(path)
    assert model.mesh_path == path.parent / MESH_FILE
    assert model.mesh_path.read_text().startswith("ply\n")


@pytest.mark.parametrize("n", [0, 1, 5])
def test_predict_shapes_and_each_heatmap_sums_to_one(tmp_path: Path, n: int) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path))
    rng = np.random.default_rng(0)
    heatmaps = model.predict(rng.normal(size=(n, 3, 32, 32)).astype(np.float32))
    assert heatmaps.shape == (n, 8, 64, 64)
    assert heatmaps.dtype == np.float32
    np.testing.assert_allclose(heatmaps.sum(axis=(2, 3)), np.ones((n, 8)), rtol=1e-4)


def test_predict_follows_the_metadata_sizes(tmp_path: Path) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path, patch_size=24, heatmap_height=16, heatmap_width=20))
    assert model.predict(np.zeros((2, 3, 24, 24), np.float32)).shape == (2, 8, 16, 20)
    model.warm_up((1, 3))


def test_bright_patches_give_sharper_heatmaps_than_dark_ones(tmp_path: Path) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path))
    x = np.stack([np.full((3, 32, 32), v, np.float32) for v in (2.0, -2.0)])
    peak = model.predict(x).max(axis=(2, 3))
    assert np.all(peak[0] > 10 * peak[1])


def test_predict_is_deterministic_across_loads(tmp_path: Path) -> None:
    x = np.random.default_rng(1).normal(size=(3, 3, 32, 32)).astype(np.float32)
    a = OnnxModel.load(build_fixture_model(tmp_path / "a")).predict(x)
    b = OnnxModel.load(build_fixture_model(tmp_path / "b")).predict(x)
    np.testing.assert_array_equal(a, b)


def test_corrupt_file_is_a_model_load_error(tmp_path: Path) -> None:
    path = tmp_path / "broken" / MODEL_FILE
    path.parent.mkdir()
    path.write_bytes(b"not an onnx file")
    with pytest.raises(ModelLoadError, match="cannot load"):
        OnnxModel.load(path)


def test_truncated_file_is_a_model_load_error(tmp_path: Path) -> None:
    path = build_fixture_model(tmp_path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ModelLoadError):
        OnnxModel.load(path)


def test_missing_metadata_is_a_model_load_error(tmp_path: Path) -> None:
    path = write_model(tmp_path / "bare" / MODEL_FILE, fixture_graph(fixture_metadata()), {})
    with pytest.raises(ModelLoadError, match="no patchpose metadata"):
        OnnxModel.load(path)


def test_invalid_metadata_is_a_model_load_error(tmp_path: Path) -> None:
    props = fixture_metadata().to_props()
    props["patchpose.patch_size"] = '"big"'
    path = write_model(tmp_path / "bad" / MODEL_FILE, fixture_graph(fixture_metadata()), props)
    with pytest.raises(ModelLoadError, match="invalid patchpose metadata"):
        OnnxModel.load(path)


@pytest.mark.parametrize(
    ("graph_fields", "meta_fields", "match"),
    [
        ({"patch_size": 24}, {}, "input"),
        ({"heatmap_height": 32}, {}, "output"),
        ({}, {"input_name": "images"}, "input"),
        ({}, {"output_name": "maps"}, "output"),
    ],
)
def test_signature_mismatch_is_a_model_load_error(
    tmp_path: Path, graph_fields: dict[str, object], meta_fields: dict[str, object], match: str
) -> None:
    graph = fixture_graph(fixture_metadata(**graph_fields))
    meta: ModelMetadata = fixture_metadata(**meta_fields)
    path = write_model(tmp_path / "m" / MODEL_FILE, graph, meta.to_props())
    with pytest.raises(ModelLoadError, match=match):
        OnnxModel.load(path)


def test_find_model_files_sorted_and_only_model_onnx(tmp_path: Path) -> None:
    build_fixture_model(tmp_path, "zeta")
    build_fixture_model(tmp_path, "alpha")
    (tmp_path / "empty").mkdir()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "weights.onnx").write_bytes(b"")
    (tmp_path / MODEL_FILE).write_bytes(b"")
    found = find_model_files(tmp_path)
    assert [p.parent.name for p in found] == ["alpha", "zeta"]
    assert find_model_files(tmp_path / "missing") == []
