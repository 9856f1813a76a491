"""training.bench.flops on a tiny graph whose FLOPs are counted by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from tests.onnx_fixture import build_fixture_model
from training.bench.flops import count_flops, flops_per_sample

# Per sample, 2 FLOPs per multiply-accumulate:
CONV = 2 * (4 * 8 * 8) * (3 * 3 * 3)  # y1 (4, 8, 8), each of 3 input channels x 3x3
GROUPED_CONV = 2 * (4 * 8 * 8) * (2 * 3 * 3)  # y2 (4, 8, 8), group 2: 2 input channels each
CONV_TRANSPOSE = 2 * (4 * 8 * 8) * (1 * 2 * 2)  # each input element into a 2x2 kernel of 1 output channel
GEMM = 2 * 10 * 256  # (1, 256) x (256, 10)
MATMUL = 2 * 5 * 10  # (1, 10) x (10, 5)


def tiny_graph() -> onnx.ModelProto:
    """x (N, 3, 8, 8) -> Conv -> grouped Conv -> {ConvTranspose -> up; Relu -> Flatten -> Gemm -> MatMul -> out}."""
    rng = np.random.default_rng(0)

    def init(name: str, *shape: int) -> onnx.TensorProto:
        return numpy_helper.from_array(rng.standard_normal(shape).astype(np.float32), name)

    inits = [init("w1", 4, 3, 3, 3), init("w2", 4, 2, 3, 3), init("w3", 4, 1, 2, 2)]
    inits += [init("b", 10, 256), init("c", 10), init("m", 10, 5)]
    nodes = [
        helper.make_node("Conv", ["x", "w1"], ["y1"], pads=[1, 1, 1, 1]),
        helper.make_node("Conv", ["y1", "w2"], ["y2"], pads=[1, 1, 1, 1], group=2),
        helper.make_node("ConvTranspose", ["y2", "w3"], ["up"], strides=[2, 2], group=4),
        helper.make_node("Relu", ["y2"], ["r"]),
        helper.make_node("Flatten", ["r"], ["f"]),
        helper.make_node("Gemm", ["f", "b", "c"], ["g"], transB=1),
        helper.make_node("MatMul", ["g", "m"], ["out"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3, 8, 8])],
        [
            helper.make_tensor_value_info("up", TensorProto.FLOAT, ["N", 4, 16, 16]),
            helper.make_tensor_value_info("out", TensorProto.FLOAT, ["N", 5]),
        ],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def test_each_counted_op_is_two_flops_per_multiply_accumulate() -> None:
    count = count_flops(tiny_graph(), batch=1)
    assert [(n.op_type, n.flops) for n in count.nodes] == [
        ("Conv", CONV),
        ("Conv", GROUPED_CONV),
        ("ConvTranspose", CONV_TRANSPOSE),
        ("Gemm", GEMM),
        ("MatMul", MATMUL),
    ]
    assert count.total == CONV + GROUPED_CONV + CONV_TRANSPOSE + GEMM + MATMUL
    assert count.by_op() == {
        "Conv": CONV + GROUPED_CONV,
        "ConvTranspose": CONV_TRANSPOSE,
        "Gemm": GEMM,
        "MatMul": MATMUL,
    }
    assert count.uncounted == {"Relu": 1, "Flatten": 1}


def test_the_count_scales_with_the_batch() -> None:
    assert count_flops(tiny_graph(), batch=3).total == 3 * count_flops(tiny_graph(), batch=1).total


def test_a_batch_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="batch"):
        count_flops(tiny_graph(), batch=0)


def test_a_graph_without_counted_ops_counts_nothing_and_lists_what_it_has(tmp_path: Path) -> None:
    count = flops_per_sample(build_fixture_model(tmp_path))
    assert count.total == 0
    assert count.nodes == []
    assert {"ReduceMean", "Softmax", "Reshape"} <= set(count.uncounted)
