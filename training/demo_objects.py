"""The three demo objects, made procedurally and deterministically (no downloads).

* ``box`` (obj id 1): a printed carton 100 x 70 x 45 mm, every face printed differently (UV texture, OBJ).
* ``duck`` (obj id 2): an irregular blobby duck ~110 mm from deformed ellipsoids, no symmetry (vertex colours, PLY).
* ``can`` (obj id 3): a can 66 mm in diameter and 120 mm tall along z, banded texture that depends on height
  only, so it has a continuous symmetry about z (UV texture, OBJ).

Each object lives in ``training/assets/objects/<name>/`` with its mesh and an ``object.json`` sidecar
(name, obj_id, mesh file, units, symmetries) read by ``training.synth``. Regenerate with
``python -m training.demo_objects [OUT_DIR]``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh
from numpy.typing import NDArray

from training.mesh import Mesh, mesh_from_arrays, save_ply

ASSETS_DIR = Path(__file__).resolve().parent / "assets" / "objects"
SIDECAR_NAME = "object.json"


@dataclass(frozen=True)
class ObjectSidecar:
    """What ``object.json`` says about a demo (or user) object.

    Attributes:
        name: short name, e.g. ``"can"``.
        obj_id: BOP object id.
        mesh: mesh file name, relative to the sidecar.
        units_to_mm: factor from the mesh file's units to mm.
        symmetries_continuous: ``{"axis": [3], "offset": [3] mm}`` entries (BOP format).
        symmetries_discrete: flattened (16,) 4x4 model->model transforms, mm (BOP format).
    """

    name: str
    obj_id: int
    mesh: str
    units_to_mm: float = 1.0
    symmetries_continuous: tuple[dict[str, list[float]], ...] = ()
    symmetries_discrete: tuple[tuple[float, ...], ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "obj_id": self.obj_id,
            "mesh": self.mesh,
            "units_to_mm": self.units_to_mm,
            "symmetries_continuous": list(self.symmetries_continuous),
            "symmetries_discrete": [list(s) for s in self.symmetries_discrete],
        }

    def write(self, folder: Path) -> Path:
        """Write this sidecar as ``folder/object.json``; returns its path."""
        path = Path(folder) / SIDECAR_NAME
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path

    @staticmethod
    def read(path: Path) -> ObjectSidecar:
        raw = json.loads(Path(path).read_text())
        return ObjectSidecar(
            name=str(raw["name"]),
            obj_id=int(raw["obj_id"]),
            mesh=str(raw["mesh"]),
            units_to_mm=float(raw.get("units_to_mm", 1.0)),
            symmetries_continuous=tuple(
                {"axis": [float(a) for a in s["axis"]], "offset": [float(o) for o in s.get("offset", [0, 0, 0])]}
                for s in raw.get("symmetries_continuous", [])
            ),
            symmetries_discrete=tuple(tuple(float(x) for x in s) for s in raw.get("symmetries_discrete", [])),
        )


DEMO_OBJECTS: dict[str, tuple[int, str]] = {"box": (1, "box.obj"), "duck": (2, "duck.ply"), "can": (3, "can.obj")}


def demo_mesh_path(name: str) -> Path:
    """Committed mesh file of demo object ``name`` (``box``, ``duck`` or ``can``)."""
    if name not in DEMO_OBJECTS:
        raise KeyError(f"unknown demo object {name!r}; known: {sorted(DEMO_OBJECTS)}")
    return ASSETS_DIR / name / DEMO_OBJECTS[name][1]


# ----------------------------------------------------------------------------------------------- box


def _box_texture(rng: np.random.Generator, cell: int = 128) -> NDArray[np.uint8]:
    """Atlas (2 * cell, 3 * cell, 3) RGB: one differently printed panel per box face."""
    tex = np.zeros((2 * cell, 3 * cell, 3), np.uint8)
    palette = [(200, 40, 40), (30, 90, 180), (240, 200, 40), (40, 150, 70), (235, 235, 230), (120, 60, 150)]
    labels = ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]
    for i in range(6):
        r, c = divmod(i, 3)
        panel = np.zeros((cell, cell, 3), np.uint8)
        panel[:] = palette[i]
        accent = tuple(int(x) for x in (255 - np.array(palette[i])) // 2 + 60)
        kind = i % 3
        if kind == 0:
            for k in range(0, cell, 16):
                cv2.line(panel, (k, 0), (k + cell // 2, cell), accent, 4)
        elif kind == 1:
            cv2.circle(panel, (cell // 3, cell // 3), cell // 5, accent, -1)
            cv2.rectangle(panel, (cell // 2, cell // 2), (cell - 10, cell - 20), accent, 3)
        else:
            for _ in range(12):
                x, y = (int(v) for v in rng.integers(0, cell, 2))
                cv2.circle(panel, (x, y), int(rng.integers(3, 12)), accent, -1)
        cv2.putText(panel, labels[i], (8, cell - 12), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (20, 20, 20), 3, cv2.LINE_AA)
        cv2.putText(panel, "PP", (cell - 52, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (250, 250, 250), 2, cv2.LINE_AA)
        cv2.rectangle(panel, (0, 0), (cell - 1, cell - 1), (30, 30, 30), 2)
        tex[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = panel
    return tex


def make_box(size_mm: Sequence[float] = (100.0, 70.0, 45.0), n: int = 12) -> Mesh:
    """Carton of ``size_mm`` (x, y, z) centred at the origin; each face an ``n`` x ``n`` grid, UV-textured."""
    rng = np.random.default_rng(1)
    half = np.asarray(size_mm, dtype=np.float64) / 2.0
    verts: list[NDArray[np.float64]] = []
    uvs: list[NDArray[np.float64]] = []
    norms: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []
    # (normal axis, sign, u axis, v axis) per face, atlas cell index = face index
    specs = [(0, 1, 1, 2), (0, -1, 1, 2), (1, 1, 0, 2), (1, -1, 0, 2), (2, 1, 0, 1), (2, -1, 0, 1)]
    g = np.linspace(0.0, 1.0, n + 1)
    gu, gv = np.meshgrid(g, g, indexing="xy")
    for i, (ax, sign, ua, va) in enumerate(specs):
        normal = np.eye(3)[ax] * sign
        right = np.cross(np.eye(3)[va], normal)  # u runs to the right seen from outside: text reads upright
        p = np.zeros((gu.size, 3))
        p[:, ax] = sign * half[ax]
        p[:, ua] = (gu.ravel() * 2 - 1) * half[ua] * right[ua]
        p[:, va] = (gv.ravel() * 2 - 1) * half[va]
        r, c = divmod(i, 3)
        inset = 0.02
        u = (c + inset + gu.ravel() * (1 - 2 * inset)) / 3.0
        v = 1.0 - (r + inset + (1 - gv.ravel()) * (1 - 2 * inset)) / 2.0
        base = sum(len(x) for x in verts)
        idx = np.arange(gu.size).reshape(n + 1, n + 1) + base
        a, b, cc, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
        quad = np.stack([a, b, cc, a, cc, d], axis=-1).reshape(-1, 3)
        # orient counter-clockwise seen from outside
        e1 = p[quad[0, 1] - base] - p[quad[0, 0] - base]
        e2 = p[quad[0, 2] - base] - p[quad[0, 0] - base]
        if np.dot(np.cross(e1, e2), normal) < 0:
            quad = quad[:, ::-1]
        verts.append(p)
        uvs.append(np.stack([u, v], axis=1))
        norms.append(np.tile(normal, (gu.size, 1)))
        faces.append(quad)
    return mesh_from_arrays(
        np.concatenate(verts),
        np.concatenate(faces),
        uv=np.concatenate(uvs),
        texture=_box_texture(rng),
        normals=np.concatenate(norms),
    )


# ---------------------------------------------------------------------------------------------- duck


def _ray_exit(d: NDArray[np.float64], centre: NDArray[np.float64], axes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Largest ``t`` with ``t * d`` on the ellipsoid (centre, semi-axes), for unit rays ``d`` (N, 3); -inf if missed."""
    a = ((d / axes) ** 2).sum(axis=1)
    b = -2.0 * ((d * centre) / axes**2).sum(axis=1)
    c = ((centre / axes) ** 2).sum() - 1.0
    disc = b * b - 4 * a * c
    t = np.full(len(d), -np.inf)
    ok = disc >= 0
    t[ok] = (-b[ok] + np.sqrt(disc[ok])) / (2 * a[ok])
    return t


