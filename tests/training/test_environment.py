from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from training.environment import cpu_model_and_flags, describe, package_version

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu sse2 avx avx2 fma avx512f avx512_bf16 amx_tile amx_bf16 avx512_vnni

processor\t: 1
model name\t: Some Other CPU
flags\t\t: fpu sse2
"""


def test_cpu_model_and_flags_reads_the_first_processor_and_keeps_the_kernel_selecting_flags() -> None:
    model, isa = cpu_model_and_flags(CPUINFO)
    assert model == "Intel(R) Xeon(R) Platinum 8480+"
    assert isa == ["avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16"]


def test_cpu_model_and_flags_of_empty_text_is_unknown() -> None:
    assert cpu_model_and_flags("") == (None, [])


def test_describe_reads_the_given_cpuinfo_and_the_installed_versions(tmp_path: Path) -> None:
    path = tmp_path / "cpuinfo"
    path.write_text(CPUINFO)
    env = describe(path)
    assert env["cpu"] == "Intel(R) Xeon(R) Platinum 8480+"
    assert "amx_tile" in env["isa"]
    packages = env["packages"]
    assert packages["numpy"] == np.__version__
    opencv = packages["opencv-python-headless"]
    assert opencv is not None
    assert cv2.__version__.split(".")[:2] == opencv.split(".")[:2]


def test_describe_without_cpuinfo_leaves_the_cpu_unknown(tmp_path: Path) -> None:
    env = describe(tmp_path / "missing")
    assert (env["cpu"], env["isa"]) == (None, [])


def test_package_version_of_a_missing_distribution_is_none() -> None:
    assert package_version("no-such-distribution-patchpose") is None
