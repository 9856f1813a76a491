"""The texture images an OBJ file's materials name, found as the exporting tools mean them.

An OBJ names its material files (``mtllib a.mtl b.mtl``, relative to the OBJ); a material file names
its diffuse texture (``map_Kd [options] file``), relative to the material file itself: ``map_Kd
../../textures/x.png`` next to ``models/obj/a.mtl`` is ``textures/x.png``. Backslashes (Windows
exporters) are path separators; the options before the file (``-s 1 1 1``, ``-bm 0.5``, ...) are
skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

# map_Kd options and how many values each takes (the MTL specification)
_OPTION_ARGS = {
    "-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1, "-mm": 2,
    "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1,
}  # fmt: skip


@dataclass(frozen=True)
class TextureReference:
    """One ``map_Kd`` of a material file: the file named, resolved relative to the material file."""

    material_file: Path
    written: str
    path: Path

    @property
    def exists(self) -> bool:
        return self.path.is_file()


def _statements(path: Path, keyword: str) -> list[str]:
    """The rest of each line of ``path`` that starts with ``keyword`` (comments and blank lines skipped)."""
    out = []
    for raw in path.read_text(errors="replace").splitlines():
        line = raw.split("#", 1)[0].strip()
        head, _, rest = line.partition(" ")
        if head == keyword and rest.strip():
            out.append(rest.strip())
    return out


def _texture_file(argument: str) -> str:
    """The file name of a ``map_Kd`` argument, its options skipped."""
    tokens = argument.split()
    i = 0
    while i < len(tokens) - 1 and tokens[i] in _OPTION_ARGS:
        i += 1 + _OPTION_ARGS[tokens[i]]
    return " ".join(tokens[i:])


def material_files(obj_path: Path) -> list[Path]:
    """The material files an OBJ names (``mtllib``), resolved relative to the OBJ, existing or not."""
    files: list[Path] = []
    for rest in _statements(Path(obj_path), "mtllib"):
        files += [Path(obj_path).parent / name.replace("\\", "/") for name in rest.split()]
    return files


def texture_references(obj_path: Path) -> list[TextureReference]:
    """Every diffuse texture (``map_Kd``) of the OBJ's existing material files, in file order."""
    refs: list[TextureReference] = []
    for mtl in material_files(obj_path):
        if not mtl.is_file():
            continue
        for arg in _statements(mtl, "map_Kd"):
            written = _texture_file(arg)
            refs.append(TextureReference(mtl, written, (mtl.parent / written.replace("\\", "/")).resolve()))
    return refs