def make_duck(target_size_mm: float = 110.0) -> Mesh:
    """An irregular duck: union of ellipsoids seen from the body centre, with asymmetric head, wing and spots."""
    rng = np.random.default_rng(2)
    sphere = trimesh.creation.icosphere(subdivisions=4)
    d = np.asarray(sphere.vertices, dtype=np.float64)
    parts = [  # centre, semi-axes (mm, before scaling), colour
        ((0.0, 0.0, 0.0), (50.0, 32.0, 27.0), (0.95, 0.80, 0.15)),  # body
        ((33.0, 6.0, 30.0), (18.0, 17.0, 18.0), (0.95, 0.82, 0.18)),  # head, tilted to +y
        ((53.0, 8.0, 29.0), (13.0, 7.0, 4.0), (0.95, 0.45, 0.05)),  # beak
        ((-47.0, -3.0, 14.0), (12.0, 9.0, 9.0), (0.90, 0.75, 0.12)),  # tail
        ((-4.0, 26.0, 6.0), (26.0, 10.0, 13.0), (0.75, 0.55, 0.10)),  # one wing only (+y)
    ]
    ts = np.stack([_ray_exit(d, np.array(c), np.array(a)) for c, a, _ in parts], axis=1)
    owner = np.argmax(ts, axis=1)
    radius = ts.max(axis=1)
    bumps = 1.0 + 0.03 * np.sin(5 * d[:, 0] + 2) * np.cos(4 * d[:, 1] - 1) * np.sin(3 * d[:, 2] + 0.5)
    verts = d * (radius * bumps)[:, None]
    colors = np.array([parts[i][2] for i in owner], dtype=np.float64)
    spots = rng.normal(size=(25, 3))
    spots /= np.linalg.norm(spots, axis=1, keepdims=True)
    near_spot = (d @ spots.T).max(axis=1) > 0.975
    body = owner == 0
    colors[near_spot & body] = (0.55, 0.30, 0.10)
    eye = np.array([44.0, 19.0, 38.0])
    colors[np.linalg.norm(verts - eye, axis=1) < 4.5] = (0.05, 0.05, 0.08)
    belly = (verts[:, 2] < -16) & body
    colors[belly] = (0.98, 0.95, 0.85)
    verts -= (verts.min(axis=0) + verts.max(axis=0)) / 2.0
    verts *= target_size_mm / float(np.ptp(verts, axis=0).max())
    faces = np.asarray(sphere.faces)
    return mesh_from_arrays(verts, faces, colors=colors)


