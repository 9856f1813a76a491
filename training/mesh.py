"""Object meshes for rendering: loading with trimesh (PLY with vertex colours, OBJ/GLB with a UV texture),
in millimetres, and writing the BOP model PLY.

A ``Mesh`` is what the renderer needs: per-vertex positions, normals, colours and texture
coordinates, triangle indices and (for textured meshes) the texture image. Vertex-coloured meshes
carry a 1x1 white texture, textured meshes carry white vertex colours, so the shader computes
``colour = vertex_colour * texture(uv)`` for both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh
from numpy.typing import NDArray

from service.geometry import bbox_corners_of_points, diameter
from training.mtl import material_files, texture_references


class MeshError(ValueError):
    """A mesh file cannot be used: unreadable, empty, or without colour information."""


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in millimetres with per-vertex colour and/or a UV texture.

    Attributes:
        vertices: (N, 3) float32 positions, mm, model frame.
        faces: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
        normals: (N, 3) float32 unit vertex normals.
        colors: (N, 3) float32 vertex colours in [0, 1] (white for textured meshes).
        uv: (N, 2) float32 texture coordinates, origin at the image's bottom-left (OpenGL / OBJ).
        texture: (H, W, 3) uint8 RGB texture, row 0 = top of the image (1x1 white without a texture).
        textured: whether ``texture`` carries the appearance.
    """

    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    normals: NDArray[np.float32]
    colors: NDArray[np.float32]
    uv: NDArray[np.float32]
    texture: NDArray[np.uint8]
    textured: bool

    def diameter_mm(self) -> float:
        """Largest vertex-to-vertex distance (mm), via ``service.geometry.diameter``."""
        return diameter(self.vertices.astype(np.float64))

    def corners_3d(self) -> NDArray[np.float64]:
        """The 8 bounding-box corners (8, 3) mm in the project's fixed order."""
        return bbox_corners_of_points(self.vertices.astype(np.float64))

    def radius_mm(self) -> float:
        """Largest distance (mm) of a vertex from the model origin."""
        return float(np.linalg.norm(self.vertices, axis=1).max())

    def vertex_colors_rgb(self) -> NDArray[np.uint8]:
        """(N, 3) uint8 colour per vertex: the vertex colour times the texture sampled at the vertex's uv."""
        tex = sample_texture(self.texture, self.uv) if self.textured else np.ones((len(self.vertices), 3))
        return np.clip(np.round(self.colors * tex * 255.0), 0, 255).astype(np.uint8)


