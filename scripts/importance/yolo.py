"""YOLO-family ONNX detectors (YOLOX, Ultralytics YOLOv8/YOLO11) wrapped under the detector contract v1.

The wrapped graph takes the contract's `image` ([3, h, w], RGB, pixel/255, any size) and does
inside what the family's own demo code does around its network, so that the CLI needs to know
nothing about it:

- letterbox to the network's static input size: scale r = min(H/h, W/w), half-pixel bilinear
  resize (ONNX Resize, no antialiasing, in float), pad 114; YOLOX puts the image top-left, size
  int(h*r) x int(w*r), BGR 0-255; Ultralytics centres it, size round(h*r) x round(w*r), RGB 0-1.
  With `rect` (YOLOv5's "rectangular inference"), the pad only reaches the next multiple of the
  largest stride (32) on each side, not H x W: a 16:9 frame runs YOLOX-Nano at 416 x 256, 0.6x the
  work. The network then runs at a size it was not exported at, so the wrap drops the source's
  shape annotations and decodes on grids computed from the padded size; only a network whose
  graph takes any size (YOLOX's does: its Reshapes and Resizes carry no fixed size) can be wrapped so;
- decoding: YOLOX's raw (x, y, log w, log h) on the grids of strides 8/16/32, score = objectness x
  class score, every class of every anchor a candidate; Ultralytics' decoded (cx, cy, w, h), each
  anchor a candidate in its best class only;
- per-class NMS (ONNX NonMaxSuppression: score > threshold, IoU > threshold suppresses), top-K by
  score;
- cross-class suppression among the road classes (the CLI's `keep`: person, bicycle, car,
  motorcycle, bus, train, truck, traffic light, stop sign): per-class NMS keeps a `car` and a
  `truck` box on one vehicle (YOLOX scores every class of an anchor's one box), so a second greedy
  NMS over the top-K's road boxes, classes ignored, drops a road box that a kept better-scoring one
  overlaps by IoU > 0.7 (--cross-class-iou; same-class pairs are at most the NMS IoU apart already,
  so in effect a car drops a truck on the same vehicle, or the reverse). Other classes take no part
  (the CLI drops them anyway). The survivors keep their order;
- boxes mapped back to input pixels (undo the pad, divide by r) and clipped to the image;
- labels as torchvision's 91-id COCO category ids.

A square network input (H = W, YOLOX-Nano's 416) also gives the metadata `working_size:
{"longest": H}`: for a frame of h x w, r = H / max(h, w), and a frame already scaled to
round(w*r) x round(h*r) (long side exactly H) letterboxes with r' = 1 and the integer sizes of the
graph unchanged whenever int(short*r) = round(short*r) (every 16:9, 4:3 and 16:10 frame), so the
resize inside is an identity (half-pixel bilinear at scale 1 returns its input) and the boxes come
back in the scaled frame's pixels, for the CLI to multiply by (w / w', h / h'). Only the CLI's own
resize then differs from the graph's: see docs/architecture.md for what that costs in pixels.

scripts/export.py yolo is the command line; importance/yolo_reference.py is the independent numpy
reference the wrap is verified against.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnx.compose
import onnx.version_converter
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from importance import detector as detector_model
from importance import onnx_export
from importance.onnx_export import ExportError

LAYOUTS = ("yolox", "ultralytics")
STRIDES = (8, 16, 32)
# `rect`: each side of the letterbox is padded to a multiple of the largest stride only.
RECT_MULTIPLE = max(STRIDES)
PAD_VALUE = 114.0
OPSET = onnx_export.OPSET
DEFAULT_SCORE_THRESHOLD = 0.3
DEFAULT_NMS_IOU = 0.45
DEFAULT_TOP_K = 100
# Cross-class suppression: IoU above which a road box of another class drops the lower-scoring one.
DEFAULT_CROSS_CLASS_IOU = 0.7
WRAP_VERSION = "2"
# A converted opset must compute what the original did (same kernels: differences are rounding).
CONVERSION_TOLERANCE = 1e-4
# The wrapped model against the numpy reference (see yolo_reference.py for why these hold).
BOX_TOLERANCE_PX = 1.0
SCORE_TOLERANCE = 1e-4
PREFIX = "yolo/"

# VOC-style spellings that some COCO class lists use (YOLOX's coco_classes.txt among them).
NAME_ALIASES = {
    "motorbike": "motorcycle", "aeroplane": "airplane", "sofa": "couch", "pottedplant": "potted plant",
    "diningtable": "dining table", "tvmonitor": "tv",
}  # fmt: skip


def coco80_ids() -> list[int]:
    """torchvision's category id of each of COCO's 80 contiguous classes, in the usual order."""
    return [i for i, name in enumerate(detector_model.COCO_LABELS) if name not in ("N/A", "__background__")]


@dataclass(frozen=True)
class Source:
    """A YOLO ONNX file as the wrap sees it."""

    path: Path
    model: onnx.ModelProto  # at opset >= OPSET
    input_name: str
    output_name: str
    height: int
    width: int
    layout: str
    classes: int
    anchors: int
    opset: int  # of the original file
    sha256: str
    converted_diff: float = 0.0
    rect: bool = False  # letterbox to a multiple of RECT_MULTIPLE, not to height x width (see the module's docstring)


def _dims(value: onnx.ValueInfoProto) -> list[int | str]:
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or "?") for d in value.type.tensor_type.shape.dim]


def anchor_count(height: int, width: int) -> int:
    return sum((height // s) * (width // s) for s in STRIDES)


def _session(model: onnx.ModelProto) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.log_severity_level = 4  # a failing run raises; its log line would only repeat it on stderr
    return ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])


def _layout_of(shape: tuple[int, ...], anchors: int) -> tuple[str, int] | None:
    """(layout, classes) of an output shape, None when it is neither layout."""
    if len(shape) != 3 or shape[0] != 1:
        return None
    if shape[1] == anchors and shape[2] > 5:
        return "yolox", shape[2] - 5
    if shape[2] == anchors and shape[1] > 4:
        return "ultralytics", shape[1] - 4
    return None


def size_free(model: onnx.ModelProto) -> onnx.ModelProto:
    """A copy of a one-input, one-output network whose input's height and width and output's sizes are symbolic and
    whose inner shape annotations are gone: a network that takes any size can then run at another."""
    free = onnx.ModelProto()
    free.CopyFrom(model)
    initializers = {t.name for t in free.graph.initializer}
    (image,) = [i for i in free.graph.input if i.name not in initializers]
    dims = image.type.tensor_type.shape.dim
    dims[2].dim_param, dims[3].dim_param = "height", "width"
    for i, dim in enumerate(free.graph.output[0].type.tensor_type.shape.dim):
        dim.dim_param = f"out{i}"
    del free.graph.value_info[:]
    return free


def _rect_probe_size(height: int, width: int) -> tuple[int, int]:
    """A smaller, non-square size that a `rect` letterbox gives: the short side cut to about half."""
    if height <= width:
        return max(RECT_MULTIPLE, height // 2 // RECT_MULTIPLE * RECT_MULTIPLE), width
    return height, max(RECT_MULTIPLE, width // 2 // RECT_MULTIPLE * RECT_MULTIPLE)


def inspect(path: Path, layout: str = "auto", rect: bool = False) -> Source:
    """Read a YOLO ONNX file, find its layout and input size, bring it to opset >= OPSET; ExportError if not one.
    With `rect`, the model is made size-free (`size_free`) and must run at a smaller size too."""
    try:
        original = onnx.load(str(path))
    except Exception as error:  # protobuf raises several types; all mean "not an ONNX model"
        raise ExportError(f"{path}: not an ONNX model ({type(error).__name__})") from error
    graph = original.graph
    initializers = {t.name for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in initializers]
    if len(inputs) != 1 or len(graph.output) != 1:
        raise ExportError(f"{path}: has {len(inputs)} inputs and {len(graph.output)} outputs; a YOLOX or Ultralytics "
                          "detector has one image input [1,3,H,W] and one output")  # fmt: skip
    (image,), (output,) = inputs, graph.output
    dims = _dims(image)
    if len(dims) != 4 or image.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ExportError(f"{path}: input `{image.name}` is {dims}, not a float32 image [1,3,H,W]")
    if not all(isinstance(d, int) and d > 0 for d in dims[1:]):
        raise ExportError(f"{path}: input `{image.name}` has a non-static size {dims}; export the model with a fixed "
                          "input size (e.g. Ultralytics: dynamic=False)")  # fmt: skip
    if dims[1] != 3:
        raise ExportError(f"{path}: input `{image.name}` has {dims[1]} channels, expected 3")
    height, width = int(dims[2]), int(dims[3])
    anchors = anchor_count(height, width)
    opset = next((o.version for o in original.opset_import if o.domain in ("", "ai.onnx")), 0)
    model = original
    if opset < OPSET:
        try:
            model = onnx.version_converter.convert_version(original, OPSET)
        except Exception as error:  # the converter raises RuntimeError or its own types
            raise ExportError(f"{path}: cannot convert opset {opset} to {OPSET}: {error}") from error
    # The output's shape, as ONNX Runtime computes it (the file may leave dims symbolic).
    probe = np.full((1, 3, height, width), 0.5, np.float32)
    try:
        (raw,) = _session(original).run([output.name], {image.name: probe})
    except Exception as error:  # onnxruntime raises its own exception types
        raise ExportError(f"{path}: ONNX Runtime cannot run it: {str(error).splitlines()[0]}") from error
    found = _layout_of(tuple(raw.shape), anchors)
    if found is None:
        raise ExportError(f"{path}: output `{output.name}` is {list(raw.shape)}, neither YOLOX [1,{anchors},5+C] nor "
                          f"Ultralytics [1,4+C,{anchors}] for a {height}x{width} input (strides 8/16/32)")  # fmt: skip
    if layout not in ("auto", found[0]):
        raise ExportError(f"{path}: output `{output.name}` {list(raw.shape)} is the {found[0]} layout, not {layout}")
    found_layout, classes = found
    scores = raw[0, :, 4:] if found_layout == "yolox" else raw[0, 4:, :]
    if scores.min() < 0.0 or scores.max() > 1.0:
        raise ExportError(f"{path}: its {found_layout} scores are outside [0, 1] ({scores.min():.3g} to "
                          f"{scores.max():.3g}): expected sigmoid outputs")  # fmt: skip
    # Raw YOLOX offsets are a few grid cells at most; pixel coordinates mean an export with the
    # decoding inside (YOLOX's --decode_in_inference), which decoding again would ruin.
    if found_layout == "yolox" and float(np.abs(raw[0, :, :2]).max()) > 0.25 * min(height, width):
        raise ExportError(f"{path}: its YOLOX boxes look decoded already (x, y up to {np.abs(raw[0, :, :2]).max():.0f} "
                          "px); export it without decode_in_inference")  # fmt: skip
    converted_diff = 0.0
    # A rewritten graph must compute what the original did (the same kernels: differences are rounding).
    tolerance = CONVERSION_TOLERANCE * max(1.0, float(np.abs(raw).max()))
    if model is not original:
        (again,) = _session(model).run([output.name], {image.name: probe})
        converted_diff = float(np.abs(again - raw).max())
        if converted_diff > tolerance:
            raise ExportError(f"{path}: its opset {OPSET} conversion differs from the original by {converted_diff:.3g}")
    if rect:
        if height % RECT_MULTIPLE or width % RECT_MULTIPLE:
            raise ExportError(f"{path}: --rect needs an input size in multiples of {RECT_MULTIPLE}, not "
                              f"{height}x{width}")  # fmt: skip
        model = size_free(model)
        small_h, small_w = _rect_probe_size(height, width)
        try:
            size_free_session = _session(model)
            (small,) = size_free_session.run([output.name], {image.name: np.full((1, 3, small_h, small_w), 0.5,
                                                                                  np.float32)})  # fmt: skip
            (again,) = size_free_session.run([output.name], {image.name: probe})
        except Exception as error:  # onnxruntime raises its own exception types
            raise ExportError(f"{path}: --rect: the network does not run at {small_h}x{small_w}, only at its own "
                              f"{height}x{width} ({str(error).splitlines()[0]})") from error  # fmt: skip
        small_anchors = anchor_count(small_h, small_w)
        expected = (1, small_anchors, 5 + classes) if found_layout == "yolox" else (1, 4 + classes, small_anchors)
        if tuple(small.shape) != expected:
            raise ExportError(f"{path}: --rect: at {small_h}x{small_w} its output is {list(small.shape)}, not the "
                              f"{found_layout} layout's {list(expected)}")  # fmt: skip
        if float(np.abs(again - raw).max()) > tolerance:
            raise ExportError(f"{path}: --rect: without its shape annotations it computes something else")
    return Source(path=path, model=model, input_name=image.name, output_name=output.name, height=height, width=width,
                  layout=found_layout, classes=classes, anchors=anchors, opset=opset,
                  sha256=onnx_export.sha256_of(path), converted_diff=converted_diff, rect=rect)  # fmt: skip


def class_ids(classes: int, labels_file: Path | None) -> tuple[list[int], dict[str, str]]:
    """Each class's label id, and the metadata's id -> name. Without a file: COCO's 80 classes, torchvision's ids.
    With one (one name a line, in the model's class order): a COCO name (or its VOC spelling) keeps torchvision's
    id, any other name gets an id from 92 on, in file order."""
    if labels_file is None:
        if classes != 80:
            raise ExportError(f"the model has {classes} classes, not COCO's 80: pass --labels FILE (one class name a "
                              "line, in the model's order)")  # fmt: skip
        ids = coco80_ids()
        return ids, {str(i): detector_model.COCO_LABELS[i] for i in ids}
    try:
        names = [line.strip() for line in labels_file.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as error:
        raise ExportError(f"--labels {labels_file}: cannot read it ({error})") from error
    if len(names) != classes:
        raise ExportError(f"--labels {labels_file} has {len(names)} names, the model has {classes} classes")
    coco = {name: i for i, name in enumerate(detector_model.COCO_LABELS) if name not in ("N/A", "__background__")}
    ids, labels, extra = [], {}, 92
    for name in names:
        canonical = NAME_ALIASES.get(name, name)
        if canonical in coco and str(coco[canonical]) not in labels:
            ids.append(coco[canonical])
        else:
            ids.append(extra)
            extra += 1
        labels[str(ids[-1])] = canonical
    return ids, labels


class _Graph:
    """Nodes and constants of the wrapper, named under one prefix."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self.count = 0

    def const(self, value: np.ndarray | list[int] | list[float], dtype: type = np.int64) -> str:
        name = f"wrap/c{len(self.initializers)}"
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, outputs: int = 1, **attributes: object) -> str | list[str]:
        self.count += 1
        names = [f"wrap/{op_type}_{self.count}" + (f"_{i}" if outputs > 1 else "") for i in range(outputs)]
        self.nodes.append(helper.make_node(op_type, list(inputs), names, name=f"wrap/{op_type}_{self.count}",
                                           **attributes))  # fmt: skip
        return names if outputs > 1 else names[0]


