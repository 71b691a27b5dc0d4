#!/usr/bin/env python3
"""Builds a tiny stand-in for the MobileSAM encoder/decoder ONNX pair.

The real weights cannot be fetched where lcec is built and tested, so this
writes two small graphs with exactly MobileSAM's input/output names and
shapes (../shared/MOBILESAM.md 7.3, 7.4) and a function that makes sense, so
lcec's real loading, preprocessing, prompt batching, AMG filtering and NMS run
end to end and produce masks a test can check:

* encoder.onnx: `input_image` f32 [1,3,1024,1024] (normalised, padded) ->
  `image_embeddings` f32 [1,256,64,64]: the image average-pooled over 16x16
  cells, its three channels repeated over the 256.
* decoder.onnx: `image_embeddings`, `point_coords` [B,N,2], `point_labels`
  [B,N], `mask_input` [1,1,256,256], `has_mask_input` [1], `orig_im_size` [2]
  -> `masks` [B,4,H,W], `iou_predictions` [B,4], `low_res_masks`
  [B,4,256,256]. Token k's logits are 40 * (t_k - d) clipped to +-8, d the
  squared distance of each cell's embedding to the embedding under the first
  prompt point, so a flat-coloured region lights up as one mask (the clip
  keeps the zero crossing halfway between cells). The predicted IoUs are
  fixed per token (0.50, 0.93, 0.97, 0.85): token 3 falls under the default
  0.88 threshold, so the filter is exercised, and token 2 (symmetric logits,
  the crispest mask) ranks first.

B is a symbolic "batch" dimension by default (one call for many prompts);
`--batch-one` makes it 1, as the official export script does.

Usage: sam_standin.py OUT_DIR [--batch-one]   (needs the `onnx` package)
"""

import argparse
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
THRESHOLDS = [0.02, 0.05, 0.2, 0.5]
IOU = [0.50, 0.93, 0.97, 0.85]
SCALE = 40.0
CLIP = 8.0


def const(name, array):
    return numpy_helper.from_array(np.asarray(array), name)


