"""Tiny RPN graphs whose outputs disagree with the untrained test bundle
crates/cu-infer/tests/data/random-lite/model.json, for crates/cu-infer/tests/bundle.rs. Each
has random-lite rpn.onnx's inputs (names, types, shapes; unused) and outputs of zeros made by
ConstantOfShape:

- ``rpn_reg75.onnx``: ``rpn_reg`` *declared* and computed ``[4096, 75]`` (the contract says
  76): refused when the session is built;
- ``rpn_reg75_dynamic.onnx``: every output declared with symbolic dimensions and computed
  from a data-dependent shape (so ONNX Runtime cannot infer it), ``rpn_reg`` ``[4096, 75]``:
  passes the load-time check, refused on the first run.

    .venv/bin/python crates/cu-infer/tests/data/tampered/make_graphs.py
"""

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = Path(__file__).resolve().parent


def graph(declared: dict, actual: dict, name: str, data_dependent: bool) -> onnx.ModelProto:
    """``data_dependent``: each output's shape is ``shape + 0 * max(sa0_centers)``, so that
    ONNX Runtime cannot infer it when it loads the graph."""
    src = onnx.load(str(HERE.parent / "random-lite" / "rpn.onnx"))
    inputs = [i for i in src.graph.input if i.name not in {init.name for init in src.graph.initializer}]
    nodes, outs = [], []
    if data_dependent:
        zero = numpy_helper.from_array(np.array([0], dtype=np.int64), "zero_i64")
        nodes += [helper.make_node("Constant", [], ["zero_i64"], value=zero),
                  helper.make_node("ReduceMax", ["sa0_centers"], ["c_max"], keepdims=1),
                  helper.make_node("Mul", ["c_max", "zero_i64"], ["data_zero"])]
    for out, shape in actual.items():
        shp = numpy_helper.from_array(np.array(shape, dtype=np.int64), f"{out}_const")
        nodes.append(helper.make_node("Constant", [], [f"{out}_const"], value=shp))
        nodes.append(helper.make_node("Add", [f"{out}_const", "data_zero"], [f"{out}_shape"]) if data_dependent
                     else helper.make_node("Identity", [f"{out}_const"], [f"{out}_shape"]))
        nodes.append(helper.make_node("ConstantOfShape", [f"{out}_shape"], [out],
                                      value=helper.make_tensor("zero", TensorProto.FLOAT, [1], [0.0])))
        outs.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, declared[out]))
    g = helper.make_graph(nodes, name, inputs, outs)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], producer_name="make_graphs.py")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def main():
    actual = {"point_features": [4096, 64], "rpn_cls": [4096], "rpn_reg": [4096, 75]}
    onnx.save(graph(actual, actual, "rpn_reg75", False), str(HERE / "rpn_reg75.onnx"))
    dynamic = {"point_features": ["N", "C"], "rpn_cls": ["N"], "rpn_reg": ["N", "K"]}
    onnx.save(graph(dynamic, actual, "rpn_reg75_dynamic", True), str(HERE / "rpn_reg75_dynamic.onnx"))
    for f in sorted(HERE.glob("*.onnx")):
        print(f"{f.name}: {f.stat().st_size} bytes")


if __name__ == "__main__":
    main()