def sample_texture(texture: NDArray[np.uint8], uv: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """Bilinear lookup (N, 3) in [0, 1] of ``texture`` (H, W, 3) at ``uv`` (N, 2), uv wrapping (repeat)."""
    h, w = texture.shape[:2]
    u = np.mod(np.asarray(uv[:, 0], dtype=np.float64), 1.0) * w - 0.5
    v = (1.0 - np.mod(np.asarray(uv[:, 1], dtype=np.float64), 1.0)) * h - 0.5
    x0, y0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fx, fy = (u - x0)[:, None], (v - y0)[:, None]
    t = texture.astype(np.float64) / 255.0

    def at(y: NDArray[np.int64], x: NDArray[np.int64]) -> NDArray[np.float64]:
        return t[np.clip(y, 0, h - 1), np.mod(x, w)]

    top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
    bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
    return np.asarray(top * (1 - fy) + bottom * fy)


def mesh_from_arrays(
    vertices: NDArray[np.floating[Any]],
    faces: NDArray[np.integer[Any]],
    colors: NDArray[np.floating[Any]] | None = None,
    uv: NDArray[np.floating[Any]] | None = None,
    texture: NDArray[np.uint8] | None = None,
    normals: NDArray[np.floating[Any]] | None = None,
) -> Mesh:
    """Build a ``Mesh`` from arrays: vertices (N, 3) mm, faces (F, 3), colours (N, 3) in [0, 1] and/or
    uv (N, 2) with texture (H, W, 3) uint8. Normals (N, 3) are computed (area-weighted) when not given."""
    v = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise MeshError("mesh has no vertices or no faces")
    if (uv is None) != (texture is None):
        raise MeshError("uv and texture come together")
    if colors is None and texture is None:
        raise MeshError("mesh has neither vertex colours nor a texture")
    if normals is None:
        tm = trimesh.Trimesh(vertices=v, faces=f, process=False)
        n = np.asarray(tm.vertex_normals, dtype=np.float32)
    else:
        n = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    c = np.ones((len(v), 3), np.float32) if colors is None else np.asarray(colors, dtype=np.float32).reshape(-1, 3)
    t = np.full((1, 1, 3), 255, np.uint8) if texture is None else np.ascontiguousarray(texture[:, :, :3], np.uint8)
    tc = np.zeros((len(v), 2), np.float32) if uv is None else np.asarray(uv, dtype=np.float32).reshape(-1, 2)
    return Mesh(
        v, f, np.ascontiguousarray(n), np.ascontiguousarray(c), np.ascontiguousarray(tc), t, texture is not None
    )


def _texture_image(visual: Any) -> NDArray[np.uint8] | None:
    material = getattr(visual, "material", None)
    if material is None:
        return None
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def read_texture(path: Path) -> NDArray[np.uint8]:
    """The image at ``path`` as (H, W, 3) uint8 RGB, row 0 the top; :class:`MeshError` naming it if unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR) if Path(path).is_file() else None
    if image is None:
        raise MeshError(
            f"the texture {path} {'cannot be read as an image' if Path(path).is_file() else 'does not exist'}"
        )
    return np.ascontiguousarray(image[:, :, ::-1])


def check_materials(path: Path) -> list[Path]:
    """The texture files an OBJ's materials name (:mod:`training.mtl`), each checked to exist.

    Raises:
        MeshError: a material file or a texture it names is missing (the message names the resolved path
            and how to give the image instead: ``--texture``).
    """
    if Path(path).suffix.lower() != ".obj":
        return []
    for mtl in material_files(path):
        if not mtl.is_file():
            raise MeshError(
                f"{path} names the material file {mtl}, which does not exist: put it there, or give the mesh's "
                "texture image with --texture"
            )
    refs = texture_references(path)
    for ref in refs:
        if not ref.exists:
            raise MeshError(
                f"{ref.material_file} names the texture {ref.written!r}, which is {ref.path} relative to it and "
                "does not exist: put the image there, or give it with --texture"
            )
    return list(dict.fromkeys(r.path for r in refs))


def load_mesh(path: Path, scale_to_mm: float = 1.0, texture: Path | None = None) -> Mesh:
    """Load a mesh file (PLY with vertex colours or a texture; OBJ/GLB with a UV texture or colours).

    Args:
        path: mesh file; an OBJ's textures are found through its MTL files (:func:`check_materials`:
            paths relative to the MTL file, a missing one is an error, never a grey object).
        scale_to_mm: factor from the file's units to mm (1 for mm files, 1000 for metres).
        texture: an image that replaces the texture the mesh names (the mesh needs texture coordinates).

    Raises:
        MeshError: unreadable file, no faces, no colour information (vertex, face or texture), a texture
            the mesh names but that cannot be found, or ``texture`` for a mesh without texture coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"no mesh file {path}")
    named = check_materials(path) if texture is None else []
    try:
        tm = trimesh.load(str(path), force="mesh", process=False)
    except (ValueError, KeyError, OSError) as exc:
        raise MeshError(f"cannot read mesh {path}: {exc}") from exc
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise MeshError(f"{path} holds no triangle mesh")
    visual = tm.visual
    vertices = np.asarray(tm.vertices, dtype=np.float64) * scale_to_mm
    faces = np.asarray(tm.faces)
    uv = getattr(visual, "uv", None)
    if texture is not None:
        if uv is None or len(uv) != len(vertices):
            raise MeshError(f"--texture {texture}: {path} has no texture coordinates to map it with")
        return mesh_from_arrays(vertices, faces, uv=np.asarray(uv), texture=read_texture(texture))
    if isinstance(visual, trimesh.visual.TextureVisuals):
        image = _texture_image(visual)
        if image is None and len(named) == 1:  # a path trimesh did not resolve (e.g. ../textures/x.png)
            image = read_texture(named[0])
        if image is None and len(named) > 1:
            raise MeshError(
                f"{path}: its materials name {len(named)} textures ({', '.join(map(str, named))}); one texture "
                "image is supported: bake them into one and give it with --texture"
            )
        if image is not None and uv is not None and len(uv) == len(vertices):
            return mesh_from_arrays(vertices, faces, uv=np.asarray(uv), texture=image)
        main = getattr(visual.material, "main_color", None)
        if main is None:
            raise MeshError(f"{path}: texture visual without an image or uv")
        colors = np.tile(np.asarray(main[:3], np.float64) / 255.0, (len(vertices), 1))
        return mesh_from_arrays(vertices, faces, colors=colors)
    kind = visual.kind if isinstance(visual, trimesh.visual.ColorVisuals) else None
    if isinstance(visual, trimesh.visual.ColorVisuals) and kind == "vertex":
        colors = np.asarray(visual.vertex_colors)[:, :3].astype(np.float64) / 255.0
        return mesh_from_arrays(vertices, faces, colors=colors)
    if isinstance(visual, trimesh.visual.ColorVisuals) and kind == "face":
        face_colors = np.asarray(visual.face_colors)[:, :3].astype(np.float64) / 255.0
        flat_v = vertices[faces.reshape(-1)]
        flat_f = np.arange(len(flat_v)).reshape(-1, 3)
        return mesh_from_arrays(flat_v, flat_f, colors=np.repeat(face_colors, 3, axis=0))
    raise MeshError(f"{path} has no vertex colours, face colours or texture (visual kind {kind!r})")