def _preprocess(g: _Graph, source: Source, letterboxed: str) -> tuple[str, str, str, str, str]:
    """`image` -> the network's input `letterboxed`; returns (r, left, top, h, w) as float [1] tensors."""
    big_h, big_w = source.height, source.width
    shape = g.op("Shape", "image")
    h = g.op("Gather", shape, g.const([1]), axis=0)
    w = g.op("Gather", shape, g.const([2]), axis=0)
    # r = min(H/h, W/w): the height limits when H*w <= W*h. The scaled sizes in integers, so that the
    # long side is exactly H or W (int(960 * (416/960)) in float32 can be 415).
    by_height = g.op("LessOrEqual", g.op("Mul", w, g.const([big_h])), g.op("Mul", h, g.const([big_w])))
    if source.layout == "yolox":  # int(h*r): truncation
        nh_other = g.op("Div", g.op("Mul", h, g.const([big_w])), w)
        nw_other = g.op("Div", g.op("Mul", w, g.const([big_h])), h)
    else:  # round(h*r), halves up: (2*h*W + w) // (2*w)
        nh_other = g.op("Div", g.op("Add", g.op("Mul", h, g.const([2 * big_w])), w), g.op("Mul", w, g.const([2])))
        nw_other = g.op("Div", g.op("Add", g.op("Mul", w, g.const([2 * big_h])), h), g.op("Mul", h, g.const([2])))
    one = g.const([1])
    nh = g.op("Max", g.op("Where", by_height, g.const([big_h]), nh_other), one)
    nw = g.op("Max", g.op("Where", by_height, nw_other, g.const([big_w])), one)
    hf, wf = g.op("Cast", h, to=TensorProto.FLOAT), g.op("Cast", w, to=TensorProto.FLOAT)
    r = g.op("Where", by_height, g.op("Div", g.const([float(big_h)], np.float32), hf),
             g.op("Div", g.const([float(big_w)], np.float32), wf))  # fmt: skip
    x = g.op("Unsqueeze", "image", g.const([0]))
    if source.rect:  # each side padded up to the next multiple of RECT_MULTIPLE: ceil(n / M) * M
        multiple = g.const([RECT_MULTIPLE])
        canvas_h, canvas_w = (g.op("Mul", g.op("Div", g.op("Add", n, g.const([RECT_MULTIPLE - 1])), multiple), multiple)
                              for n in (nh, nw))  # fmt: skip
    else:
        canvas_h, canvas_w = g.const([big_h]), g.const([big_w])
    if source.layout == "yolox":  # BGR, 0-255
        x = g.op("Mul", g.op("Gather", x, g.const([2, 1, 0]), axis=1), g.const([255.0], np.float32))
        pad_value = PAD_VALUE
        top, left = g.const([0]), g.const([0])
    else:  # RGB, 0-1, centred: the smaller half of the padding above and left
        pad_value = PAD_VALUE / 255.0
        top = g.op("Div", g.op("Sub", canvas_h, nh), g.const([2]))
        left = g.op("Div", g.op("Sub", canvas_w, nw), g.const([2]))
    sizes = g.op("Concat", g.const([1, 3]), nh, nw, axis=0)
    resized = g.op("Resize", x, "", "", sizes, mode="linear", coordinate_transformation_mode="half_pixel")
    bottom = g.op("Sub", g.op("Sub", canvas_h, nh), top)
    right = g.op("Sub", g.op("Sub", canvas_w, nw), left)
    pads = g.op("Concat", g.const([0, 0]), top, left, g.const([0, 0]), bottom, right, axis=0)
    g.nodes.append(helper.make_node("Pad", [resized, pads, g.const([pad_value], np.float32)], [letterboxed],
                                    name="wrap/letterbox", mode="constant"))  # fmt: skip
    cast = [g.op("Cast", v, to=TensorProto.FLOAT) for v in (left, top)]
    return r, cast[0], cast[1], hf, wf


