"""A contact sheet of synthetic samples: each demo object without and with occlusion, read back
from the BOP files ``patchpose synth`` wrote, with the full silhouette (yellow) and the visible
mask (green) outlined and the 8 projected bounding-box corners (numbered) and box edges drawn.

    python -m training.contact_sheet --out docs/synth_contact_sheet.png
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image

from service.geometry import project
from training.bop import BopDataset, Frame
from training.synth import build_parser, generate, prepare

BOX_EDGES = tuple((i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit)


def draw_tile(
    rgb: NDArray[np.uint8],
    mask: NDArray[np.bool_],
    mask_visib: NDArray[np.bool_],
    corners_px: NDArray[np.float64],
    tile: int = 256,
    label: str = "",
) -> NDArray[np.uint8]:
    """Square crop (tile, tile, 3) around the projected corners (8, 2) px of ``rgb`` (H, W, 3), annotated."""
    lo, hi = corners_px.min(axis=0), corners_px.max(axis=0)
    centre = (lo + hi) / 2.0
    side = max(float((hi - lo).max()) * 1.4, 64.0)
    x0, y0 = round(centre[0] - side / 2), round(centre[1] - side / 2)
    s = round(side)
    pad = s
    padded = cv2.copyMakeBorder(rgb, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=(40, 40, 40))
    crop = padded[y0 + pad : y0 + pad + s, x0 + pad : x0 + pad + s]
    out = np.ascontiguousarray(cv2.resize(crop, (tile, tile), interpolation=cv2.INTER_LINEAR), dtype=np.uint8)
    scale = tile / s

    def crop_mask(m: NDArray[np.bool_]) -> NDArray[np.uint8]:
        mp = cv2.copyMakeBorder(m.astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        c = mp[y0 + pad : y0 + pad + s, x0 + pad : x0 + pad + s]
        return np.asarray(cv2.resize(c, (tile, tile), interpolation=cv2.INTER_NEAREST))

    for m, colour in ((mask, (255, 220, 0)), (mask_visib, (0, 255, 0))):
        contours, _ = cv2.findContours(crop_mask(m), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colour, 1, cv2.LINE_AA)
    pts = (corners_px - np.array([x0, y0])) * scale
    for a, b in BOX_EDGES:
        pa, pb = (round(pts[a][0]), round(pts[a][1])), (round(pts[b][0]), round(pts[b][1]))
        cv2.line(out, pa, pb, (60, 140, 255), 1, cv2.LINE_AA)
    for i, p in enumerate(pts):
        q = (round(p[0]), round(p[1]))
        cv2.circle(out, q, 3, (255, 40, 40), -1, cv2.LINE_AA)
        cv2.putText(out, str(i), (q[0] + 4, q[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    if label:
        cv2.rectangle(out, (0, 0), (tile, 16), (0, 0, 0), -1)
        cv2.putText(out, label, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def frame_tile(ds: BopDataset, frame: Frame, label: str, tile: int = 256) -> NDArray[np.uint8]:
    """The annotated tile of instance 0 of ``frame``."""
    inst = frame.instances[0]
    corners = project(ds.models_info[inst.obj_id].corners_3d(), frame.K, inst.R_m2c, inst.t_m2c)
    text = f"{label} visib {inst.visib_fract:.2f}"
    return draw_tile(ds.rgb(frame), ds.mask(frame, 0), ds.mask_visib(frame, 0), corners, tile, text)


def make_contact_sheet(
    out: Path, objects: Sequence[str] = ("box", "duck", "can"), per_condition: int = 3, seed: int = 0, tile: int = 256
) -> Path:
    """Render ``per_condition`` samples per object without (0-0) and with (0.2-0.6) occlusion; write the grid PNG."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, name in enumerate(objects):
            row = []
            for occl in ("0-0", "0.2-0.6"):
                root = Path(tmp) / f"{name}_{occl}"
                argv = ["--mesh", name, "--out", str(root), "--num-images", str(per_condition), "--occlusion", occl]
                job = prepare(build_parser().parse_args([*argv, "--seed", str(seed + k), "--workers", "1"]))
                generate(job, per_condition, workers=1, progress=False)
                ds = BopDataset(root, job.split)
                row += [frame_tile(ds, f, f"{name} occl {occl}", tile) for f in ds.frames()]
            rows.append(np.concatenate(row, axis=1))
    sheet = np.concatenate(rows, axis=0)
    out.parent.mkdir(parents=True, exist_ok=True)
    # a 256-colour palette keeps the committed PNG small; the sheet is for looking at, not for training
    image = Image.fromarray(sheet)
    palette = image.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    image.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG).save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.contact_sheet", description="Contact sheet of synth samples.")
    p.add_argument("--out", type=Path, default=Path("docs/synth_contact_sheet.png"))
    p.add_argument("--per-condition", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    print(make_contact_sheet(args.out, per_condition=args.per_condition, seed=args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
