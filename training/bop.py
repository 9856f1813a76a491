"""Reading and writing datasets in the BOP format (https://bop.felk.cvut.cz/datasets/).

Layout (the same for real BOP datasets such as LineMOD, LM-O, YCB-V and for ``patchpose synth``)::

    ROOT/models/models_info.json         per obj id: diameter, min_x/y/z, size_x/y/z (mm),
                                         optional symmetries_discrete (flattened 4x4, mm) and
                                         symmetries_continuous ([{"axis": [3], "offset": [3]}])
    ROOT/models/obj_000001.ply
    ROOT/<split>/<scene_id:06d>/scene_camera.json   per im id: cam_K (9, row-major), depth_scale
    ROOT/<split>/<scene_id:06d>/scene_gt.json       per im id: [{cam_R_m2c (9), cam_t_m2c (3, mm), obj_id}]
    ROOT/<split>/<scene_id:06d>/scene_gt_info.json  per im id: [{bbox_obj, bbox_visib, px_count_all,
                                                    px_count_visib, visib_fract}]  (bboxes x, y, w, h)
    ROOT/<split>/<scene_id:06d>/rgb/{im_id:06d}.png (or .jpg)
    ROOT/<split>/<scene_id:06d>/mask/{im_id:06d}_{k:06d}.png        full silhouette of instance k
    ROOT/<split>/<scene_id:06d>/mask_visib/{im_id:06d}_{k:06d}.png  its visible part
    ROOT/<split>/<scene_id:06d>/depth/{im_id:06d}.png               optional, uint16, mm = value * depth_scale

Poses follow ``service.geometry``: ``X_c = R_m2c @ X_m + t_m2c`` in mm, OpenCV camera frame.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.geometry import bbox_corners

RGB_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")
EMPTY_BBOX = (-1, -1, -1, -1)


class BopFormatError(ValueError):
    """A BOP directory is missing a file or holds inconsistent annotations."""


@dataclass(frozen=True)
class ObjectInfo:
    """One entry of ``models_info.json``.

    Attributes:
        obj_id: BOP object id.
        diameter_mm: largest distance between two model points (mm).
        min_xyz: (3,) minimum corner of the model's axis-aligned box (mm).
        size_xyz: (3,) extent of that box (mm).
        symmetries_discrete: each (4, 4) model->model transform, translation in mm.
        symmetries_continuous: each ``{"axis": [3], "offset": [3]}`` (offset in mm).
    """

    obj_id: int
    diameter_mm: float
    min_xyz: NDArray[np.float64]
    size_xyz: NDArray[np.float64]
    symmetries_discrete: tuple[NDArray[np.float64], ...] = ()
    symmetries_continuous: tuple[dict[str, list[float]], ...] = ()

    def corners_3d(self) -> NDArray[np.float64]:
        """The 8 box corners (8, 3) in mm, in ``service.geometry``'s fixed corner order."""
        return bbox_corners(self.min_xyz, self.min_xyz + self.size_xyz)

    def to_json(self) -> dict[str, Any]:
        """This entry as BOP's ``models_info.json`` writes it."""
        out: dict[str, Any] = {"diameter": float(self.diameter_mm)}
        for axis, lo, size in zip("xyz", self.min_xyz, self.size_xyz, strict=True):
            out[f"min_{axis}"] = float(lo)
            out[f"size_{axis}"] = float(size)
        if self.symmetries_discrete:
            out["symmetries_discrete"] = [
                np.asarray(S, dtype=np.float64).reshape(16).tolist() for S in self.symmetries_discrete
            ]
        if self.symmetries_continuous:
            out["symmetries_continuous"] = [
                {"axis": [float(a) for a in s["axis"]], "offset": [float(o) for o in s["offset"]]}
                for s in self.symmetries_continuous
            ]
        return out

    @staticmethod
    def from_json(obj_id: int, entry: Mapping[str, Any]) -> ObjectInfo:
        """Parse one ``models_info.json`` entry; raises ``BopFormatError`` on missing keys."""
        try:
            min_xyz = np.array([entry["min_x"], entry["min_y"], entry["min_z"]], dtype=np.float64)
            size_xyz = np.array([entry["size_x"], entry["size_y"], entry["size_z"]], dtype=np.float64)
            diameter = float(entry["diameter"])
        except KeyError as exc:
            raise BopFormatError(f"models_info entry of obj {obj_id} lacks {exc.args[0]!r}") from exc
        discrete = tuple(np.asarray(S, dtype=np.float64).reshape(4, 4) for S in entry.get("symmetries_discrete", []))
        continuous = tuple(
            {"axis": [float(a) for a in s["axis"]], "offset": [float(o) for o in s.get("offset", [0, 0, 0])]}
            for s in entry.get("symmetries_continuous", [])
        )
        return ObjectInfo(obj_id, diameter, min_xyz, size_xyz, discrete, continuous)


