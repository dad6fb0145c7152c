"""Builds the tiny ONNX models Huginn's adapter tests run through ONNX Runtime.

Each has exactly the public signature Huginn supports (shared/REFERENCES.md), with outputs
that are known functions of the inputs, so the tests can check names, shapes, dtypes,
normalisation and batching; plus models with wrong signatures for the error paths.

    python3 make_models.py OUT_DIR H W FOCAL YAW_DEG TX TY TZ

H, W: the Dust3R models' fixed resolution. FOCAL: their focal length in model pixels
(principal point at the centre). YAW_DEG, T: the true relative pose R_b_from_a, t (OpenCV
convention x_b = R x_a + t) that the point maps encode. View a is the darker image of a pair
(mean below 0 after Dust3R's normalisation), view b the brighter.
"""
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

out, H, W = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
focal, yaw = float(sys.argv[4]), np.radians(float(sys.argv[5]))
t = np.array([float(v) for v in sys.argv[6:9]])
R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
OPSET = [helper.make_opsetid("", 17)]


def rays():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return np.stack([(u - (W - 1) / 2) / focal, (v - (H - 1) / 2) / focal, np.ones_like(u)], -1)


def depth(phase):
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return 4.0 + 0.8 * np.sin(u / 7.0 + phase) + 0.6 * np.cos(v / 5.0 - phase)


# a's points in a's frame, b's points in b's frame, each on its own smooth surface.
own_a = rays() * depth(0.3)[..., None]
own_b = rays() * depth(1.7)[..., None]
b_in_a = (own_b - t) @ R  # X_a = Rᵀ (X_b − t), row vectors
a_in_b = own_a @ R.T + t


def const(name, array):
    return numpy_helper.from_array(np.ascontiguousarray(array, dtype=np.float32)[None], name)


def pointmap_and_conf(nodes, inits, feat1, feat2, extra1=None, extra2=None):
    """Outputs: where mean(feat1) < 0 the first view is a, else b. conf = 2 + mean."""
    inits += [const("own_a", own_a), const("b_in_a", b_in_a), const("own_b", own_b), const("a_in_b", a_in_b)]
    inits.append(numpy_helper.from_array(np.array([2.0], np.float32), "two"))
    inits.append(numpy_helper.from_array(np.array([0.0], np.float32), "zero"))
    inits.append(numpy_helper.from_array(np.array([H, W, 3], np.int64), "hw3"))
    inits.append(numpy_helper.from_array(np.array([-1, H, W], np.int64), "nhw"))
    nodes += [
        helper.make_node("Shape", [feat1], ["shape1"], start=0, end=1),
        helper.make_node("Concat", ["shape1", "hw3"], ["out_shape"], axis=0),
        helper.make_node("ReduceMean", [feat1], ["mean1_all"], keepdims=1, axes=[1, 2]),
        helper.make_node("Less", ["mean1_all", "zero"], ["first_is_a_3"]),
        helper.make_node("Unsqueeze", ["first_is_a_3", "axis3"], ["first_is_a"]),
        helper.make_node("Where", ["first_is_a", "own_a", "own_b"], ["p1"]),
        helper.make_node("Where", ["first_is_a", "b_in_a", "a_in_b"], ["p2"]),
        helper.make_node("Expand", ["p1", "out_shape"], ["pts3d1"]),
        helper.make_node("Expand", ["p2", "out_shape"], ["pts3d2"]),
    ]
    inits.append(numpy_helper.from_array(np.array([3], np.int64), "axis3"))
    for i, (feat, extra) in enumerate([(feat1, extra1), (feat2, extra2)], start=1):
        nodes += [
            helper.make_node("ReduceMean", [feat], [f"pix_mean{i}"], keepdims=0, axes=[2]),
            helper.make_node("Reshape", [f"pix_mean{i}", "nhw"], [f"pix_mean_hw{i}"]),
            helper.make_node("Add", [f"pix_mean_hw{i}", "two"], [f"conf_base{i}" if extra else f"conf{i}"]),
        ]
        if extra:
            nodes.append(helper.make_node("Add", [f"conf_base{i}", extra], [f"conf{i}"]))


def dust3r_outputs():
    return [
        helper.make_tensor_value_info("pts3d1", TensorProto.FLOAT, ["N", H, W, 3]),
        helper.make_tensor_value_info("conf1", TensorProto.FLOAT, ["N", H, W]),
        helper.make_tensor_value_info("pts3d2", TensorProto.FLOAT, ["N", H, W, 3]),
        helper.make_tensor_value_info("conf2", TensorProto.FLOAT, ["N", H, W]),
    ]


def save(graph, name, metadata=None):
    model = helper.make_model(graph, opset_imports=OPSET, producer_name="huginn-tests")
    model.ir_version = 8
    for k, v in (metadata or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, f"{out}/{name}")