def _grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """YOLOX's cell offsets [A, 2] (x, y) and strides [A, 1], stride by stride, row-major."""
    cells, strides = [], []
    for s in STRIDES:
        ys, xs = np.meshgrid(np.arange(height // s), np.arange(width // s), indexing="ij")
        cells.append(np.stack([xs.ravel(), ys.ravel()], axis=1))
        strides.append(np.full((xs.size, 1), s))
    return np.concatenate(cells).astype(np.float32), np.concatenate(strides).astype(np.float32)


def _dynamic_grid(g: _Graph, letterboxed: str) -> tuple[str, str]:
    """_grid's (cells, strides) computed in the graph from the letterboxed input's own size (`rect`)."""
    shape = g.op("Shape", letterboxed)
    cells, strides = [], []
    for s in STRIDES:
        gh, gw = (g.op("Div", g.op("Gather", shape, g.const(axis), axis=0), g.const(s)) for axis in (2, 3))
        size = g.op("Concat", g.op("Unsqueeze", gh, g.const([0])), g.op("Unsqueeze", gw, g.const([0])), axis=0)
        xs = g.op("Expand", g.op("Unsqueeze", g.op("Range", g.const(0), gw, g.const(1)), g.const([0])), size)
        ys = g.op("Expand", g.op("Unsqueeze", g.op("Range", g.const(0), gh, g.const(1)), g.const([1])), size)
        column = g.const([-1, 1])
        cells.append(g.op("Concat", g.op("Reshape", xs, column), g.op("Reshape", ys, column), axis=1))
        strides.append(g.op("Expand", g.const([[float(s)]], np.float32), g.op("Shape", g.op("Reshape", xs, column))))
    return g.op("Cast", g.op("Concat", *cells, axis=0), to=TensorProto.FLOAT), g.op("Concat", *strides, axis=0)


def _decode(g: _Graph, source: Source, raw: str, letterboxed: str) -> tuple[str, str]:
    """The network's output -> (boxes [A, 4] x1y1x2y2 in letterbox pixels, scores [A, C])."""
    a, c = (-1 if source.rect else source.anchors), source.classes

    def cols(x: str, start: int, end: int) -> str:
        return g.op("Slice", x, g.const([start]), g.const([end]), g.const([1]))

    if source.layout == "yolox":
        rows = g.op("Reshape", raw, g.const([a, 5 + c]))
        if source.rect:
            cell, stride = _dynamic_grid(g, letterboxed)
        else:
            cells, strides = _grid(source.height, source.width)
            cell, stride = g.const(cells, np.float32), g.const(strides, np.float32)
        centre = g.op("Mul", g.op("Add", cols(rows, 0, 2), cell), stride)
        size = g.op("Mul", g.op("Exp", cols(rows, 2, 4)), stride)
        scores = g.op("Mul", cols(rows, 4, 5), cols(rows, 5, 5 + c))
    else:
        rows = g.op("Transpose", g.op("Reshape", raw, g.const([4 + c, a])), perm=[1, 0])
        centre, size = cols(rows, 0, 2), cols(rows, 2, 4)
        classes = cols(rows, 4, 4 + c)
        # Only each anchor's best class is a candidate (Ultralytics' NMS without multi_label).
        best = g.op("ArgMax", classes, axis=1, keepdims=1)
        is_best = g.op("Equal", best, g.const(np.arange(c)[None, :]))
        scores = g.op("Where", is_best, classes, g.const([0.0], np.float32))
    half = g.op("Mul", size, g.const([0.5], np.float32))
    boxes = g.op("Concat", g.op("Sub", centre, half), g.op("Add", centre, half), axis=1)
    return boxes, scores


def cross_class_group(ids: list[int]) -> list[int]:
    """The label ids (of `ids`) that cross-class suppression compares: the road classes."""
    return sorted({i for i in ids if i in detector_model.ROAD_CLASSES})


def _cross_class(g: _Graph, boxes: str, scores: str, classes: str, group: list[int], ids: list[int],
                 iou: float, top_k: int) -> str:  # fmt: skip
    """Indices (int64, ascending) of the sorted detections that survive the cross-class suppression:
    every one outside the group, and the group's boxes that a greedy NMS (classes ignored, IoU > `iou`
    suppresses) over the group keeps. Inputs: boxes [K, 4], scores [K] descending, class indices [K]."""
    in_group = g.op("Gather", g.const([i in group for i in ids], np.bool_), classes, axis=0)
    # Boxes outside the group score -1, below the NMS's score threshold of -0.5: they take no part
    # (whichever way a runtime compares with the threshold; every kept score is >= 0).
    group_scores = g.op("Where", in_group, scores, g.const([-1.0], np.float32))
    selected = g.op("NonMaxSuppression", g.op("Unsqueeze", boxes, g.const([0])),
                    g.op("Unsqueeze", g.op("Unsqueeze", group_scores, g.const([0])), g.const([0])),
                    g.const([top_k]), g.const([iou], np.float32), g.const([-0.5], np.float32),
                    center_point_box=0)  # fmt: skip
    kept_in_group = g.op("Gather", selected, g.const(2), axis=1)
    outside = g.op("Reshape", g.op("NonZero", g.op("Not", in_group)), g.const([-1]))
    survivors = g.op("Concat", kept_in_group, outside, axis=0)
    # Ascending index = descending score: the survivors in the order they had.
    ordered, _ = g.op("TopK", survivors, g.op("Shape", survivors), axis=0, largest=0, sorted=1, outputs=2)
    return ordered


def build(source: Source, ids: list[int], score_threshold: float, nms_iou: float, top_k: int,
          cross_class_iou: float = DEFAULT_CROSS_CLASS_IOU) -> onnx.ModelProto:  # fmt: skip
    """The contract detector around `source` (a ModelProto without metadata)."""
    g = _Graph()
    body = onnx.compose.add_prefix(source.model, PREFIX)
    r, left, top, hf, wf = _preprocess(g, source, PREFIX + source.input_name)
    pre_nodes = list(g.nodes)
    g.nodes.clear()
    boxes, scores = _decode(g, source, PREFIX + source.output_name, PREFIX + source.input_name)
    by_class = g.op("Transpose", scores, perm=[1, 0])  # [C, A]
    selected = g.op("NonMaxSuppression", g.op("Unsqueeze", boxes, g.const([0])), g.op("Unsqueeze", by_class,
                    g.const([0])), g.const([top_k]), g.const([nms_iou], np.float32),
                    g.const([score_threshold], np.float32), center_point_box=0)  # fmt: skip
    class_of = g.op("Gather", selected, g.const(1), axis=1)
    anchor_of = g.op("Gather", selected, g.const(2), axis=1)
    kept_scores = g.op("GatherND", by_class, g.op("Slice", selected, g.const([1]), g.const([3]), g.const([1])))
    k = g.op("Min", g.op("Shape", kept_scores), g.const([top_k]))
    top_scores, order = g.op("TopK", kept_scores, k, axis=0, largest=1, sorted=1, outputs=2)
    picked = g.op("Gather", boxes, g.op("Gather", anchor_of, order, axis=0), axis=0)
    picked_class = g.op("Gather", class_of, order, axis=0)
    group = cross_class_group(ids)
    if cross_class_iou > 0.0 and group:
        survivors = _cross_class(g, picked, top_scores, picked_class, group, ids, cross_class_iou, top_k)
        picked, top_scores, picked_class = (g.op("Gather", v, survivors, axis=0)
                                            for v in (picked, top_scores, picked_class))  # fmt: skip
    offset = g.op("Concat", left, top, left, top, axis=0)
    in_pixels = g.op("Div", g.op("Sub", picked, offset), r)
    limit = g.op("Concat", wf, hf, wf, hf, axis=0)
    clipped = g.op("Max", g.op("Min", in_pixels, limit), g.const([0.0], np.float32))
    labels = g.op("Gather", g.const(ids), picked_class, axis=0)
    g.nodes += [
        helper.make_node("Identity", [clipped], ["boxes"], name="wrap/boxes"),
        helper.make_node("Identity", [labels], ["labels"], name="wrap/labels"),
        helper.make_node("Identity", [top_scores], ["scores"], name="wrap/scores"),
    ]
    graph = helper.make_graph(
        pre_nodes + list(body.graph.node) + g.nodes,
        "yolo_detector",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [3, "height", "width"])],
        [helper.make_tensor_value_info("boxes", TensorProto.FLOAT, ["detections", 4]),
         helper.make_tensor_value_info("labels", TensorProto.INT64, ["detections"]),
         helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["detections"])],
        initializer=g.initializers + list(body.graph.initializer),
        value_info=list(body.graph.value_info),
    )  # fmt: skip
    opset = max(OPSET, source.opset)
    imports = [helper.make_opsetid("", opset)] + [o for o in body.opset_import if o.domain not in ("", "ai.onnx")]
    model = helper.make_model(graph, opset_imports=imports, producer_name="importance-cli export.py yolo")
    model.ir_version = max(source.model.ir_version, helper.find_min_ir_version_for(imports))
    model.functions.extend(body.functions)
    return model


