#!/usr/bin/env python3
"""Makes the ONNX model fixtures of bronchosim's ONNX cues and their reference outputs.

Run from the repository root (see README.md in this folder):

    python3 -m venv /tmp/onnxvenv && /tmp/onnxvenv/bin/pip install onnx onnxruntime numpy
    /tmp/onnxvenv/bin/python tools/onnx_fixtures/make_fixtures.py

It writes, next to this script:
- depth_inverse_square.onnx: a physics-grounded relative-depth model (see `depth_model`);
- landmarks_clip.onnx + landmarks_clip.names.json: a landmark model on 16-frame clips;
- bad_rank.onnx, bad_type.onnx, bad_output.onnx, nan_depth.onnx, nan_landmarks.onnx,
  nan_when_dark.onnx: tiny broken models for the error tests;
- reference/: onnxruntime's outputs on fixed inputs, which tract's must match (the Rust tests
  rebuild the same inputs from the same integer formulas, so CI needs no Python).

Everything is deterministic: the same onnx version writes the same bytes.
"""

import json
import os

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

HERE = os.path.dirname(os.path.abspath(__file__))
OPSET = 17
IR_VERSION = 8
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def const(name, array):
    return numpy_helper.from_array(np.asarray(array), name=name)


def save(graph, file_name):
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="bronchosim tools/onnx_fixtures/make_fixtures.py",
    )
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    path = os.path.join(HERE, file_name)
    onnx.save(model, path)
    return path


def gaussian_kernel(sigma, radius):
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    k = np.outer(g, g)
    return (k / k.sum()).astype(np.float32).reshape(1, 1, 2 * radius + 1, 2 * radius + 1)


def depth_model():
    """Relative depth from the inverse-square law of the light at the tip.

    The renderer (sim/src/render/shading.rs) writes rgb8 = sRGB(1 - exp(-E * R)) with radiance
    R = albedo * cos(incidence) * P / d^2 * vignetting: the light is a point at the lens. So,
    per pixel: undo the ImageNet normalisation, undo sRGB (exact IEC 61966-2-1 curve), undo the
    tone curve (R * E = -ln(1 - linear)), take luminance (a 1x1 convolution), average 2x2
    (the output is at half the input's resolution, to exercise the resize back to the frame),
    smooth with a Gaussian (sigma 2 output pixels, normalised at the borders) so that texture
    and albedo average out, clamp to an epsilon and return 1/sqrt: depth up to scale, assuming
    constant albedo and facing walls. Input [1, 3, H, W] with any H, W; output [1, 1, H/2, W/2].
    """
    nodes = []
    inits = [
        const("mean", IMAGENET_MEAN.reshape(1, 3, 1, 1)),
        const("std", IMAGENET_STD.reshape(1, 3, 1, 1)),
        const("zero", np.float32(0.0)),
        const("one", np.float32(1.0)),
        const("srgb_knee", np.float32(0.04045)),
        const("inv_12_92", np.float32(1.0 / 12.92)),
        const("srgb_a", np.float32(0.055)),
        const("inv_1_055", np.float32(1.0 / 1.055)),
        const("srgb_gamma", np.float32(2.4)),
        const("max_linear", np.float32(1.0 - 1.0 / 512.0)),
        const("luma", np.array([0.2126, 0.7152, 0.0722], dtype=np.float32).reshape(1, 3, 1, 1)),
        const("gauss", gaussian_kernel(2.0, 4)),
        const("eps", np.float32(1e-4)),
    ]
    nodes += [
        helper.make_node("Mul", ["image", "std"], ["scaled"]),
        helper.make_node("Add", ["scaled", "mean"], ["srgb_raw"]),
        helper.make_node("Clip", ["srgb_raw", "zero", "one"], ["srgb"]),
        # sRGB -> linear, both branches, picked by the knee.
        helper.make_node("Mul", ["srgb", "inv_12_92"], ["lin_low"]),
        helper.make_node("Add", ["srgb", "srgb_a"], ["srgb_shift"]),
        helper.make_node("Mul", ["srgb_shift", "inv_1_055"], ["srgb_base"]),
        helper.make_node("Pow", ["srgb_base", "srgb_gamma"], ["lin_high"]),
        helper.make_node("LessOrEqual", ["srgb", "srgb_knee"], ["is_low"]),
        helper.make_node("Where", ["is_low", "lin_low", "lin_high"], ["linear_raw"]),
        # Tone curve 1 - exp(-E R) undone; clamp below 1 so that saturated pixels stay finite.
        helper.make_node("Min", ["linear_raw", "max_linear"], ["linear"]),
        helper.make_node("Sub", ["one", "linear"], ["unlit"]),
        helper.make_node("Log", ["unlit"], ["log_unlit"]),
        helper.make_node("Neg", ["log_unlit"], ["radiance"]),
        helper.make_node("Conv", ["radiance", "luma"], ["luminance"]),
        helper.make_node("AveragePool", ["luminance"], ["half"], kernel_shape=[2, 2], strides=[2, 2]),
        # Gaussian smoothing, divided by the smoothed ones so that borders are not darkened.
        helper.make_node("Conv", ["half", "gauss"], ["smooth_sum"], pads=[4, 4, 4, 4]),
        helper.make_node("Mul", ["half", "zero"], ["zeros"]),
        helper.make_node("Add", ["zeros", "one"], ["ones"]),
        helper.make_node("Conv", ["ones", "gauss"], ["smooth_weight"], pads=[4, 4, 4, 4]),
        helper.make_node("Div", ["smooth_sum", "smooth_weight"], ["smooth"]),
        helper.make_node("Max", ["smooth", "eps"], ["lit"]),
        helper.make_node("Sqrt", ["lit"], ["sqrt_lit"]),
        helper.make_node("Reciprocal", ["sqrt_lit"], ["depth"]),
    ]
    graph = helper.make_graph(
        nodes,
        "depth_inverse_square",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "height", "width"])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, None, None])],
        inits,
    )
    return save(graph, "depth_inverse_square.onnx")


