"""The heatmap-to-image transform: the one definition of where a heatmap cell lies in the image.

A network's heatmap has ``height x width`` cells of ``scale_px`` pixels each and is expressed
*relative to the patch centre* ``(u, v)``: cell ``(r, c)`` lies at the image point

    x = u + (c - width // 2) * scale_px,    y = v + (r - height // 2) * scale_px.

Patch centres are snapped to the global lattice of multiples of ``scale_px`` (see :meth:`snap`),
so translating a heatmap by its patch centre is an integer shift of cells and heatmaps of many
patches add exactly into one *canvas*: a lattice-aligned grid whose cell ``(R, C)`` lies at
``(origin_x + C * scale_px, origin_y + R * scale_px)`` with the origin itself on the lattice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class HeatmapGrid:
    """Geometry of one patch heatmap: ``height x width`` cells of ``scale_px`` px, centred on the patch."""

    height: int
    width: int
    scale_px: int

    def __post_init__(self) -> None:
        if self.height <= 0 or self.width <= 0 or self.scale_px <= 0:
            raise ValueError(f"invalid heatmap grid {self}")

    @property
    def centre_cell(self) -> tuple[int, int]:
        """``(row, col)`` of the cell at the patch centre."""
        return self.height // 2, self.width // 2

    def cell_to_offset(self, rc: ArrayLike) -> NDArray[np.float64]:
        """Cells ``(N, 2)`` as ``(row, col)`` (fractional allowed) -> pixel offsets ``(N, 2)`` as ``(dx, dy)``."""
        a = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        r0, c0 = self.centre_cell
        return np.stack([(a[:, 1] - c0) * self.scale_px, (a[:, 0] - r0) * self.scale_px], axis=1)

    def offset_to_cell(self, dxy: ArrayLike) -> NDArray[np.float64]:
        """Pixel offsets ``(N, 2)`` as ``(dx, dy)`` -> fractional cells ``(N, 2)`` as ``(row, col)``."""
        a = np.asarray(dxy, dtype=np.float64).reshape(-1, 2)
        r0, c0 = self.centre_cell
        return np.stack([a[:, 1] / self.scale_px + r0, a[:, 0] / self.scale_px + c0], axis=1)

    def snap(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Image points ``(N, 2)`` -> nearest lattice points ``(N, 2)`` (multiples of ``scale_px``)."""
        a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return (np.round(a / self.scale_px) * self.scale_px).astype(np.int64)


@dataclass(frozen=True)
class Canvas:
    """A lattice-aligned accumulation grid: ``shape = (rows, cols)`` cells, ``origin_xy`` on the lattice."""

    origin_xy: tuple[int, int]
    shape: tuple[int, int]
    scale_px: int

    def __post_init__(self) -> None:
        if self.origin_xy[0] % self.scale_px or self.origin_xy[1] % self.scale_px:
            raise ValueError(f"canvas origin {self.origin_xy} is not on the {self.scale_px}px lattice")

    def cell_to_image(self, rc: ArrayLike) -> NDArray[np.float64]:
        """Canvas cells ``(N, 2)`` ``(row, col)`` (fractional allowed) -> image points ``(N, 2)`` ``(x, y)``."""
        a = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        return np.stack(
            [self.origin_xy[0] + a[:, 1] * self.scale_px, self.origin_xy[1] + a[:, 0] * self.scale_px], axis=1
        )

    def image_to_cell(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Image points ``(N, 2)`` ``(x, y)`` -> fractional canvas cells ``(N, 2)`` ``(row, col)``."""
        a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.stack(
            [(a[:, 1] - self.origin_xy[1]) / self.scale_px, (a[:, 0] - self.origin_xy[0]) / self.scale_px],
            axis=1,
        )

    @classmethod
    def covering(cls, centres_xy: ArrayLike, grid: HeatmapGrid) -> Canvas:
        """The smallest canvas holding the full heatmaps of patches at (lattice) ``centres_xy`` ``(N, 2)``."""
        c = np.asarray(centres_xy, dtype=np.int64).reshape(-1, 2)
        if len(c) == 0:
            raise ValueError("a canvas needs at least one patch centre")
        if np.any(c % grid.scale_px):
            raise ValueError("patch centres must lie on the heatmap lattice (use HeatmapGrid.snap)")
        r0, c0 = grid.centre_cell
        s = grid.scale_px
        x0 = int(c[:, 0].min()) - c0 * s
        y0 = int(c[:, 1].min()) - r0 * s
        cols = (int(c[:, 0].max()) - int(c[:, 0].min())) // s + grid.width
        rows = (int(c[:, 1].max()) - int(c[:, 1].min())) // s + grid.height
        return cls(origin_xy=(x0, y0), shape=(rows, cols), scale_px=s)

    def placement(self, centres_xy: ArrayLike, grid: HeatmapGrid) -> NDArray[np.int64]:
        """Canvas cell ``(N, 2)`` ``(row, col)`` of each patch heatmap's cell ``(0, 0)``."""
        c = np.asarray(centres_xy, dtype=np.int64).reshape(-1, 2)
        r0, c0 = grid.centre_cell
        s = self.scale_px
        rows = (c[:, 1] - self.origin_xy[1]) // s - r0
        cols = (c[:, 0] - self.origin_xy[0]) // s - c0
        return np.stack([rows, cols], axis=1)