@dataclass(frozen=True)
class GtInstance:
    """One annotated object instance of a frame.

    Attributes:
        obj_id: BOP object id.
        R_m2c: (3, 3) rotation model -> camera.
        t_m2c: (3,) translation model -> camera, mm.
        visib_fract: visible fraction of the silhouette (``px_count_visib / px_count_all``).
        bbox_obj: ``(x, y, w, h)`` px of the full silhouette, ``(-1, -1, -1, -1)`` when empty.
        bbox_visib: ``(x, y, w, h)`` px of the visible part, ``(-1, -1, -1, -1)`` when empty.
    """

    obj_id: int
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    visib_fract: float
    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]


@dataclass(frozen=True)
class Frame:
    """One image of a scene: intrinsics ``K`` (3, 3) and its annotated instances, in file order."""

    scene_id: int
    im_id: int
    K: NDArray[np.float64]
    instances: tuple[GtInstance, ...]


@dataclass(frozen=True)
class FrameAnnotation:
    """What the writer needs beyond a ``Frame``: pixel counts per instance and the depth scale.

    Attributes:
        frame: the frame and its instances.
        px_count_all: per instance, pixels of the full silhouette inside the image.
        px_count_visib: per instance, visible pixels.
        depth_scale: depth PNG value -> mm factor (BOP's ``depth_scale``).
    """

    frame: Frame
    px_count_all: tuple[int, ...]
    px_count_visib: tuple[int, ...]
    depth_scale: float = 1.0