# ----------------------------------------------------------------------------------------------- can


def _can_texture(height_px: int = 256) -> NDArray[np.uint8]:
    """(height_px, 64, 3): left half = side colour by height (top row = top of can), right half = lid by radius."""
    tex = np.zeros((height_px, 64, 3), np.uint8)
    bands = [  # (from, to) fraction of height measured from the top, colour
        (0.00, 0.05, (190, 190, 195)),
        (0.05, 0.30, (200, 25, 35)),
        (0.30, 0.34, (250, 250, 250)),
        (0.34, 0.38, (30, 60, 160)),
        (0.38, 0.62, (250, 250, 250)),
        (0.62, 0.66, (30, 60, 160)),
        (0.66, 0.90, (200, 25, 35)),
        (0.90, 0.95, (240, 200, 40)),
        (0.95, 1.00, (190, 190, 195)),
    ]
    rows = (np.arange(height_px) + 0.5) / height_px
    for lo, hi, colour in bands:
        tex[(rows >= lo) & (rows < hi), :32] = colour
    radius = (np.arange(32) + 0.5) / 32
    lid = np.where(np.abs(radius - 0.85)[:, None] < 0.05, 120, 200) * np.ones(3)
    lid[radius < 0.2] = (170, 170, 175)
    tex[:, 32:] = lid[None, :, :].astype(np.uint8)
    return tex