def save_ply(mesh: Mesh, path: Path) -> None:
    """Write ``mesh`` as a binary little-endian PLY in mm (BOP model format).

    Vertices carry ``x y z nx ny nz red green blue`` (colours sampled from the texture for textured
    meshes); textured meshes additionally carry ``texture_u texture_v`` and a ``comment TextureFile``
    naming the texture PNG written next to the PLY (``<stem>.png``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = mesh.vertex_colors_rgb()
    header = ["ply", "format binary_little_endian 1.0"]
    fields: list[tuple[str, str]] = [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz")]
    fields += [(n, "u1") for n in ("red", "green", "blue")]
    if mesh.textured:
        tex_name = path.with_suffix(".png").name
        header.append(f"comment TextureFile {tex_name}")
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(mesh.texture[:, :, ::-1]))
        if not ok:
            raise OSError(f"cannot encode texture for {path}")
        path.with_suffix(".png").write_bytes(buf.tobytes())
    header.append(f"element vertex {len(mesh.vertices)}")
    ply_type = {"<f4": "float", "u1": "uchar"}
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    vert = np.zeros(len(mesh.vertices), dtype=np.dtype(fields))
    for i, n in enumerate(("x", "y", "z")):
        vert[n] = mesh.vertices[:, i]
    for i, n in enumerate(("nx", "ny", "nz")):
        vert[n] = mesh.normals[:, i]
    for i, n in enumerate(("red", "green", "blue")):
        vert[n] = rgb[:, i]
    if mesh.textured:
        vert["texture_u"] = mesh.uv[:, 0]
        vert["texture_v"] = mesh.uv[:, 1]
    face = np.zeros(len(mesh.faces), dtype=np.dtype([("n", "u1"), ("idx", "<i4", (3,))]))
    face["n"] = 3
    face["idx"] = mesh.faces
    with path.open("wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vert.tobytes())
        f.write(face.tobytes())


def mesh_files(path: Path) -> list[Path]:
    """The mesh file and the texture images it names (PLY ``comment TextureFile``), which must travel with it."""
    path = Path(path)
    files = [path]
    if path.suffix.lower() == ".ply":
        with path.open("rb") as f:
            for raw in f:
                line = raw.decode("ascii", errors="replace").strip()
                if line == "end_header":
                    break
                if line.startswith("comment TextureFile "):
                    files.append(path.parent / line.split(" ", 2)[2])
    return files