CLIP_T, CLIP_H, CLIP_W = 16, 224, 224
POOL = 4
GRID_H, GRID_W = CLIP_H // POOL, CLIP_W // POOL
LANDMARK_NAMES = ["Trachea", "RMB", "LMB"]


def landmark_model():
    """A landmark fixture on 16-frame clips: not a trained detector, but a deterministic one
    whose output depends on every frame of the clip, in order, and on the row-to-name mapping.

    The clip [1, 16, 3, 224, 224] (ImageNet-normalised) is de-normalised and averaged over time
    with weights 1..16 (the newest frame weighs most), turned into luminance and 4x4-pooled.
    Row 0 is the darkest place of the whole image (a soft arg-min: softmax of -40 x luminance
    over the pooled grid), rows 1 and 2 the darkest place of the left and right half. Each row
    is (visibility, u, v): u, v the soft arg-min normalised to [0, 1], visibility a sigmoid of
    how much darker that place is than its region's mean. The sidecar names the rows.
    """
    n = len(LANDMARK_NAMES)
    hw = GRID_H * GRID_W
    ys, xs = np.meshgrid(np.arange(GRID_H), np.arange(GRID_W), indexing="ij")
    coords = np.stack([(xs + 0.5) / GRID_W, (ys + 0.5) / GRID_H], axis=-1).reshape(hw, 2)
    regions = np.stack([np.ones_like(xs), xs < GRID_W // 2, xs >= GRID_W // 2]).reshape(n, hw)
    regions = regions.astype(np.float32)
    weights_t = np.arange(1, CLIP_T + 1, dtype=np.float32)
    weights_t /= weights_t.sum()
    inits = [
        const("mean", IMAGENET_MEAN.reshape(1, 1, 3, 1, 1)),
        const("std", IMAGENET_STD.reshape(1, 1, 3, 1, 1)),
        const("time_weights", weights_t.reshape(1, CLIP_T, 1, 1, 1)),
        const("time_axis", np.array([1], dtype=np.int64)),
        const("luma", np.array([0.2126, 0.7152, 0.0722], dtype=np.float32).reshape(1, 3, 1, 1)),
        const("flat_shape", np.array([1, 1, hw], dtype=np.int64)),
        const("column_shape", np.array([1, hw, 1], dtype=np.int64)),
        const("sharpness", np.float32(-40.0)),
        const("region_logits", ((regions - 1.0) * 1e4).astype(np.float32).reshape(1, n, hw)),
        const("region_means", (regions / regions.sum(axis=1, keepdims=True)).astype(np.float32)),
        const("coords", coords.astype(np.float32)),
        const("eps", np.float32(1e-3)),
        const("contrast_gain", np.float32(8.0)),
        const("contrast_bias", np.float32(-2.0)),
    ]
    nodes = [
        helper.make_node("Mul", ["clip", "std"], ["scaled"]),
        helper.make_node("Add", ["scaled", "mean"], ["frames"]),
        helper.make_node("Mul", ["frames", "time_weights"], ["weighted"]),
        helper.make_node("ReduceSum", ["weighted", "time_axis"], ["average"], keepdims=0),
        helper.make_node("Conv", ["average", "luma"], ["luminance"]),
        helper.make_node("AveragePool", ["luminance"], ["pooled"], kernel_shape=[POOL, POOL], strides=[POOL, POOL]),
        helper.make_node("Reshape", ["pooled", "flat_shape"], ["flat"]),
        helper.make_node("Mul", ["flat", "sharpness"], ["dark_logits"]),
        helper.make_node("Add", ["dark_logits", "region_logits"], ["logits"]),
        helper.make_node("Softmax", ["logits"], ["where"], axis=-1),
        helper.make_node("MatMul", ["where", "coords"], ["uv"]),
        helper.make_node("Reshape", ["pooled", "column_shape"], ["column"]),
        helper.make_node("MatMul", ["where", "column"], ["dark"]),
        helper.make_node("MatMul", ["region_means", "column"], ["region_mean"]),
        helper.make_node("Sub", ["region_mean", "dark"], ["depth_of_dark"]),
        helper.make_node("Add", ["region_mean", "eps"], ["region_mean_eps"]),
        helper.make_node("Div", ["depth_of_dark", "region_mean_eps"], ["contrast"]),
        helper.make_node("Mul", ["contrast", "contrast_gain"], ["contrast_scaled"]),
        helper.make_node("Add", ["contrast_scaled", "contrast_bias"], ["visibility_logit"]),
        helper.make_node("Sigmoid", ["visibility_logit"], ["visibility"]),
        helper.make_node("Concat", ["visibility", "uv"], ["landmarks"], axis=2),
    ]
    graph = helper.make_graph(
        nodes,
        "landmarks_clip",
        [helper.make_tensor_value_info("clip", TensorProto.FLOAT, [1, CLIP_T, 3, CLIP_H, CLIP_W])],
        [helper.make_tensor_value_info("landmarks", TensorProto.FLOAT, [1, n, 3])],
        inits,
    )
    with open(os.path.join(HERE, "landmarks_clip.names.json"), "w") as f:
        json.dump(LANDMARK_NAMES, f)
        f.write("\n")
    return save(graph, "landmarks_clip.onnx")


def bad_models():
    """Tiny broken models, one per load-time or run-time error the Rust tests check."""
    f, u8 = TensorProto.FLOAT, TensorProto.UINT8
    vi = helper.make_tensor_value_info
    # Rank 3 input [3, 8, 8] (no batch axis).
    save(
        helper.make_graph(
            [helper.make_node("ReduceMean", ["image"], ["depth"], axes=[0], keepdims=1)],
            "bad_rank",
            [vi("image", f, [3, 8, 8])],
            [vi("depth", f, [1, 8, 8])],
        ),
        "bad_rank.onnx",
    )
    # uint8 input.
    save(
        helper.make_graph(
            [
                helper.make_node("Cast", ["image"], ["as_float"], to=f),
                helper.make_node("ReduceMean", ["as_float"], ["depth"], axes=[1], keepdims=1),
            ],
            "bad_type",
            [vi("image", u8, [1, 3, 8, 8])],
            [vi("depth", f, [1, 1, 8, 8])],
        ),
        "bad_type.onnx",
    )
    # Three output channels: not a depth map.
    save(
        helper.make_graph(
            [helper.make_node("Identity", ["image"], ["depth"])],
            "bad_output",
            [vi("image", f, [1, 3, 8, 8])],
            [vi("depth", f, [1, 3, 8, 8])],
        ),
        "bad_output.onnx",
    )
    # NaN and infinity: 0/0 and 1/0 in a checkerboard.
    checker = (np.indices((8, 8)).sum(axis=0) % 2).astype(np.float32).reshape(1, 1, 8, 8)
    save(
        helper.make_graph(
            [
                helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1], keepdims=1),
                helper.make_node("Sub", ["mean", "mean"], ["zero"]),
                helper.make_node("Div", ["checker", "zero"], ["depth"]),
            ],
            "nan_depth",
            [vi("image", f, [1, 3, 8, 8])],
            [vi("depth", f, [1, 1, 8, 8])],
            [const("checker", checker)],
        ),
        "nan_depth.onnx",
    )
    # A single-frame landmark model whose rows are NaN.
    save(
        helper.make_graph(
            [
                helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1, 2, 3], keepdims=1),
                helper.make_node("Sub", ["mean", "mean"], ["zero"]),
                helper.make_node("Div", ["zero", "zero"], ["nan"]),
                helper.make_node("Reshape", ["nan", "one_shape"], ["nan1"]),
                helper.make_node("Expand", ["nan1", "out_shape"], ["landmarks"]),
            ],
            "nan_landmarks",
            [vi("image", f, [1, 3, 8, 8])],
            [vi("landmarks", f, [1, 2, 3])],
            [
                const("one_shape", np.array([1, 1, 1], dtype=np.int64)),
                const("out_shape", np.array([1, 2, 3], dtype=np.int64)),
            ],
        ),
        "nan_landmarks.onnx",
    )