def encoder():
    weight = np.zeros((256, 3, 1, 1), np.float32)
    for c in range(256):
        weight[c, c % 3, 0, 0] = 1.0
    nodes = [
        helper.make_node("AveragePool", ["input_image"], ["pooled"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Conv", ["pooled", "weight"], ["image_embeddings"]),
    ]
    graph = helper.make_graph(
        nodes,
        "sam_standin_encoder",
        [helper.make_tensor_value_info("input_image", TensorProto.FLOAT, [1, 3, 1024, 1024])],
        [helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])],
        [const("weight", weight)],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


def decoder(batch):
    b = batch
    nodes = [
        # The first prompt point of every prompt, in the 1024 frame -> its 64x64 cell.
        helper.make_node("Slice", ["point_coords", "s_start", "s_end", "s_axes"], ["first"]),  # [B,1,2]
        helper.make_node("Reshape", ["first", "shape_b2"], ["xy"]),  # [B,2]
        helper.make_node("Div", ["xy", "sixteen"], ["cell_f"]),
        helper.make_node("Floor", ["cell_f"], ["cell_floor"]),
        helper.make_node("Clip", ["cell_floor", "zero", "sixty_three"], ["cell"]),
        helper.make_node("Mul", ["cell", "index_weights"], ["weighted"]),  # x*1 + y*64
        helper.make_node("ReduceSum", ["weighted", "axis_1"], ["index_f"], keepdims=0),  # [B]
        helper.make_node("Cast", ["index_f"], ["index"], to=TensorProto.INT64),
        # Embedding under the point: the first three channels carry the image.
        helper.make_node("Slice", ["image_embeddings", "c_start", "c_end", "c_axes"], ["rgb"]),  # [1,3,64,64]
        helper.make_node("Reshape", ["rgb", "shape_3x4096"], ["flat"]),
        helper.make_node("Gather", ["flat", "index"], ["picked"], axis=1),  # [3,B]
        helper.make_node("Transpose", ["picked"], ["picked_t"], perm=[1, 0]),  # [B,3]
        helper.make_node("Reshape", ["picked_t", "shape_b311"], ["query"]),  # [B,3,1,1]
        helper.make_node("Sub", ["rgb", "query"], ["diff"]),  # [B,3,64,64]
        helper.make_node("Mul", ["diff", "diff"], ["sq"]),
        helper.make_node("ReduceSum", ["sq", "axis_1"], ["dist"], keepdims=1),  # [B,1,64,64]
        helper.make_node("Sub", ["thresholds", "dist"], ["margin"]),  # [B,4,64,64]
        helper.make_node("Mul", ["margin", "scale"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "clip_min", "clip_max"], ["logits64"]),
        helper.make_node("Resize", ["logits64", "", "scales_4"], ["low_res_masks"], mode="linear"),
        # Full-size logits, only computed when a caller asks for them.
        helper.make_node("Cast", ["orig_im_size"], ["hw"], to=TensorProto.INT64),
        helper.make_node("Shape", ["low_res_masks"], ["low_shape"]),
        helper.make_node("Slice", ["low_shape", "zero_i", "two_i", "zero_i"], ["b4"]),
        helper.make_node("Concat", ["b4", "hw"], ["full_size"], axis=0),
        helper.make_node("Resize", ["low_res_masks", "", "", "full_size"], ["masks"], mode="linear"),
        helper.make_node("Slice", ["low_shape", "zero_i", "one_i", "zero_i"], ["b1"]),
        helper.make_node("Concat", ["b1", "four_i"], ["iou_shape"], axis=0),
        helper.make_node("Expand", ["iou_values", "iou_shape"], ["iou_predictions"]),
    ]
    initialisers = [
        const("s_start", np.array([0], np.int64)),
        const("s_end", np.array([1], np.int64)),
        const("s_axes", np.array([1], np.int64)),
        const("shape_b2", np.array([-1, 2], np.int64)),
        const("sixteen", np.array([16.0], np.float32)),
        const("zero", np.array(0.0, np.float32)),
        const("sixty_three", np.array(63.0, np.float32)),
        const("index_weights", np.array([1.0, 64.0], np.float32)),
        const("axis_1", np.array([1], np.int64)),
        const("c_start", np.array([0], np.int64)),
        const("c_end", np.array([3], np.int64)),
        const("c_axes", np.array([1], np.int64)),
        const("shape_3x4096", np.array([3, 4096], np.int64)),
        const("shape_b311", np.array([-1, 3, 1, 1], np.int64)),
        const("thresholds", np.array(THRESHOLDS, np.float32).reshape(1, 4, 1, 1)),
        const("scale", np.array([SCALE], np.float32)),
        const("clip_min", np.array(-CLIP, np.float32)),
        const("clip_max", np.array(CLIP, np.float32)),
        const("scales_4", np.array([1.0, 1.0, 4.0, 4.0], np.float32)),
        const("zero_i", np.array([0], np.int64)),
        const("one_i", np.array([1], np.int64)),
        const("two_i", np.array([2], np.int64)),
        const("four_i", np.array([4], np.int64)),
        const("iou_values", np.array([IOU], np.float32)),
    ]
    inputs = [
        helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64]),
        helper.make_tensor_value_info("point_coords", TensorProto.FLOAT, [b, "num_points", 2]),
        helper.make_tensor_value_info("point_labels", TensorProto.FLOAT, [b, "num_points"]),
        helper.make_tensor_value_info("mask_input", TensorProto.FLOAT, [1, 1, 256, 256]),
        helper.make_tensor_value_info("has_mask_input", TensorProto.FLOAT, [1]),
        helper.make_tensor_value_info("orig_im_size", TensorProto.FLOAT, [2]),
    ]
    outputs = [
        helper.make_tensor_value_info("masks", TensorProto.FLOAT, [b, 4, "height", "width"]),
        helper.make_tensor_value_info("iou_predictions", TensorProto.FLOAT, [b, 4]),
        helper.make_tensor_value_info("low_res_masks", TensorProto.FLOAT, [b, 4, 256, 256]),
    ]
    graph = helper.make_graph(nodes, "sam_standin_decoder", inputs, outputs, initialisers)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir")
    parser.add_argument("--batch-one", action="store_true", help="fixed prompt batch of 1, as the official export")
    args = parser.parse_args()
    os.makedirs(args.out_dir, exist_ok=True)
    for name, model in [("encoder.onnx", encoder()), ("decoder.onnx", decoder(1 if args.batch_one else "batch"))]:
        model.ir_version = 8
        onnx.checker.check_model(model, full_check=True)
        onnx.save(model, os.path.join(args.out_dir, name))
    print(f"wrote {args.out_dir}/encoder.onnx and decoder.onnx")


if __name__ == "__main__":
    main()