def check_thresholds(score_threshold: float, nms_iou: float, top_k: int,
                     cross_class_iou: float = DEFAULT_CROSS_CLASS_IOU) -> None:  # fmt: skip
    if not 0.0 <= score_threshold < 1.0:
        raise ExportError(f"--score-threshold {score_threshold} is not in [0, 1)")
    if not 0.0 < nms_iou <= 1.0:
        raise ExportError(f"--nms-iou {nms_iou} is not in (0, 1]")
    if top_k < 1:
        raise ExportError(f"--top-k {top_k}: must be at least 1")
    if not 0.0 <= cross_class_iou <= 1.0:
        raise ExportError(f"--cross-class-iou {cross_class_iou} is not in [0, 1] (0: off)")


def metadata(source: Source, labels: dict[str, str], ids: list[int], score_threshold: float, nms_iou: float,
             top_k: int, licence: str | None,
             cross_class_iou: float = DEFAULT_CROSS_CLASS_IOU) -> dict[str, object]:  # fmt: skip
    keep = sorted({i for i in ids if i in detector_model.ROAD_CLASSES})
    if not keep:
        raise ExportError("none of the road classes (person, bicycle, car, motorcycle, bus, train, truck, traffic "
                          "light, stop sign) is among the model's labels: the CLI would keep nothing")  # fmt: skip
    group = cross_class_group(ids) if cross_class_iou > 0.0 else []
    optional: dict[str, object] = {}
    if group:
        optional["cross_class_nms"] = {"iou": cross_class_iou, "labels": group}
    if source.height == source.width:  # see the module's docstring
        optional["working_size"] = {"longest": source.height}
    pad = "pad 114"
    if source.rect:
        optional["letterbox_multiple"] = RECT_MULTIPLE
        pad = f"pad 114 to a multiple of {RECT_MULTIPLE}"
    return {
        "contract": 1,
        "kind": "detector",
        "labels": labels,
        "keep": keep,
        "score_threshold": score_threshold,
        "family": source.layout,
        "source": source.path.name,
        "source_sha256": source.sha256,
        "source_opset": source.opset,
        "input_size": [source.height, source.width],
        "classes": source.classes,
        "nms_score_threshold": score_threshold,
        "nms_iou": nms_iou,
        "top_k": top_k,
        **optional,
        "letterbox": f"top-left, {pad}, BGR 0-255" if source.layout == "yolox" else f"centred, {pad}, RGB 0-1",
        "resize": "bilinear",
        "licence": licence or "not given",
        "wrap_version": WRAP_VERSION,
        "exporter_version": onnx_export.EXPORTER_VERSION,
        "opset": max(OPSET, source.opset),
    }


