"""The machine's fp32 matrix-multiply rate, the roofline the model's rate is compared with.

numpy's ``a @ b`` of two ``n x n`` float32 matrices (its BLAS) is timed in a fresh subprocess whose BLAS thread
count is fixed by ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` (a running process cannot
change its BLAS pool), the best of ``repeats`` products after one untimed one, counted as ``2 n^3`` FLOPs.
onnxruntime's own ``MatMul`` kernel (MLAS, the one the model's ``Gemm`` layers run on) is timed the same way
in-process, with the service's session options, as a cross-check.

:func:`onnxruntime_threads` says how many threads an onnxruntime session really uses: the caller plus the
intra-op pool's workers, counted as the threads the process gains (``/proc/self/task``) when it creates one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort
from onnx import TensorProto, helper

from service.model import session_options
from training.bench.results import MatmulRate, Roofline

THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
TASKS = Path("/proc/self/task")


def thread_count() -> int | None:
    """This process's threads now (Linux), ``None`` elsewhere."""
    try:
        return len(os.listdir(TASKS))
    except OSError:
        return None


def _matmul_session(n: int, intra_op_threads: int | None) -> ort.InferenceSession:
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["c"])],
        "roofline",
        [helper.make_tensor_value_info(x, TensorProto.FLOAT, [n, n]) for x in ("a", "b")],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, [n, n])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    opts = session_options(intra_op_threads)
    return ort.InferenceSession(model.SerializeToString(), sess_options=opts, providers=["CPUExecutionProvider"])


def onnxruntime_threads(intra_op_threads: int | None) -> int:
    """Threads one onnxruntime session with the service's options uses (module docstring); where threads cannot
    be counted, ``intra_op_threads`` or the CPUs this process may use."""
    before = thread_count()
    session = _matmul_session(8, intra_op_threads)
    after = thread_count()
    del session
    if before is None or after is None:
        return intra_op_threads or len(os.sched_getaffinity(0))
    return max(after - before, 0) + 1


def _best_ms(run: Callable[[], object], repeats: int) -> float:
    run()  # untimed: first-call allocation and thread start-up
    best = float("inf")
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def _rate(library: str, n: int, threads: int, repeats: int, best_ms: float) -> MatmulRate:
    return MatmulRate(library, n, threads, repeats, best_ms, 2.0 * n**3 / (best_ms * 1e-3) / 1e9)


def numpy_matmul(n: int, repeats: int, threads: int) -> MatmulRate:
    """numpy's rate in this process (its BLAS pool as it is; ``threads`` is what the caller set it to)."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n), dtype=np.float32) for _ in range(2))
    return _rate("numpy", n, threads, repeats, _best_ms(lambda: a @ b, repeats))


def onnxruntime_matmul(n: int, repeats: int, intra_op_threads: int | None, threads: int) -> MatmulRate:
    """onnxruntime's ``MatMul`` rate with the service's session options (``threads`` as counted)."""
    rng = np.random.default_rng(0)
    feeds = {x: rng.standard_normal((n, n), dtype=np.float32) for x in ("a", "b")}
    session = _matmul_session(n, intra_op_threads)
    return _rate("onnxruntime", n, threads, repeats, _best_ms(lambda: session.run(None, feeds), repeats))


def numpy_in_subprocess(sizes: Sequence[int], repeats: int, threads: int, timeout_s: float = 300.0) -> list[MatmulRate]:
    """:func:`numpy_matmul` per size in a fresh interpreter whose BLAS uses ``threads`` threads."""
    env = {**os.environ, **dict.fromkeys(THREAD_ENV, str(threads))}
    cmd = [sys.executable, "-m", "training.bench.roofline", "--threads", str(threads), "--repeats", str(repeats)]
    cmd += ["--sizes", *map(str, sizes)]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, timeout=timeout_s)
    return [MatmulRate(**r) for r in json.loads(out.stdout)]


def measure(sizes: Sequence[int], repeats: int, intra_op_threads: int | None) -> Roofline:
    """The roofline at onnxruntime's thread count: numpy in a subprocess, onnxruntime's MatMul in-process."""
    threads = onnxruntime_threads(intra_op_threads)
    rates = numpy_in_subprocess(sizes, repeats, threads)
    ort_rates = [onnxruntime_matmul(n, repeats, intra_op_threads, threads) for n in sizes]
    return Roofline(threads=threads, numpy=rates, onnxruntime=ort_rates)


def main(argv: list[str] | None = None) -> int:
    """The subprocess of :func:`numpy_in_subprocess`: prints the rates as a JSON list."""
    p = argparse.ArgumentParser(description="numpy fp32 matmul rate (run with the BLAS thread variables set)")
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, required=True, help="the BLAS thread count the environment sets")
    args = p.parse_args(argv)
    rates = [numpy_matmul(n, args.repeats, args.threads) for n in args.sizes]
    print(json.dumps([r.__dict__ for r in rates]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