def make_can(radius_mm: float = 33.0, height_mm: float = 120.0, n_seg: int = 64, n_rows: int = 12) -> Mesh:
    """Can along z centred at the origin; texture depends on height (side) and radius (lids) only."""
    angles = np.arange(n_seg) * 2 * np.pi / n_seg
    zs = np.linspace(-height_mm / 2, height_mm / 2, n_rows + 1)
    verts: list[NDArray[np.float64]] = []
    uvs: list[NDArray[np.float64]] = []
    norms: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []
    # side: grid (rows x segments), smooth radial normals, u fixed in the side half of the texture
    ca, sa = np.cos(angles), np.sin(angles)
    za, aa = np.meshgrid(zs, np.arange(n_seg), indexing="ij")
    side = np.stack([radius_mm * ca[aa], radius_mm * sa[aa], za], axis=-1).reshape(-1, 3)
    verts.append(side)
    norms.append(np.stack([ca[aa], sa[aa], np.zeros_like(za)], axis=-1).reshape(-1, 3))
    uvs.append(np.stack([np.full(za.size, 0.25), (za.ravel() + height_mm / 2) / height_mm], axis=1))
    idx = np.arange(za.size).reshape(n_rows + 1, n_seg)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    faces.append(np.stack([a, b, c, a, c, d], axis=-1).reshape(-1, 3))
    # lids: centre + 4 rings each, u encodes the radius in the lid half of the texture
    for sign in (1.0, -1.0):
        base = sum(len(x) for x in verts)
        ring_r = np.linspace(0.0, 1.0, 5)[1:]
        pts = [np.array([[0.0, 0.0, sign * height_mm / 2]])]
        uv = [np.array([[0.5 + 0.5 / 64, 0.5]])]
        for rr in ring_r:
            pts.append(np.stack([rr * radius_mm * ca, rr * radius_mm * sa, np.full(n_seg, sign * height_mm / 2)], 1))
            uv.append(np.stack([np.full(n_seg, 0.5 + 0.5 * rr * (63 / 64)), np.full(n_seg, 0.5)], 1))
        p = np.concatenate(pts)

        def ring(k: int, base: int = base) -> NDArray[np.int64]:
            return base + 1 + k * n_seg + np.arange(n_seg)

        tri = [np.stack([np.full(n_seg, base), ring(0), np.roll(ring(0), -1)], 1)]
        for k in range(len(ring_r) - 1):
            r0, r1 = ring(k), ring(k + 1)
            tri.append(np.stack([r0, r1, np.roll(r1, -1)], 1))
            tri.append(np.stack([r0, np.roll(r1, -1), np.roll(r0, -1)], 1))
        t = np.concatenate(tri)
        faces.append(t if sign > 0 else t[:, ::-1])
        verts.append(p)
        uvs.append(np.concatenate(uv))
        norms.append(np.tile([0.0, 0.0, sign], (len(p), 1)))
    return mesh_from_arrays(
        np.concatenate(verts),
        np.concatenate(faces),
        uv=np.concatenate(uvs),
        texture=_can_texture(),
        normals=np.concatenate(norms),
    )


# --------------------------------------------------------------------------------------------- files


def save_obj(mesh: Mesh, path: Path) -> None:
    """Write a textured ``mesh`` as OBJ + MTL + PNG (``<stem>.mtl``, ``<stem>.png``) next to ``path``."""
    if not mesh.textured:
        raise ValueError("save_obj writes textured meshes; use save_ply for vertex colours")
    path = Path(path)
    stem = path.stem
    lines = [f"mtllib {stem}.mtl", "o " + stem]
    lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in mesh.vertices]
    lines += [f"vt {u:.5f} {v:.5f}" for u, v in mesh.uv]
    lines += [f"vn {x:.4f} {y:.4f} {z:.4f}" for x, y, z in mesh.normals]
    lines.append("usemtl material0")
    lines += [f"f {a + 1}/{a + 1}/{a + 1} {b + 1}/{b + 1}/{b + 1} {c + 1}/{c + 1}/{c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    mtl = ["newmtl material0", "Ka 1 1 1", "Kd 1 1 1", "Ks 0 0 0", "d 1", "illum 1", f"map_Kd {stem}.png"]
    path.with_suffix(".mtl").write_text("\n".join(mtl) + "\n")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(mesh.texture[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise OSError(f"cannot encode texture for {path}")
    path.with_suffix(".png").write_bytes(buf.tobytes())


CAN_SYMMETRY = ({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]},)


def write_demo_objects(out_dir: Path = ASSETS_DIR) -> list[Path]:
    """Make the three demo objects under ``out_dir/<name>/``; returns the sidecar paths."""
    made = {"box": make_box(), "duck": make_duck(), "can": make_can()}
    sidecars = []
    for name, mesh in made.items():
        obj_id, file_name = DEMO_OBJECTS[name]
        folder = Path(out_dir) / name
        folder.mkdir(parents=True, exist_ok=True)
        if file_name.endswith(".obj"):
            save_obj(mesh, folder / file_name)
        else:
            save_ply(mesh, folder / file_name)
        sidecar = ObjectSidecar(
            name=name, obj_id=obj_id, mesh=file_name, symmetries_continuous=CAN_SYMMETRY if name == "can" else ()
        )
        sidecars.append(sidecar.write(folder))
    return sidecars


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else ASSETS_DIR
    for p in write_demo_objects(out):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
