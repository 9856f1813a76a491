"""The floating-point operations of one forward pass of an ONNX graph, from its shapes (onnx shape inference).

Counted: ``Conv``, ``ConvTranspose``, ``Gemm`` and ``MatMul``, each as 2 FLOPs per multiply-accumulate (MAC);
bias additions, activations, pooling, normalisations and reshapes are not counted (they are listed in
:attr:`FlopCount.uncounted`). Per node, with shapes after inference at the given batch size:

* ``Conv``: ``prod(Y) * prod(W[1:])`` MACs (``Y`` the output ``(N, C_out, *spatial)``, ``W``
  ``(C_out, C_in / group, *kernel)``);
* ``ConvTranspose``: ``prod(X) * prod(W[1:])`` MACs (each input element times its ``(C_out / group, *kernel)``
  kernel; ``W`` is ``(C_in, C_out / group, *kernel)``);
* ``Gemm``: ``M * N * K`` MACs (``Y`` ``(M, N)``, ``K`` from ``A`` and ``transA``);
* ``MatMul``: ``prod(Y) * K`` MACs (``K`` the last axis of ``A``).

Symbolic dimensions of the graph's inputs are set to ``batch`` before inference, so the count is per ``batch``
samples; :func:`flops_per_sample` is the count at batch 1.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import onnx
from onnx import shape_inference

COUNTED = ("Conv", "ConvTranspose", "Gemm", "MatMul")
METHOD = (
    "onnx shape inference at batch 1; 2 FLOPs per multiply-accumulate of Conv, ConvTranspose, Gemm and MatMul; "
    "biases, activations, pooling and reshapes not counted"
)
"""How :func:`count_flops` counts, in one line (recorded with the figures)."""


class FlopCountError(ValueError):
    """A counted node's shapes are not known after shape inference."""


@dataclass(frozen=True)
class NodeFlops:
    name: str
    op_type: str
    flops: int


@dataclass(frozen=True)
class FlopCount:
    """FLOPs of one forward pass of ``batch`` samples: the total, per counted node, and the op types not counted
    (with how many nodes of each)."""

    batch: int
    nodes: list[NodeFlops]
    uncounted: dict[str, int]

    @property
    def total(self) -> int:
        return sum(n.flops for n in self.nodes)

    def by_op(self) -> dict[str, int]:
        """Total FLOPs per counted op type."""
        out: dict[str, int] = {}
        for n in self.nodes:
            out[n.op_type] = out.get(n.op_type, 0) + n.flops
        return out


def _with_batch(model: onnx.ModelProto, batch: int) -> onnx.ModelProto:
    """A copy of ``model`` whose inputs' symbolic (or unknown) dimensions are ``batch``, value infos cleared."""
    fixed = onnx.ModelProto()
    fixed.CopyFrom(model)
    del fixed.graph.value_info[:]
    initializers = {i.name for i in fixed.graph.initializer}
    for value in fixed.graph.input:
        if value.name in initializers:
            continue
        for dim in value.type.tensor_type.shape.dim:
            if dim.HasField("dim_param") or not dim.HasField("dim_value") or dim.dim_value <= 0:
                dim.Clear()
                dim.dim_value = batch
    for value in fixed.graph.output:  # outputs are re-inferred: a declared symbolic batch would not unify
        value.type.tensor_type.ClearField("shape")
    return fixed


def _shapes(model: onnx.ModelProto) -> dict[str, list[int] | None]:
    """Every value's shape, ``None`` where some dimension is not a known positive integer."""
    shapes: dict[str, list[int] | None] = {}
    g = model.graph
    for value in [*g.input, *g.value_info, *g.output]:
        tt = value.type.tensor_type
        if not tt.HasField("shape"):
            continue
        dims = [d.dim_value if d.HasField("dim_value") and d.dim_value > 0 else None for d in tt.shape.dim]
        shapes[value.name] = None if any(d is None for d in dims) else [int(d) for d in dims if d is not None]
    for init in g.initializer:
        shapes[init.name] = [int(d) for d in init.dims]
    return shapes


def _shape(shapes: dict[str, list[int] | None], name: str, node: onnx.NodeProto) -> list[int]:
    s = shapes.get(name)
    if s is None:
        raise FlopCountError(f"{node.op_type} node {node.name!r}: the shape of {name!r} is not known")
    return s


def _node_macs(node: onnx.NodeProto, shapes: dict[str, list[int] | None]) -> int:
    attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
    if node.op_type == "Conv":
        y, w = _shape(shapes, node.output[0], node), _shape(shapes, node.input[1], node)
        return math.prod(y) * math.prod(w[1:])
    if node.op_type == "ConvTranspose":
        x, w = _shape(shapes, node.input[0], node), _shape(shapes, node.input[1], node)
        return math.prod(x) * math.prod(w[1:])
    if node.op_type == "Gemm":
        a, y = _shape(shapes, node.input[0], node), _shape(shapes, node.output[0], node)
        k = a[0] if attrs.get("transA", 0) else a[1]
        return math.prod(y) * k
    if node.op_type == "MatMul":
        a, y = _shape(shapes, node.input[0], node), _shape(shapes, node.output[0], node)
        return math.prod(y) * a[-1]
    raise ValueError(f"{node.op_type} is not counted")


def count_flops(model: onnx.ModelProto, batch: int = 1) -> FlopCount:
    """FLOPs of ``model``'s main graph (not of subgraphs) at ``batch`` samples (module docstring);
    :class:`FlopCountError` where a counted node's shapes stay unknown."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, not {batch}")
    inferred = shape_inference.infer_shapes(_with_batch(model, batch), strict_mode=True, data_prop=True)
    shapes = _shapes(inferred)
    nodes, uncounted = [], Counter[str]()
    for i, node in enumerate(inferred.graph.node):
        if node.op_type in COUNTED and node.domain in ("", "ai.onnx"):
            nodes.append(NodeFlops(node.name or f"{node.op_type}_{i}", node.op_type, 2 * _node_macs(node, shapes)))
        else:
            uncounted[node.op_type] += 1
    return FlopCount(batch=batch, nodes=nodes, uncounted=dict(uncounted))


def flops_per_sample(path: Path) -> FlopCount:
    """:func:`count_flops` of the ONNX file at ``path`` at batch 1."""
    return count_flops(onnx.load(str(path)), batch=1)