def verification_images(seed: int = 5) -> list[np.ndarray]:
    """RGB uint8 test images of several shapes (wide, tall, square, tiny): smooth shapes on noise."""
    rng = np.random.default_rng(seed)
    images = []
    for h, w in ((360, 640), (500, 300), (416, 416), (37, 61)):
        yy, xx = np.mgrid[0:h, 0:w]
        image = rng.integers(0, 256, (h, w, 3)).astype(np.float32) * 0.3
        for _ in range(6):
            cy, cx, radius = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(0.1, 0.4) * min(h, w)
            inside = (yy - cy) ** 2 + (xx - cx) ** 2 < radius**2
            image[inside] = 0.7 * rng.uniform(0, 255, 3) + 0.3 * image[inside]
        images.append(np.clip(image, 0, 255).astype(np.uint8))
    return images


def run_wrapped(session: ort.InferenceSession, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wrapped detector on an RGB uint8 [h, w, 3] image, as the CLI feeds it."""
    image = (rgb.astype(np.float32) / 255.0).transpose(2, 0, 1).copy()
    boxes, labels, scores = session.run(["boxes", "labels", "scores"], {"image": image})
    return boxes, labels, scores


def wrap(model_path: Path, out: Path, layout: str = "auto", labels_file: Path | None = None,
         score_threshold: float = DEFAULT_SCORE_THRESHOLD, nms_iou: float = DEFAULT_NMS_IOU,
         top_k: int = DEFAULT_TOP_K, licence: str | None = None, extra: dict[str, object] | None = None,
         cross_class_iou: float = DEFAULT_CROSS_CLASS_IOU, rect: bool = False) -> dict[str, object]:  # fmt: skip
    """Wrap `model_path` into the contract detector `out` and verify it; returns a summary.
    On ExportError nothing is written."""
    check_thresholds(score_threshold, nms_iou, top_k, cross_class_iou)
    onnx_export.refuse_overwriting(model_path, out)
    if not model_path.is_file():
        raise ExportError(f"--model {model_path}: no such file")
    source = inspect(model_path, layout, rect)
    ids, labels = class_ids(source.classes, labels_file)
    meta = metadata(source, labels, ids, score_threshold, nms_iou, top_k, licence, cross_class_iou) | (extra or {})
    model = build(source, ids, score_threshold, nms_iou, top_k, cross_class_iou)
    onnx_export.write_with_metadata(model.SerializeToString(), meta, out)
    try:
        summary = verify(out, source.path, score_threshold, nms_iou, top_k, ids, cross_class_iou, rect)
    except ExportError:
        out.unlink(missing_ok=True)
        raise
    return summary | {"family": source.layout, "input_size": [source.height, source.width], "classes": source.classes}


def verify(out: Path, original: Path, score_threshold: float, nms_iou: float, top_k: int, ids: list[int],
           cross_class_iou: float = DEFAULT_CROSS_CLASS_IOU, rect: bool = False) -> dict[str, object]:  # fmt: skip
    """The wrapped model against the numpy reference on the original file, on verification_images()."""
    from importance import yolo_reference  # the independent reference; imported late, it is optional to the wrap

    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    reference = yolo_reference.Reference(original, score_threshold, nms_iou, top_k, ids, cross_class_iou, rect)
    compared, worst_box, worst_score = 0, 0.0, 0.0
    for image in verification_images():
        got = run_wrapped(session, image)
        expected = reference(image)
        problem, pairs, box_diff, score_diff = compare(got, expected, score_threshold, top_k)
        if problem:
            raise ExportError(f"verification against the reference failed on a {image.shape[1]}x{image.shape[0]} "
                              f"image: {problem}")  # fmt: skip
        compared += pairs
        worst_box, worst_score = max(worst_box, box_diff), max(worst_score, score_diff)
    return {"compared": compared, "max_box_px": worst_box, "max_score": worst_score}


def compare(
    got: tuple[np.ndarray, np.ndarray, np.ndarray],
    expected: tuple[np.ndarray, np.ndarray, np.ndarray],
    score_threshold: float,
    top_k: int,
) -> tuple[str | None, int, float, float]:
    """Pair the detections one to one: same label, box within BOX_TOLERANCE_PX, score within SCORE_TOLERANCE
    (near-ties may come in either order). A detection scoring within SCORE_TOLERANCE of the other side's cut
    (the score threshold, or its lowest score when it is cut at top_k) may be missing there.
    Returns (problem or None, pairs, worst box difference, worst score difference)."""

    def cut(scores: np.ndarray) -> float:
        return max(score_threshold, float(scores.min())) if len(scores) >= top_k else score_threshold

    (boxes_a, labels_a, scores_a), (boxes_b, labels_b, scores_b) = got, expected
    free = list(range(len(scores_a)))
    pairs, worst_box, worst_score = 0, 0.0, 0.0
    for i in range(len(scores_b)):
        box_diffs = {j: float(np.abs(boxes_a[j] - boxes_b[i]).max()) for j in free if labels_a[j] == labels_b[i]
                     and abs(float(scores_a[j] - scores_b[i])) <= SCORE_TOLERANCE}  # fmt: skip
        near = [j for j, d in box_diffs.items() if d <= BOX_TOLERANCE_PX]
        if near:
            j = min(near, key=box_diffs.__getitem__)
            free.remove(j)
            pairs += 1
            worst_box = max(worst_box, box_diffs[j])
            worst_score = max(worst_score, abs(float(scores_a[j] - scores_b[i])))
        elif scores_b[i] > cut(scores_a) + SCORE_TOLERANCE:
            return (f"the reference's detection {i} (label {labels_b[i]}, box {boxes_b[i].round(2).tolist()}, score "
                    f"{scores_b[i]:.5f}) has no match", pairs, worst_box, worst_score)  # fmt: skip
    for j in free:
        if scores_a[j] > cut(scores_b) + SCORE_TOLERANCE:
            return (f"detection {j} (label {labels_a[j]}, box {boxes_a[j].round(2).tolist()}, score {scores_a[j]:.5f}) "
                    "has no match in the reference", pairs, worst_box, worst_score)  # fmt: skip
    return None, pairs, worst_box, worst_score
