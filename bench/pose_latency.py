"""``/pose`` latency through the real ASGI app, with and without detection, on a bundled sample.

    python bench/pose_latency.py [--models models] [--image models/box/samples/box_test_test_000000_000002.png]

Prints the median wall-clock time of repeated requests (the first one, a warm-up, excluded) and the
server's own ``timings_ms`` of the last request, for a request with a ``region`` (the pose stage only)
and one with detection in the loop; each for the paper's single pass (``PATCHPOSE_PIPELINE=paper``), the service's
default (the ``default`` preset of :mod:`service.pipeline.config`) and the default with the refinement on the outline
alone in one round (``PATCHPOSE_REFINE_PARTS=false``, ``PATCHPOSE_REFINE_ROTATION_ROUNDS=1``), with the ratios from
the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings

SAMPLE = Path("models/box/samples/box_test_test_000000_000002.png")


def measure(client: TestClient, image: bytes, data: dict[str, str], repeats: int) -> tuple[float, dict[str, float]]:
    """Median ms of ``repeats`` requests after one warm-up, and the last response's ``timings_ms``."""
    times, timings = [], {}
    for _ in range(repeats + 1):
        t = time.perf_counter()
        r = client.post("/pose", files={"image": ("sample.png", image, "image/png")}, data=data)
        r.raise_for_status()
        times.append((time.perf_counter() - t) * 1e3)
        timings = r.json()["timings_ms"]
    return statistics.median(times[1:]), timings


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=Path, default=Path("models"))
    p.add_argument("--image", type=Path, default=SAMPLE)
    p.add_argument("--object", default="box")
    p.add_argument("--region", default='{"x": 269, "y": 351, "w": 108, "h": 108}', help="JSON region of the sample")
    p.add_argument("--repeats", type=int, default=10)
    args = p.parse_args()
    image = args.image.read_bytes()
    base = {"objects": args.object, "seed": "0"}
    medians: dict[tuple[str, str], float] = {}
    variants = {
        "single": Settings(models_dir=args.models, pipeline="paper"),
        "outline": Settings(models_dir=args.models, refine_parts=False, refine_rotation_rounds=1),
        "default": Settings(models_dir=args.models),
    }
    for variant, settings in variants.items():
        with TestClient(create_app(settings)) as client:
            while client.get("/health/ready").status_code != 200:
                time.sleep(0.2)
            for name, data in (("region", {**base, "region": args.region}), ("detection", base)):
                medians[name, variant], timings = measure(client, image, data, args.repeats)
                stages = ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
                print(f"{name + ' ' + variant:18s} p50 {medians[name, variant]:.0f} ms  ({stages})")
    for name in ("region", "detection"):
        for other in ("single", "outline"):
            print(f"{name}: default / {other} = {medians[name, 'default'] / medians[name, other]:.2f}")


if __name__ == "__main__":
    main()
