"""One object's network: an onnxruntime session plus the metadata the ONNX file carries."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from service.metadata import MetadataError, ModelMetadata
from service.ply import PlyError, TriangleMesh, read_ply_mesh

MODEL_FILE = "model.onnx"


class ModelLoadError(RuntimeError):
    """An ONNX file could not be loaded or does not match its own metadata."""


def find_model_files(models_dir: Path) -> list[Path]:
    """``models_dir/<name>/model.onnx`` files, sorted by name."""
    return sorted(p for p in Path(models_dir).glob(f"*/{MODEL_FILE}") if p.is_file())


def session_options(intra_op_threads: int | None) -> ort.SessionOptions:
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if intra_op_threads:
        opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = 1
    return opts


@dataclass
class OnnxModel:
    """A loaded network. ``predict`` maps inputs ``(N, 3, P, P)`` float32 to outputs ``(N, *meta.output_shape)``.

    Patch models: patches to heatmaps ``(N, 8, H, W)``; holistic baselines: resized regions to heatmaps or to
    the ``(N, 16)`` corners (:attr:`service.metadata.ModelMetadata.output_shape`).
    """

    path: Path
    meta: ModelMetadata
    session: ort.InferenceSession

    @classmethod
    def load(cls, path: Path, intra_op_threads: int | None = None) -> OnnxModel:
        """Load ``path`` and check its inputs and outputs against its metadata."""
        path = Path(path)
        try:
            session = ort.InferenceSession(
                str(path), sess_options=session_options(intra_op_threads), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own untyped errors for unreadable files
            raise ModelLoadError(f"{path}: onnxruntime cannot load it: {exc}") from exc
        try:
            meta = ModelMetadata.from_props(dict(session.get_modelmeta().custom_metadata_map))
        except MetadataError as exc:
            raise ModelLoadError(f"{path}: {exc}") from exc
        model = cls(path=path, meta=meta, session=session)
        model._check_signature()
        return model

    def _check_signature(self) -> None:
        m = self.meta
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        outputs = {o.name: o.shape for o in self.session.get_outputs()}
        want_in = [3, m.patch_size, m.patch_size]
        want_out = list(m.output_shape)
        if m.input_name not in inputs or list(inputs[m.input_name][1:]) != want_in:
            raise ModelLoadError(f"{self.path}: input {m.input_name!r} is {inputs}, metadata says [N, *{want_in}]")
        if m.output_name not in outputs or list(outputs[m.output_name][1:]) != want_out:
            raise ModelLoadError(f"{self.path}: output {m.output_name!r} is {outputs}, metadata says [N, *{want_out}]")

    @property
    def mesh_path(self) -> Path | None:
        return self.path.parent / self.meta.mesh_file if self.meta.mesh_file else None

    def load_mesh(self) -> TriangleMesh:
        """The object's mesh (``meta.mesh_file`` beside the ONNX file); :class:`ModelLoadError` if none is readable."""
        path = self.mesh_path
        if path is None:
            raise ModelLoadError(f"{self.path}: the model's metadata names no mesh file")
        try:
            return read_ply_mesh(path)
        except (OSError, PlyError) as exc:
            raise ModelLoadError(f"{self.path}: cannot read its mesh: {exc}") from exc

    def predict(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        """Outputs ``(N, *meta.output_shape)`` for normalised inputs ``(N, 3, P, P)``; ``N`` may be 0."""
        m = self.meta
        if len(patches) == 0:
            return np.zeros((0, *m.output_shape), dtype=np.float32)
        (out,) = self.session.run([m.output_name], {m.input_name: np.ascontiguousarray(patches, np.float32)})
        return np.asarray(out, dtype=np.float32)

    def warm_up(self, batch_sizes: tuple[int, ...] = (1, 64)) -> None:
        """Run each batch size once so the first request does not pay for allocation."""
        p = self.meta.patch_size
        for n in batch_sizes:
            self.predict(np.zeros((n, 3, p, p), dtype=np.float32))