def image_to_tokens(nodes, inits, image, tokens):
    """[N,3,H,W] → [N,H·W,3]: the 'features' are the normalised pixels themselves."""
    if "n3hw" not in [i.name for i in inits]:
        inits.append(numpy_helper.from_array(np.array([0, 3, H * W], np.int64), "n3hw"))
    nodes += [
        helper.make_node("Reshape", [image, "n3hw"], [image + "_flat"]),
        helper.make_node("Transpose", [image + "_flat"], [tokens], perm=[0, 2, 1]),
    ]


# --- split: encoder imgs → feats; decoder feat1, feat2 → pts3d1, conf1, pts3d2, conf2.
nodes, inits = [], []
image_to_tokens(nodes, inits, "imgs", "feats")
save(helper.make_graph(nodes, "dust3r_encoder", [helper.make_tensor_value_info("imgs", TensorProto.FLOAT, ["N", 3, H, W])],
                       [helper.make_tensor_value_info("feats", TensorProto.FLOAT, ["N", H * W, 3])], inits),
     "dust3r_encoder.onnx")
nodes, inits = [], []
pointmap_and_conf(nodes, inits, "feat1", "feat2")
save(helper.make_graph(nodes, "dust3r_decoder",
                       [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", H * W, 3]) for n in ("feat1", "feat2")],
                       dust3r_outputs(), inits), "dust3r_decoder.onnx")

# --- single: img1, img2, true_shape1, true_shape2 → the same four outputs. A true_shape that
# is not (H, W) adds its error to the confidence, so a wrong one shows.
nodes, inits = [], []
image_to_tokens(nodes, inits, "img1", "tok1")
image_to_tokens(nodes, inits, "img2", "tok2")
inits.append(numpy_helper.from_array(np.array([[H, W]], np.int64), "expected_shape"))
for i in (1, 2):
    nodes += [
        helper.make_node("Sub", [f"true_shape{i}", "expected_shape"], [f"shape_err{i}"]),
        helper.make_node("Abs", [f"shape_err{i}"], [f"shape_abs{i}"]),
        helper.make_node("ReduceSum", [f"shape_abs{i}", "s1"], [f"shape_sum{i}"], keepdims=1),
        helper.make_node("Cast", [f"shape_sum{i}"], [f"shape_f{i}"], to=TensorProto.FLOAT),
        helper.make_node("Unsqueeze", [f"shape_f{i}", "axis2"], [f"shape_penalty{i}"]),
    ]
inits.append(numpy_helper.from_array(np.array([2], np.int64), "axis2"))
inits.append(numpy_helper.from_array(np.array([1], np.int64), "s1"))
pointmap_and_conf(nodes, inits, "tok1", "tok2", "shape_penalty1", "shape_penalty2")
save(helper.make_graph(nodes, "dust3r_single",
                       [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", 3, H, W]) for n in ("img1", "img2")]
                       + [helper.make_tensor_value_info(n, TensorProto.INT64, ["N", 2]) for n in ("true_shape1", "true_shape2")],
                       dust3r_outputs(), inits), "dust3r_single.onnx")


# --- Depth Anything V2 metric: image [1,3,518,518] (ImageNet-normalised) → depth [1,518,518].
# depth = 20 m × the red channel in [0, 1], so the test can check the normalisation.
def depth_model(name, output, metadata=None):
    nodes = [
        helper.make_node("Slice", ["image", "s0", "s1", "ax1"], ["red_norm"]),
        helper.make_node("Mul", ["red_norm", "std_r"], ["red_scaled"]),
        helper.make_node("Add", ["red_scaled", "mean_r"], ["red"]),
        helper.make_node("Mul", ["red", "max_depth"], ["depth4"]),
        helper.make_node("Squeeze", ["depth4", "ax1"], [output]),
    ]
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([1], np.int64), "s1"),
        numpy_helper.from_array(np.array([1], np.int64), "ax1"),
        numpy_helper.from_array(np.array([0.229], np.float32), "std_r"),
        numpy_helper.from_array(np.array([0.485], np.float32), "mean_r"),
        numpy_helper.from_array(np.array([20.0], np.float32), "max_depth"),
    ]
    save(helper.make_graph(nodes, name, [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 518, 518])],
                           [helper.make_tensor_value_info(output, TensorProto.FLOAT, [1, 518, 518])], inits),
         f"{name}.onnx", metadata)


depth_model("depth_anything_metric", "depth")
depth_model("depth_anything_relative", "depth", {"depth_type": "relative"})
depth_model("depth_anything_disparity", "disparity")

# --- a model with neither signature.
nodes = [helper.make_node("Identity", ["x"], ["y"])]
save(helper.make_graph(nodes, "other", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4])],
                       [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4])]), "other.onnx")
print("ok")
