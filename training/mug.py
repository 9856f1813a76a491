"""The fit benchmark's object: a textured mug with a thin handle, which no bundled model has seen.

``patchpose fit`` is measured on it (``docs/fit.md``): a body of revolution whose handle and printed label break the
symmetry, a thin part (the handle's tube is 12 mm thick) and an open top whose inside is visible from above. Made
procedurally and deterministically (no downloads), written as OBJ + MTL + PNG with an ``object.json`` sidecar (no
symmetry) into ``training/assets/objects/mug/``. Regenerate with ``python -m training.mug [OUT_DIR]``.

Model frame: the body's axis is z (the base at z = -height / 2), the handle on +x; mm.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from training.demo_objects import ASSETS_DIR, ObjectSidecar, save_obj
from training.mesh import Mesh, mesh_from_arrays

MUG_OBJ_ID = 4
MUG_FILE = "mug.obj"

# The texture atlas: the side label on u in [0, LABEL_U), flat colours in the right-hand column.
LABEL_U = 0.75
FLAT_COLOURS = {  # name: (v of its cell centre, RGB)
    "rim": (0.875, (236, 232, 222)),
    "inside": (0.625, (205, 200, 190)),
    "handle": (0.375, (28, 70, 150)),
    "base": (0.125, (150, 120, 90)),
}


def _mug_texture(height_px: int = 256, width_px: int = 512) -> NDArray[np.uint8]:
    """Atlas (height_px, width_px, 3) RGB: the label around the body (row 0 = top of the mug) and flat colours."""
    tex = np.zeros((height_px, width_px, 3), np.uint8)
    label_w = int(width_px * LABEL_U)
    side = np.full((height_px, label_w, 3), (236, 232, 222), np.uint8)  # glazed ceramic
    cv2.rectangle(side, (0, int(0.10 * height_px)), (label_w, int(0.16 * height_px)), (28, 70, 150), -1)
    cv2.rectangle(side, (0, int(0.86 * height_px)), (label_w, int(0.90 * height_px)), (28, 70, 150), -1)
    # one printed panel opposite the handle and a different one on each side of it: no turn looks the same
    cv2.circle(side, (label_w // 2, height_px // 2), height_px // 6, (200, 40, 40), -1)
    cv2.putText(
        side,
        "PP",
        (label_w // 2 - 34, height_px // 2 + 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        1.3,
        (250, 250, 250),
        3,
        cv2.LINE_AA,
    )
    for k in range(6):
        x = label_w // 8 + k * 9
        cv2.line(side, (x, int(0.25 * height_px)), (x + 20, int(0.75 * height_px)), (40, 150, 70), 4)
    for k, (dx, dy) in enumerate([(0, 0), (14, 30), (-10, 60), (20, 90), (4, 120)]):
        cv2.circle(side, (int(0.80 * label_w) + dx, int(0.25 * height_px) + dy), 6 + k, (240, 190, 40), -1)
    cv2.putText(
        side,
        "MUG",
        (int(0.30 * label_w), int(0.80 * height_px)),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.8,
        (30, 30, 30),
        2,
        cv2.LINE_AA,
    )
    tex[:, :label_w] = side
    for v, colour in FLAT_COLOURS.values():
        row = int((1.0 - v) * height_px)
        tex[max(row - height_px // 8, 0) : row + height_px // 8, label_w:] = colour
    return tex


def _flat_uv(name: str, n: int) -> NDArray[np.float64]:
    v = FLAT_COLOURS[name][0]
    return np.tile([(LABEL_U + 1.0) / 2.0, v], (n, 1))


def _lathe(
    profile: NDArray[np.float64], n_seg: int, outward: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """Revolve ``profile`` (K, 2) of (radius, z) about z: vertices (K * (n_seg + 1), 3), normals, faces, angles."""
    angles = np.linspace(0.0, 2 * np.pi, n_seg + 1)
    r, z = profile[:, 0], profile[:, 1]
    ca, sa = np.cos(angles), np.sin(angles)
    verts = np.stack(
        [r[:, None] * ca[None], r[:, None] * sa[None], np.broadcast_to(z[:, None], (len(r), n_seg + 1))], axis=-1
    ).reshape(-1, 3)
    sign = 1.0 if outward else -1.0
    norms = sign * np.stack(
        [
            np.broadcast_to(ca, (len(r), n_seg + 1)),
            np.broadcast_to(sa, (len(r), n_seg + 1)),
            np.zeros((len(r), n_seg + 1)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    idx = np.arange(len(r) * (n_seg + 1)).reshape(len(r), n_seg + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.stack([a, b, c, a, c, d], axis=-1).reshape(-1, 3)
    return verts, norms, faces if outward else faces[:, ::-1], angles


def _disc(r_in: float, r_out: float, z: float, n_seg: int, up: bool) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Annulus (or disc when ``r_in`` is 0) at height ``z``: vertices (2 * n_seg, 3), faces facing +z if ``up``."""
    angles = np.arange(n_seg) * 2 * np.pi / n_seg
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(n_seg)], axis=1)
    inner = ring * max(r_in, 1e-3)
    outer = ring * r_out
    verts = np.concatenate([inner, outer]) + np.array([0.0, 0.0, z])
    i, o = np.arange(n_seg), np.arange(n_seg) + n_seg
    i1, o1 = np.roll(i, -1), np.roll(o, -1)
    faces = np.concatenate([np.stack([i, o, o1], 1), np.stack([i, o1, i1], 1)])
    return verts, faces if up else faces[:, ::-1]


