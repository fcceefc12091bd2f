"""ONNX export of the low-frequency path: pose features -> clamp/standardise -> MLP -> coefficients -> deltas.

skl2onnx converts the trained MLPRegressor (train.learner = kernel_ridge: a hand-made kernel graph instead); small
hand-made graphs before (standardise and clamp to the training range) and after (output scale, PCA basis and mean) are joined to it with onnx.compose. The nearest-neighbour lookup
stays outside the graph, as in the engine.
Inputs: `features` (N, width * joints) float32: the model's joint rotations as `train.features` says (6D local or
3x3 pelvis-frame matrices: `NearestNeighborDeformer.pose_features`).
Outputs: `coeffs` (N, K) and `low_frequency_deltas` (N, 3 V), rest space, cm.
"""

from __future__ import annotations

import numpy as np

from poses.atomic import atomic_path


def export_onnx(model, path: str, opset: int = 17) -> str:
    """`model`: a fitted NearestNeighborDeformer (trained now or loaded from a file). Written atomically."""
    import onnx
    from onnx import TensorProto, compose, helper
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    d = len(model.x_mean_)
    k = model.basis_.shape[0]
    pre = helper.make_graph(
        [helper.make_node("Sub", ["features", "x_mean"], ["t0"]), helper.make_node("Div", ["t0", "x_scale"], ["t1"]),
         helper.make_node("Max", ["t1", "x_min"], ["t2"]), helper.make_node("Min", ["t2", "x_max"], ["x"])],
        "standardise", [helper.make_tensor_value_info("features", TensorProto.FLOAT, [None, d])],
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, d])],
        [_const("x_mean", model.x_mean_), _const("x_scale", model.x_scale_), _const("x_min", model.x_min_),
         _const("x_max", model.x_max_)])
    if model.learner == "kernel_ridge":
        mlp = _kernel_ridge_model(model, opset)
    else:
        mlp = convert_sklearn(model.mlp_estimator(), initial_types=[("x", FloatTensorType([None, d]))],
                              final_types=[("y_mlp", FloatTensorType([None, k]))], target_opset=opset)
        _fix_output_width(mlp, k)
    mlp_out = mlp.graph.output[0].name
    post = helper.make_graph(
        [helper.make_node("Mul", ["y", "y_scale"], ["coeffs"]), helper.make_node("MatMul", ["coeffs", "basis"], ["t3"]),
         helper.make_node("Add", ["t3", "mean"], ["low_frequency_deltas"])],
        "reconstruct", [helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, k])],
        [helper.make_tensor_value_info("coeffs", TensorProto.FLOAT, [None, k]),
         helper.make_tensor_value_info("low_frequency_deltas", TensorProto.FLOAT, [None, model.basis_.shape[1]])],
        [_const("y_scale", np.asarray(model.y_scale_)), _const("basis", model.basis_), _const("mean", model.mean_)])
    # the hand-made graphs use the same operator set version skl2onnx chose for the MLP
    main = next((o.version for o in mlp.opset_import if o.domain in ("", "ai.onnx")), opset)
    opsets = [helper.make_opsetid("", main)]
    pre_m = helper.make_model(pre, opset_imports=opsets, ir_version=mlp.ir_version)
    post_m = helper.make_model(post, opset_imports=opsets, ir_version=mlp.ir_version)
    merged = compose.merge_models(pre_m, mlp, io_map=[("x", "x")])
    merged = compose.merge_models(merged, post_m, io_map=[(mlp_out, "y")])
    merged.graph.name = "clothgen_low_frequency"
    onnx.checker.check_model(merged)
    with atomic_path(path) as tmp:
        onnx.save(merged, tmp)
    return path


def _const(name: str, arr):
    """A named float32 initializer."""
    from onnx import numpy_helper

    t = numpy_helper.from_array(np.asarray(arr, dtype=np.float32))
    t.name = name
    return t


def _kernel_ridge_model(model, opset: int):
    """x (N, F) -> y_kr (N, K): exp(-gamma |x - s|^2) @ dual over the support poses s, with |x - s|^2 expanded as
    |x|^2 + |s|^2 - 2 x.s (matrix products only; clamped at 0 like the numpy path)."""
    from onnx import TensorProto, helper

    s = np.asarray(model.kr_support_, dtype=np.float64)
    d, k = s.shape[1], model.kr_dual_.shape[1]
    g = helper.make_graph(
        [helper.make_node("Mul", ["x", "x"], ["xx"]), helper.make_node("MatMul", ["xx", "ones"], ["x2"]),
         helper.make_node("MatMul", ["x", "support_t"], ["xs"]), helper.make_node("Mul", ["xs", "minus_two"], ["m"]),
         helper.make_node("Add", ["m", "x2"], ["t"]), helper.make_node("Add", ["t", "s2"], ["d2_raw"]),
         helper.make_node("Max", ["d2_raw", "zero"], ["d2"]), helper.make_node("Mul", ["d2", "minus_gamma"], ["e"]),
         helper.make_node("Exp", ["e"], ["kern"]), helper.make_node("MatMul", ["kern", "dual"], ["y_kr"])],
        "kernel_ridge", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, d])],
        [helper.make_tensor_value_info("y_kr", TensorProto.FLOAT, [None, k])],
        [_const("ones", np.ones((d, 1))), _const("support_t", s.T), _const("minus_two", np.asarray(-2.0)),
         _const("s2", (s * s).sum(1)[None]), _const("zero", np.asarray(0.0)),
         _const("minus_gamma", np.asarray(-model.kr_gamma_)), _const("dual", model.kr_dual_)])
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)], ir_version=8)


def _fix_output_width(model, k: int) -> None:
    """skl2onnx 1.20's MLPRegressor converter ends with Reshape(-1, 1), which flattens multi-output regression into
    one column; make it (-1, k)."""
    from onnx import numpy_helper

    g = model.graph
    inits = {init.name: i for i, init in enumerate(g.initializer)}
    for node in g.node:
        if node.op_type == "Reshape" and node.input[1] in inits:
            i = inits[node.input[1]]
            if numpy_helper.to_array(g.initializer[i]).tolist() == [-1, 1]:
                g.initializer[i].CopyFrom(numpy_helper.from_array(np.array([-1, k], dtype=np.int64), node.input[1]))
    g.output[0].type.tensor_type.shape.dim[1].dim_value = k
