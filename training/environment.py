"""The machine an evaluation ran on: library versions, the CPU and its vector instruction sets.

``patchpose eval`` is deterministic on one machine (the same poses, bit for bit, run to run and under load)
but the same model on the same renders can move by a few renders between machines, most likely because
onnxruntime's and OpenCV's kernels are chosen by the CPU's instruction sets (AVX2, AVX-512, AMX), so the
floating-point results differ in their last bits and borderline poses flip (not traced to one kernel).
:func:`describe` records what is needed to tell two runs' machines apart; a comparison of two models is
paired only on runs of one machine.
"""

from __future__ import annotations

import platform
from importlib import metadata
from pathlib import Path
from typing import TypedDict

CPUINFO = Path("/proc/cpuinfo")
PACKAGES = ("numpy", "onnxruntime", "opencv-python-headless", "scipy", "trimesh")
ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile", "amx_bf16")
"""The ``/proc/cpuinfo`` flags that select onnxruntime's (MLAS) and OpenCV's kernels on x86-64."""


class Environment(TypedDict):
    """What :func:`describe` returns (``metrics.json``'s ``environment``)."""

    python: str
    machine: str
    cpu: str | None
    isa: list[str]
    packages: dict[str, str | None]


def cpu_model_and_flags(cpuinfo: str) -> tuple[str | None, list[str]]:
    """The first processor's ``model name`` and which of :data:`ISA_FLAGS` it has, from ``/proc/cpuinfo`` text."""
    model: str | None = None
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model is None:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    return model, [f for f in ISA_FLAGS if f in flags]


def package_version(name: str) -> str | None:
    """The installed distribution's version, ``None`` when it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def describe(cpuinfo_path: Path = CPUINFO) -> Environment:
    """``python``, ``machine`` (e.g. ``x86_64``), ``cpu`` (model name, ``None`` where unknown), ``isa``
    (the :data:`ISA_FLAGS` present; empty off Linux) and ``packages`` (version or ``None`` per :data:`PACKAGES`)."""
    text = cpuinfo_path.read_text(errors="replace") if cpuinfo_path.is_file() else ""
    model, isa = cpu_model_and_flags(text)
    return Environment(
        python=platform.python_version(),
        machine=platform.machine(),
        cpu=model,
        isa=isa,
        packages={name: package_version(name) for name in PACKAGES},
    )