# Reference inputs: integer formulas, rebuilt identically in tracker/tests/onnx_reference.rs.
def nan_when_dark_model():
    """A depth model that is broken on dark frames only: finite relative depth (the channel mean
    plus 3, so positive for any ImageNet-normalised input) where the frame's mean normalised
    value is at least -1.5, NaN (sqrt of a negative, divided by itself) where it is darker, as
    a frame sunk to black by an underexposure event is. For the test that a model failing on
    some frames fails those frames only."""
    f = TensorProto.FLOAT
    vi = helper.make_tensor_value_info
    save(
        helper.make_graph(
            [
                helper.make_node("ReduceMean", ["image"], ["channels"], axes=[1], keepdims=1),
                helper.make_node("Add", ["channels", "three"], ["relative"]),
                helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1, 2, 3], keepdims=1),
                helper.make_node("Add", ["mean", "dark"], ["margin"]),
                helper.make_node("Sqrt", ["margin"], ["root"]),
                helper.make_node("Div", ["root", "root"], ["gate"]),
                helper.make_node("Mul", ["relative", "gate"], ["depth"]),
            ],
            "nan_when_dark",
            [vi("image", f, [1, 3, 8, 8])],
            [vi("depth", f, [1, 1, 8, 8])],
            [const("three", np.float32(3.0)), const("dark", np.float32(1.5))],
        ),
        "nan_when_dark.onnx",
    )


