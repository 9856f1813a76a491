"""``patchpose bench``: the machine's matrix-multiply rate, the model alone and ``/pose`` end to end, in one run.

* :mod:`.roofline`: numpy's (and onnxruntime's) fp32 matrix-multiply rate at onnxruntime's thread count;
* :mod:`.flops`: the floating-point operations of an ONNX graph (Conv, ConvTranspose, Gemm, MatMul);
* :mod:`.model_rate`: one model's onnxruntime session alone, patches/s per batch size;
* :mod:`.latency` and :mod:`.servers`: ``/pose`` in-process (ASGI) and over HTTP (a ``patchpose serve``
  subprocess), a closed loop per concurrency, latency percentiles, throughput, stage times;
* :mod:`.report` and :mod:`.plot`: the JSON, the markdown and the PNG; :mod:`.cli` runs it all.

Evaluation-side (``training``) but without torch: numpy, onnx, onnxruntime, httpx, matplotlib.
"""