def make_mug(
    radius_mm: float = 40.0,
    height_mm: float = 95.0,
    wall_mm: float = 4.0,
    handle_radius_mm: float = 26.0,
    tube_radius_mm: float = 6.0,
    n_seg: int = 48,
) -> Mesh:
    """A mug along z centred at the origin, handle on +x: open top, 4 mm wall, a floor 10 mm above the base."""
    half = height_mm / 2
    verts: list[NDArray[np.float64]] = []
    norms: list[NDArray[np.float64]] = []
    uvs: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []

    def add(v: NDArray[np.float64], n: NDArray[np.float64], uv: NDArray[np.float64], f: NDArray[np.int64]) -> None:
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        norms.append(n)
        uvs.append(uv)

    zs = np.linspace(-half, half, 8)
    v, n, f, angles = _lathe(np.stack([np.full_like(zs, radius_mm), zs], 1), n_seg, outward=True)
    u = np.broadcast_to(angles / (2 * np.pi) * LABEL_U * 0.999, (len(zs), n_seg + 1)).ravel()
    vv = np.broadcast_to(((zs + half) / height_mm)[:, None], (len(zs), n_seg + 1)).ravel()
    add(v, n, np.stack([u, vv], 1), f)
    floor = -half + 10.0
    zin = np.linspace(floor, half, 4)
    v, n, f, _ = _lathe(np.stack([np.full_like(zin, radius_mm - wall_mm), zin], 1), n_seg, outward=False)
    add(v, n, _flat_uv("inside", len(v)), f)
    for r_in, r_out, z, up, name in [
        (radius_mm - wall_mm, radius_mm, half, True, "rim"),
        (0.0, radius_mm - wall_mm, floor, True, "inside"),
        (0.0, radius_mm, -half, False, "base"),
    ]:
        v, f = _disc(r_in, r_out, z, n_seg, up)
        add(v, np.tile([0.0, 0.0, 1.0 if up else -1.0], (len(v), 1)), _flat_uv(name, len(v)), f)
    # handle: a half torus in the x-z plane, its ends sunk into the wall
    n_arc, n_tube = 24, 12
    arc = np.linspace(-np.pi / 2 - 0.25, np.pi / 2 + 0.25, n_arc)
    tube = np.linspace(0.0, 2 * np.pi, n_tube + 1)
    centre_x = radius_mm - 4.0
    spine = np.stack([centre_x + handle_radius_mm * np.cos(arc), np.zeros(n_arc), handle_radius_mm * np.sin(arc)], 1)
    radial = np.stack([np.cos(arc), np.zeros(n_arc), np.sin(arc)], 1)
    ey = np.array([0.0, 1.0, 0.0])
    dirs = radial[:, None, :] * np.cos(tube)[None, :, None] + ey[None, None, :] * np.sin(tube)[None, :, None]
    hv = (spine[:, None, :] + tube_radius_mm * dirs).reshape(-1, 3)
    idx = np.arange(n_arc * (n_tube + 1)).reshape(n_arc, n_tube + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    hf = np.stack([a, b, c, a, c, d], axis=-1).reshape(-1, 3)
    e1, e2 = hv[hf[0, 1]] - hv[hf[0, 0]], hv[hf[0, 2]] - hv[hf[0, 0]]
    if np.dot(np.cross(e1, e2), dirs.reshape(-1, 3)[hf[0, 0]]) < 0:
        hf = hf[:, ::-1]
    add(hv, dirs.reshape(-1, 3), _flat_uv("handle", len(hv)), hf)
    return mesh_from_arrays(
        np.concatenate(verts),
        np.concatenate(faces),
        uv=np.concatenate(uvs),
        texture=_mug_texture(),
        normals=np.concatenate(norms),
    )


def write_mug(out_dir: Path = ASSETS_DIR) -> Path:
    """Write the mug into ``out_dir/mug/`` (OBJ, MTL, PNG and ``object.json``); returns the sidecar's path."""
    folder = Path(out_dir) / "mug"
    folder.mkdir(parents=True, exist_ok=True)
    save_obj(make_mug(), folder / MUG_FILE)
    return ObjectSidecar(name="mug", obj_id=MUG_OBJ_ID, mesh=MUG_FILE).write(folder)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    print(write_mug(Path(args[0]) if args else ASSETS_DIR))
    return 0


if __name__ == "__main__":
    sys.exit(main())