def depth_frame(w, h):
    """u8 RGB frame, pixel (x, y) colour k = (3x + 5y + 50k + x*y // 64) % 256."""
    y, x = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    planes = [(3 * x + 5 * y + 50 * k + (x * y) // 64) % 256 for k in range(3)]
    return np.stack(planes, axis=-1).astype(np.uint8)


def clip_frames(t_len, w, h):
    """u8 RGB frames: a dark 40x40 square (value 30) centred at (40 + 8t, 112) on a
    background of 180 + (x + y) % 40 - 10k."""
    y, x = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    frames = []
    for t in range(t_len):
        cx, cy = 40 + 8 * t, 112
        inside = (np.abs(x - cx) < 20) & (np.abs(y - cy) < 20)
        planes = [np.where(inside, 30, 180 + (x + y) % 40 - 10 * k) for k in range(3)]
        frames.append(np.stack(planes, axis=-1).astype(np.uint8))
    return frames


def normalise(frame):
    """What the Rust sources do at equal frame and input size, op for op in f32:
    v * (1 / (255 std)) - mean / std, planes in RGB order."""
    v = frame.astype(np.float32).transpose(2, 0, 1)
    scale = np.float32(1.0) / (np.float32(255.0) * IMAGENET_STD)
    offset = IMAGENET_MEAN / IMAGENET_STD
    return (v * scale[:, None, None] - offset[:, None, None]).astype(np.float32)


def references(depth_path, landmark_path):
    os.makedirs(os.path.join(HERE, "reference"), exist_ok=True)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    depth = ort.InferenceSession(depth_path, opts, providers=["CPUExecutionProvider"])
    x = normalise(depth_frame(378, 378))[None]
    (out,) = depth.run(None, {"image": x})
    out = out.astype("<f4")
    out.tofile(os.path.join(HERE, "reference", "depth_inverse_square_378.f32"))
    land = ort.InferenceSession(landmark_path, opts, providers=["CPUExecutionProvider"])
    clip = np.stack([normalise(f) for f in clip_frames(CLIP_T, CLIP_W, CLIP_H)])[None]
    (rows,) = land.run(None, {"clip": clip})
    meta = {
        "made_by": "tools/onnx_fixtures/make_fixtures.py with onnxruntime " + ort.__version__,
        "depth": {
            "model": "depth_inverse_square.onnx",
            "frame": "378x378, see depth_frame()",
            "output_shape": list(out.shape),
            "output_file": "depth_inverse_square_378.f32",
            "output_min": float(out.min()),
            "output_max": float(out.max()),
        },
        "landmarks": {
            "model": "landmarks_clip.onnx",
            "frames": "16 frames of 224x224, see clip_frames()",
            "rows": [[float(v) for v in r] for r in rows[0]],
        },
    }
    with open(os.path.join(HERE, "reference", "reference.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")


def main():
    depth_path = depth_model()
    landmark_path = landmark_model()
    bad_models()
    nan_when_dark_model()
    references(depth_path, landmark_path)
    for name in sorted(os.listdir(HERE)):
        p = os.path.join(HERE, name)
        if os.path.isfile(p):
            print(f"{os.path.getsize(p):>8}  {name}")


if __name__ == "__main__":
    main()
