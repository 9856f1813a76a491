"""Reading a triangle mesh from a PLY file (ASCII or binary) with numpy alone: what the runtime needs of a mesh.

The runtime needs the geometry (vertex positions, mm, and triangles) to draw an object's silhouette
(:mod:`service.silhouette`) and the vertex colours, where the file has them, to split it into parts of one
colour (:mod:`service.parts`); normals and texture coordinates are read past. Polygons with more
than three vertices are split into triangle fans. Training reads meshes with trimesh
(``training.mesh``); the runtime keeps to numpy so that the service installs without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

PLY_TYPES: dict[str, str] = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
"""PLY scalar type names -> numpy dtype codes (byte order added per file)."""


class PlyError(ValueError):
    """The file is not a PLY triangle mesh this reader understands."""


@dataclass(frozen=True)
class TriangleMesh:
    """``vertices`` (N, 3) float64 in the file's units (mm for the project's meshes), ``faces`` (M, 3) int64 and
    ``colors`` (N, 3) uint8 RGB per vertex, ``None`` where the file has none. ``closed_outward``: every edge is
    shared by exactly two triangles that run it in opposite directions and the enclosed volume is positive, i.e. the
    surface is closed and its triangles wind counter-clockwise seen from outside (its back faces can be culled)."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    colors: NDArray[np.uint8] | None = None
    closed_outward: bool = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "closed_outward", _closed_outward(self.vertices, self.faces))


def _closed_outward(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> bool:
    """See :class:`TriangleMesh`; vertices at the same position (to 1e-6 of the units) count as one, so that seams
    of colour or texture coordinates do not open the surface."""
    if len(faces) == 0:
        return False
    _, welded = np.unique(np.round(vertices, 6), axis=0, return_inverse=True)
    f = welded.reshape(-1)[faces]
    n = len(vertices)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    codes = directed[:, 0] * n + directed[:, 1]
    reverse = directed[:, 1] * n + directed[:, 0]
    if len(np.unique(codes)) != len(codes) or not np.isin(reverse, codes).all():
        return False
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    return bool(np.einsum("ij,ij->", v0, np.cross(v1, v2)) > 0.0)  # six times the signed volume


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    properties: tuple[tuple[str, str, str | None], ...]
    """``(name, value type, list count type or None)``."""


def _parse_header(lines: list[str], path: Path) -> tuple[str, list[_Element]]:
    if not lines or lines[0] != "ply":
        raise PlyError(f"{path}: not a PLY file")
    fmt = ""
    parts: list[tuple[str, int, list[tuple[str, str, str | None]]]] = []  # an element's properties as they come
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] not in ("format", "element") and not (words[0] == "property" and parts):
            raise PlyError(f"{path}: unexpected header line {line!r}")
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                parts.append((words[1], int(words[2]), []))
            elif words[1] == "list":
                parts[-1][2].append((words[4], words[3], words[2]))
            else:
                parts[-1][2].append((words[2], words[1], None))
        except (IndexError, ValueError) as exc:
            raise PlyError(f"{path}: malformed header line {line!r}") from exc
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PlyError(f"{path}: unknown PLY format {fmt!r}")
    elements = [_Element(name, count, tuple(props)) for name, count, props in parts]
    for e in elements:
        for _, value_type, count_type in e.properties:
            for ty in (value_type, count_type):
                if ty is not None and ty not in PLY_TYPES:
                    raise PlyError(f"{path}: unknown PLY type {ty!r} in element {e.name!r}")
    return fmt, elements


def _fan(polygons: list[NDArray[np.int64]]) -> NDArray[np.int64]:
    tris = [np.stack([np.full(len(p) - 2, p[0]), p[1:-1], p[2:]], axis=1) for p in polygons if len(p) >= 3]
    return np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), dtype=np.int64)