def bbox_of_mask(mask: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    """Tight ``(x, y, w, h)`` px of the true pixels of ``mask`` (H, W); ``(-1, -1, -1, -1)`` when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return EMPTY_BBOX
    x0, y0 = int(xs.min()), int(ys.min())
    return (x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1)


def instance_from_masks(
    obj_id: int,
    R_m2c: NDArray[np.float64],
    t_m2c: NDArray[np.float64],
    mask: NDArray[np.bool_],
    mask_visib: NDArray[np.bool_],
) -> tuple[GtInstance, int, int]:
    """A ``GtInstance`` and its ``(px_count_all, px_count_visib)`` from the full and visible masks (H, W)."""
    px_all = int(np.count_nonzero(mask))
    px_visib = int(np.count_nonzero(mask_visib & mask))
    visib_fract = px_visib / px_all if px_all > 0 else 0.0
    inst = GtInstance(
        obj_id=obj_id,
        R_m2c=np.asarray(R_m2c, dtype=np.float64).reshape(3, 3),
        t_m2c=np.asarray(t_m2c, dtype=np.float64).reshape(3),
        visib_fract=visib_fract,
        bbox_obj=bbox_of_mask(mask),
        bbox_visib=bbox_of_mask(mask_visib & mask),
    )
    return inst, px_all, px_visib


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise BopFormatError(f"missing {path}")
    with path.open() as f:
        return json.load(f)


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write a JSON object one top-level key per line (BOP style), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    lines = [f" {json.dumps(str(k))}: {json.dumps(v)}" for k, v in data.items()]
    tmp.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    tmp.replace(path)


def read_models_info(path: Path) -> dict[int, ObjectInfo]:
    """Parse a ``models_info.json`` into ``{obj_id: ObjectInfo}``."""
    raw = _read_json(path)
    return {int(k): ObjectInfo.from_json(int(k), v) for k, v in sorted(raw.items(), key=lambda kv: int(kv[0]))}


def _read_image(path: Path, flags: int) -> NDArray[Any]:
    im = cv2.imread(str(path), flags)
    if im is None:
        raise BopFormatError(f"cannot read image {path}")
    return np.asarray(im)


class BopDataset:
    """One split of a BOP dataset on disk (``ROOT/<split>/<scene>/...``).

    Args:
        root: dataset root holding ``models/`` and the split folders.
        split: split folder name, e.g. ``"train"``, ``"test"``, ``"train_pbr"``.
    """

    def __init__(self, root: Path, split: str) -> None:
        self.root = Path(root)
        self.split = split
        self.split_dir = self.root / split
        if not self.split_dir.is_dir():
            raise BopFormatError(f"no split folder {self.split_dir}")
        self.models_info: dict[int, ObjectInfo] = read_models_info(self.root / "models" / "models_info.json")
        self._frames: list[Frame] | None = None

    def model_path(self, obj_id: int) -> Path:
        """``ROOT/models/obj_XXXXXX.ply`` of ``obj_id``."""
        return self.root / "models" / f"obj_{obj_id:06d}.ply"

    def scene_ids(self) -> list[int]:
        """The split's scene ids (folders named by six digits), sorted."""
        return sorted(int(p.name) for p in self.split_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    def _scene_frames(self, scene_id: int) -> list[Frame]:
        sdir = self.scene_dir(scene_id)
        cams = _read_json(sdir / "scene_camera.json")
        gts = _read_json(sdir / "scene_gt.json")
        infos = _read_json(sdir / "scene_gt_info.json")
        frames = []
        for key in sorted(gts, key=int):
            if key not in cams or key not in infos:
                raise BopFormatError(f"{sdir}: image {key} lacks a camera or gt_info entry")
            if len(gts[key]) != len(infos[key]):
                raise BopFormatError(f"{sdir}: image {key} has {len(gts[key])} gt but {len(infos[key])} gt_info")
            K = np.asarray(cams[key]["cam_K"], dtype=np.float64).reshape(3, 3)
            instances = tuple(
                GtInstance(
                    obj_id=int(gt["obj_id"]),
                    R_m2c=np.asarray(gt["cam_R_m2c"], dtype=np.float64).reshape(3, 3),
                    t_m2c=np.asarray(gt["cam_t_m2c"], dtype=np.float64).reshape(3),
                    visib_fract=float(info["visib_fract"]),
                    bbox_obj=_bbox4(info["bbox_obj"]),
                    bbox_visib=_bbox4(info["bbox_visib"]),
                )
                for gt, info in zip(gts[key], infos[key], strict=True)
            )
            frames.append(Frame(scene_id=scene_id, im_id=int(key), K=K, instances=instances))
        return frames

    def frames(self) -> list[Frame]:
        """Every frame of every scene of the split, sorted by ``(scene_id, im_id)``."""
        if self._frames is None:
            self._frames = [f for sid in self.scene_ids() for f in self._scene_frames(sid)]
        return list(self._frames)

    def rgb_path(self, frame: Frame) -> Path:
        """The colour image of ``frame`` (``.png``, ``.jpg``, ... whichever exists)."""
        base = self.scene_dir(frame.scene_id) / "rgb" / f"{frame.im_id:06d}"
        for ext in RGB_EXTENSIONS:
            p = base.with_suffix(ext)
            if p.is_file():
                return p
        raise BopFormatError(f"no rgb image {base}.{{png,jpg,...}}")

    def rgb(self, frame: Frame) -> NDArray[np.uint8]:
        """The colour image (H, W, 3) uint8, RGB order."""
        im = _read_image(self.rgb_path(frame), cv2.IMREAD_COLOR)
        return np.ascontiguousarray(im[:, :, ::-1])

    def _mask(self, folder: str, frame: Frame, k: int) -> NDArray[np.bool_]:
        if not 0 <= k < len(frame.instances):
            raise IndexError(f"frame {frame.scene_id}/{frame.im_id} has {len(frame.instances)} instances, asked {k}")
        path = self.scene_dir(frame.scene_id) / folder / f"{frame.im_id:06d}_{k:06d}.png"
        return _read_image(path, cv2.IMREAD_GRAYSCALE) > 127

    def mask(self, frame: Frame, k: int) -> NDArray[np.bool_]:
        """Full silhouette (H, W) of instance ``k`` of ``frame``."""
        return self._mask("mask", frame, k)

    def mask_visib(self, frame: Frame, k: int) -> NDArray[np.bool_]:
        """Visible part (H, W) of instance ``k`` of ``frame``."""
        return self._mask("mask_visib", frame, k)

    def depth_mm(self, frame: Frame) -> NDArray[np.float64]:
        """Depth (H, W) in mm (0 where unknown), from ``depth/`` and the frame's ``depth_scale``."""
        sdir = self.scene_dir(frame.scene_id)
        cams = _read_json(sdir / "scene_camera.json")
        scale = float(cams[str(frame.im_id)].get("depth_scale", 1.0))
        raw = _read_image(sdir / "depth" / f"{frame.im_id:06d}.png", cv2.IMREAD_UNCHANGED)
        return raw.astype(np.float64) * scale


def _bbox4(v: Sequence[Any]) -> tuple[int, int, int, int]:
    if len(v) != 4:
        raise BopFormatError(f"bbox must have 4 numbers, got {v!r}")
    return (int(v[0]), int(v[1]), int(v[2]), int(v[3]))


class BopWriter:
    """Writes one split of a BOP dataset; ``BopDataset`` reads it back.

    Images are written per frame (``write_images``, safe from several worker processes since each
    writes its own files); a scene's JSON files are written once its frames are known (``write_scene``).

    Args:
        root: dataset root.
        split: split folder name.
        rgb_ext: ``".png"`` or ``".jpg"``.
        png_compression: zlib level 0-9 for PNGs (output bytes are deterministic for a level).
        jpg_quality: JPEG quality 0-100.
    """

    def __init__(
        self, root: Path, split: str, rgb_ext: str = ".png", png_compression: int = 1, jpg_quality: int = 95
    ) -> None:
        if rgb_ext not in (".png", ".jpg"):
            raise ValueError(f"rgb_ext must be '.png' or '.jpg', got {rgb_ext!r}")
        self.root = Path(root)
        self.split = split
        self.rgb_ext = rgb_ext
        self.png_params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        self.jpg_params = [cv2.IMWRITE_JPEG_QUALITY, int(jpg_quality)]

    def model_path(self, obj_id: int) -> Path:
        """Where the model PLY of ``obj_id`` goes: ``ROOT/models/obj_XXXXXX.ply``."""
        return self.root / "models" / f"obj_{obj_id:06d}.ply"

    def scene_dir(self, scene_id: int) -> Path:
        return self.root / self.split / f"{scene_id:06d}"

    def write_models_info(self, infos: Mapping[int, ObjectInfo]) -> Path:
        """Write (merging into an existing file, new entries win) ``ROOT/models/models_info.json``."""
        path = self.root / "models" / "models_info.json"
        merged: dict[str, Any] = _read_json(path) if path.is_file() else {}
        for obj_id, info in infos.items():
            if info.obj_id != obj_id:
                raise ValueError(f"models_info key {obj_id} holds obj {info.obj_id}")
            merged[str(obj_id)] = info.to_json()
        _write_json(path, {k: merged[k] for k in sorted(merged, key=int)})
        return path

    def _imwrite(self, path: Path, im: NDArray[Any], params: list[int]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        ok, buf = cv2.imencode(path.suffix, im, params)
        if not ok:
            raise OSError(f"cannot encode {path}")
        path.write_bytes(buf.tobytes())

    def write_images(
        self,
        scene_id: int,
        im_id: int,
        rgb: NDArray[np.uint8],
        masks: Sequence[NDArray[np.bool_]],
        masks_visib: Sequence[NDArray[np.bool_]],
        depth_mm: NDArray[np.floating[Any]] | None = None,
        depth_scale: float = 1.0,
    ) -> None:
        """Write a frame's ``rgb`` (H, W, 3) RGB, per-instance masks (H, W) and optional depth (H, W) mm."""
        if len(masks) != len(masks_visib):
            raise ValueError("need one visible mask per full mask")
        sdir = self.scene_dir(scene_id)
        params = self.png_params if self.rgb_ext == ".png" else self.jpg_params
        self._imwrite(sdir / "rgb" / f"{im_id:06d}{self.rgb_ext}", np.ascontiguousarray(rgb[:, :, ::-1]), params)
        for k, (m, mv) in enumerate(zip(masks, masks_visib, strict=True)):
            name = f"{im_id:06d}_{k:06d}.png"
            self._imwrite(sdir / "mask" / name, np.where(m, 255, 0).astype(np.uint8), self.png_params)
            self._imwrite(sdir / "mask_visib" / name, np.where(mv & m, 255, 0).astype(np.uint8), self.png_params)
        if depth_mm is not None:
            raw = np.round(np.asarray(depth_mm, dtype=np.float64) / depth_scale)
            if raw.max(initial=0) > np.iinfo(np.uint16).max:
                raise ValueError(f"depth exceeds uint16 at depth_scale {depth_scale}")
            self._imwrite(sdir / "depth" / f"{im_id:06d}.png", raw.astype(np.uint16), self.png_params)

    def write_scene(self, scene_id: int, annotations: Sequence[FrameAnnotation]) -> None:
        """Write ``scene_camera.json``, ``scene_gt.json`` and ``scene_gt_info.json`` of one scene."""
        cams: dict[str, Any] = {}
        gts: dict[str, Any] = {}
        infos: dict[str, Any] = {}
        for ann in sorted(annotations, key=lambda a: a.frame.im_id):
            f = ann.frame
            if f.scene_id != scene_id:
                raise ValueError(f"frame of scene {f.scene_id} given to scene {scene_id}")
            if not len(f.instances) == len(ann.px_count_all) == len(ann.px_count_visib):
                raise ValueError("need pixel counts for every instance")
            key = str(f.im_id)
            cams[key] = {"cam_K": np.asarray(f.K, dtype=np.float64).reshape(9).tolist(), "depth_scale": ann.depth_scale}
            gts[key] = [
                {
                    "cam_R_m2c": inst.R_m2c.reshape(9).tolist(),
                    "cam_t_m2c": inst.t_m2c.reshape(3).tolist(),
                    "obj_id": int(inst.obj_id),
                }
                for inst in f.instances
            ]
            infos[key] = [
                {
                    "bbox_obj": list(inst.bbox_obj),
                    "bbox_visib": list(inst.bbox_visib),
                    "px_count_all": int(n_all),
                    "px_count_valid": int(n_all),
                    "px_count_visib": int(n_vis),
                    "visib_fract": float(inst.visib_fract),
                }
                for inst, n_all, n_vis in zip(f.instances, ann.px_count_all, ann.px_count_visib, strict=True)
            ]
        sdir = self.scene_dir(scene_id)
        _write_json(sdir / "scene_camera.json", cams)
        _write_json(sdir / "scene_gt.json", gts)
        _write_json(sdir / "scene_gt_info.json", infos)