def _read_binary(data: bytes, offset: int, elements: list[_Element], order: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for e in elements:
        if all(c is None for _, _, c in e.properties):
            dtype = np.dtype([(n, order + PLY_TYPES[v]) for n, v, _ in e.properties])
            arr = np.frombuffer(data, dtype=dtype, count=e.count, offset=offset)
            offset += dtype.itemsize * e.count
            out[e.name] = arr
            continue
        rows: list[NDArray[np.int64]] = []
        for _ in range(e.count):
            for _name, value_type, count_type in e.properties:
                if count_type is None:
                    offset += np.dtype(PLY_TYPES[value_type]).itemsize
                    continue
                ct = np.dtype(order + PLY_TYPES[count_type])
                n = int(np.frombuffer(data, dtype=ct, count=1, offset=offset)[0])
                offset += ct.itemsize
                vt = np.dtype(order + PLY_TYPES[value_type])
                rows.append(np.frombuffer(data, dtype=vt, count=n, offset=offset).astype(np.int64))
                offset += vt.itemsize * n
        out[e.name] = rows
    return out


def _read_ascii(body: list[str], elements: list[_Element]) -> dict[str, object]:
    out: dict[str, object] = {}
    pos = 0
    for e in elements:
        lines = body[pos : pos + e.count]
        pos += e.count
        if all(c is None for _, _, c in e.properties):
            names = [n for n, _, _ in e.properties]
            table = np.array([[float(v) for v in ln.split()[: len(names)]] for ln in lines], dtype=np.float64)
            out[e.name] = {n: table[:, i] for i, n in enumerate(names)} if len(lines) else {}
            continue
        out[e.name] = [np.array(ln.split()[1 : 1 + int(ln.split()[0])], dtype=np.int64) for ln in lines]
    return out


def read_ply_mesh(path: Path) -> TriangleMesh:
    """The vertices and triangles of the PLY file at ``path`` (see the module docstring)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if end < 0:
        raise PlyError(f"{path}: no end_header")
    body_start = data.index(b"\n", end) + 1
    fmt, elements = _parse_header(data[:end].decode("ascii", errors="replace").splitlines(), Path(path))
    by_name = {e.name: e for e in elements}
    if "vertex" not in by_name or "face" not in by_name:
        raise PlyError(f"{path}: a mesh needs vertex and face elements, found {list(by_name)}")
    if fmt == "ascii":
        parsed = _read_ascii(data[body_start:].decode("ascii").splitlines(), elements)
    else:
        try:
            parsed = _read_binary(data, body_start, elements, "<" if fmt == "binary_little_endian" else ">")
        except ValueError as exc:
            raise PlyError(f"{path}: truncated PLY body ({exc})") from exc
    vertex = parsed["vertex"]
    try:
        vertices = np.stack([np.asarray(vertex[k], dtype=np.float64) for k in ("x", "y", "z")], axis=1)  # type: ignore[index]
    except (KeyError, ValueError) as exc:
        raise PlyError(f"{path}: vertices need x, y and z properties") from exc
    faces = _fan(parsed["face"])  # type: ignore[arg-type]
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= len(vertices):
        raise PlyError(f"{path}: no triangles, or face indices outside the {len(vertices)} vertices")
    return TriangleMesh(vertices=vertices, faces=faces, colors=_vertex_colors(vertex, path))


def _vertex_colors(vertex: object, path: Path) -> NDArray[np.uint8] | None:
    """The vertices' ``red``, ``green`` and ``blue`` (N, 3) uint8 where all three are there, else ``None``."""
    if isinstance(vertex, np.ndarray):
        names = set(vertex.dtype.names or ())
    else:
        names = set(vertex) if isinstance(vertex, dict) else set()
    if not {"red", "green", "blue"} <= names:
        return None
    rgb = np.stack([np.asarray(vertex[k], dtype=np.float64) for k in ("red", "green", "blue")], axis=1)  # type: ignore[index]
    if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
        raise PlyError(f"{path}: vertex colours outside 0-255")
    return rgb.astype(np.uint8)
