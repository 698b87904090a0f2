"""The importance model of "Interaction Graphs for Object Importance Estimation in On-road
Driving Videos" (ICRA 2020), in PyTorch.

Inception-V1 I3D (TensorFlow "SAME" padding) up to Mixed_5c, a temporal Conv3d, RoIAlign 7x7 and
spatial max pool per box, a learned interaction graph E = row-softmax(IS) + I, three graph-conv
layers, a global descriptor and a shared MLP with a sigmoid. Layer names follow the widely used
PyTorch port of I3D, so its `rgb_imagenet.pt` loads into `backbone` without renaming.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import roi_align

# Inception-V1 branch widths (b0, b1a, b1b, b2a, b2b, b3b) of each mixing layer, as in I3D.
INCEPTION_WIDTHS: dict[str, tuple[int, int, int, int, int, int]] = {
    "Mixed_3b": (64, 96, 128, 16, 32, 32),
    "Mixed_3c": (128, 128, 192, 32, 96, 64),
    "Mixed_4b": (192, 96, 208, 16, 48, 64),
    "Mixed_4c": (160, 112, 224, 24, 64, 64),
    "Mixed_4d": (128, 128, 256, 24, 64, 64),
    "Mixed_4e": (112, 144, 288, 32, 64, 64),
    "Mixed_4f": (256, 160, 320, 32, 128, 128),
    "Mixed_5b": (256, 160, 320, 32, 128, 128),
    "Mixed_5c": (384, 192, 384, 48, 128, 128),
}

HOOD_BOX = (0.07, 0.91, 0.97, 1.0)

# random_init: clips in the calibration batch, and the spread of logits across boxes it aims for.
CALIBRATION_CLIPS = 16
LOGIT_SPREAD = 1.5
# random_init version 2 (export.py's): uniform-noise clips added to the head's calibration, and how
# many directions of the clips' mean nodes the head's first layer stops seeing.
NOISE_CALIBRATION_CLIPS = 8
COMMON_DIRECTIONS = 2
LOGIT_SPREAD_V2 = 1.0  # over a batch whose clips differ more (noise and smooth)
RANDOM_INIT_VERSION = 2
RANDOM_INIT_VERSIONS = (1, 2)


@dataclass(frozen=True)
class Preset:
    """Input geometry and width of one model size."""

    name: str
    frames: int
    height: int
    width: int
    proposals: int
    width_mult: float

    @property
    def channels(self) -> int:
        """Channels C of Mixed_5c (1024 for the paper)."""
        return _mixed_out_channels(_scaled_widths("Mixed_5c", self.width_mult))


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", frames=16, height=200, width=320, proposals=40, width_mult=1.0),
    "tiny": Preset("tiny", frames=16, height=64, width=96, proposals=40, width_mult=0.125),
    # The tiny width at twice the input side: Mixed_5c is 4x6 instead of 2x3, so nodes know more of where a box is.
    "small": Preset("small", frames=16, height=128, width=192, proposals=40, width_mult=0.125),
}


# The interaction-score forms of `--graph` (see InteractionGraph).
GRAPHS = ("paper", "pairwise", "geometric")
# Relative-geometry features of a box pair, for the "geometric" graph (see pair_geometry).
GEOMETRY_FEATURES = 10
# Features of one box's place and size, for `--box-position` (see box_position).
POSITION_FEATURES = 8
# `--frame-roi`: each box's pixels of the last input frame, RoIAligned to this grid.
FRAME_ROI_SIZE = 7
# Added to the interaction scores of masked (padding) slots: exp() of it is 0 in float32, and a row
# with every slot masked still has a finite, uniform softmax (-inf would give NaN).
MASKED_SCORE = -1.0e4
HOOD_MATCH_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Ablation:
    """The paper's ablations (Table II) and the interaction-graph variants, as constructor switches.

    `graph`: "paper" is IS_ij = phi(Gamma(v_i) || Gamma'(v_j)) with phi, Gamma, Gamma' linear, as the
    paper writes it (every row of its softmax is the same); "pairwise" is additive attention
    phi^T tanh(Gamma v_i + Gamma' v_j), a score that depends jointly on both nodes; "geometric" adds
    the relative geometry of the two boxes inside the tanh and aggregates it with the messages.
    `mask_padding`: hood-box (padding) slots get no attention. `residual`: each graph-conv layer adds
    to its input (V' = V + ReLU(E V W)) instead of replacing it. `box_position`: each node also
    carries where its box is (v_i + P p_i, p_i = box_position), which a small feature map cannot
    tell (the tiny preset's Mixed_5c is 2x3); not in the paper. `frame_roi`: each node also carries
    its box's pixels in the last input frame (RoIAlign 7x7 on the RGB frame, projected to C), the
    colour of a small object (a traffic light is 1-2 input pixels wide at the tiny preset) that
    Mixed_5c has pooled away; not in the paper. `boxes_only`: no clip at all (BoxesImportanceModel):
    each node is its box's geometry (box_geometry) through a small MLP, the global descriptor is
    pooled over the real boxes, the graph and head are the same; its ONNX export has the one input
    `boxes`. `box_context` (boxes-only): each node also carries where its box stands among the
    others (box_context_features). `box_linear` (boxes-only): a linear term over both feature sets
    is added to each logit, the logistic regression that the network then corrects.
    """

    interaction_graph: bool = True
    global_descriptor: bool = True
    self_term: bool = True
    graph: str = "paper"
    mask_padding: bool = False
    residual: bool = False
    box_position: bool = False
    frame_roi: bool = False
    boxes_only: bool = False
    box_context: bool = False
    box_linear: bool = False

    def __post_init__(self) -> None:
        if self.graph not in GRAPHS:
            raise ValueError(f"unknown graph {self.graph!r}; choose from {', '.join(GRAPHS)}")
        if self.boxes_only and self.frame_roi:
            raise ValueError("--frame-roi reads the clip's pixels: it does not go with --boxes-only")
        if (self.box_context or self.box_linear) and not self.boxes_only:
            raise ValueError("--box-context and --box-linear belong to the boxes-only model: they need --boxes-only")


def add_variant_arguments(parser: argparse.ArgumentParser) -> None:
    """The model-variant options shared by train.py and export.py."""
    parser.add_argument("--no-graph", action="store_true", help="ablation: no interaction graph / graph conv")
    parser.add_argument("--no-global", action="store_true", help="ablation: no global descriptor")
    parser.add_argument("--no-self", action="store_true", help="ablation: no self term I in E")
    parser.add_argument("--graph", choices=GRAPHS, default="paper",
                        help="interaction score: paper (the paper's linear phi), pairwise (additive attention), "
                        "geometric (pairwise plus the two boxes' relative geometry)")  # fmt: skip
    parser.add_argument("--mask-padding", action="store_true", help="hood-box padding slots get no attention")
    parser.add_argument("--graph-residual", action="store_true", help="graph-conv layers add to their input")
    parser.add_argument("--box-position", action="store_true",
                        help="node features also carry the box's place and size (not in the paper)")  # fmt: skip
    parser.add_argument("--frame-roi", action="store_true",
                        help="node features also carry the box's pixels in the last frame (not in paper)")  # fmt: skip
    parser.add_argument("--boxes-only", action="store_true",
                        help="no clip: nodes from box geometry alone (input `boxes` only; not in paper)")  # fmt: skip
    parser.add_argument("--box-context", action="store_true",
                        help="with --boxes-only: nodes also carry where a box stands among the others (size and "
                        "bottom-edge rank, a box in front of it)")  # fmt: skip
    parser.add_argument("--box-linear", action="store_true",
                        help="with --boxes-only: a linear term over the box's geometry and context added to "
                        "its logit")  # fmt: skip


def ablation_from_args(args: argparse.Namespace) -> Ablation:
    return Ablation(
        interaction_graph=not args.no_graph,
        global_descriptor=not args.no_global,
        self_term=not args.no_self,
        graph=args.graph,
        mask_padding=args.mask_padding,
        residual=args.graph_residual,
        box_position=args.box_position,
        frame_roi=args.frame_roi,
        boxes_only=getattr(args, "boxes_only", False),
        box_context=getattr(args, "box_context", False),
        box_linear=getattr(args, "box_linear", False),
    )


def variant_arguments(ablation: Ablation) -> dict[str, object]:
    """The parsed add_variant_arguments options that build `ablation`, for a Namespace made in code."""
    parser = argparse.ArgumentParser(add_help=False)
    add_variant_arguments(parser)
    return vars(parser.parse_args(variant_flags(ablation)))


def variant_flags(ablation: Ablation) -> list[str]:
    """The command-line flags of add_variant_arguments that build `ablation` (its inverse)."""
    switches = (("--no-graph", not ablation.interaction_graph), ("--no-global", not ablation.global_descriptor),
                ("--no-self", not ablation.self_term))  # fmt: skip
    flags = [flag for flag, on in switches if on]
    if ablation.graph != "paper":
        flags += ["--graph", ablation.graph]
    if ablation.mask_padding:
        flags.append("--mask-padding")
    if ablation.residual:
        flags.append("--graph-residual")
    if ablation.box_position:
        flags.append("--box-position")
    if ablation.frame_roi:
        flags.append("--frame-roi")
    if ablation.boxes_only:
        flags.append("--boxes-only")
    if ablation.box_context:
        flags.append("--box-context")
    if ablation.box_linear:
        flags.append("--box-linear")
    return flags


def _scale(channels: int, mult: float) -> int:
    return max(1, int(round(channels * mult)))


def _scaled_widths(name: str, mult: float) -> tuple[int, ...]:
    return tuple(_scale(c, mult) for c in INCEPTION_WIDTHS[name])


def _mixed_out_channels(widths: tuple[int, ...]) -> int:
    return widths[0] + widths[2] + widths[4] + widths[5]


def same_padding(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """TensorFlow "SAME" padding (front, back) for one dimension; the back gets the extra one."""
    if size % stride == 0:
        total = max(kernel - stride, 0)
    else:
        total = max(kernel - size % stride, 0)
    return total // 2, total - total // 2


def _pad_same(x: torch.Tensor, kernel: tuple[int, int, int], stride: tuple[int, int, int]) -> torch.Tensor:
    # Static shapes at export time make these Python ints, so the ONNX graph has constant pads.
    pads: list[int] = []
    for dim in (4, 3, 2):  # F.pad wants the last dimension first
        front, back = same_padding(int(x.shape[dim]), kernel[dim - 2], stride[dim - 2])
        pads += [front, back]
    return F.pad(x, pads)


class MaxPool3dSamePadding(nn.MaxPool3d):
    """Max pooling with TF "SAME" padding (zero padding, as the I3D port does after ReLU)."""

    def __init__(self, kernel_size: tuple[int, int, int], stride: tuple[int, int, int]) -> None:
        super().__init__(kernel_size=kernel_size, stride=stride, padding=0)
        self._kernel3 = kernel_size
        self._stride3 = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(_pad_same(x, self._kernel3, self._stride3))


class Unit3D(nn.Module):
    """Conv3d + BatchNorm + ReLU with "SAME" padding; attribute names match the I3D port."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel: tuple[int, int, int] = (1, 1, 1),
        stride: tuple[int, int, int] = (1, 1, 1),
        bn_momentum: float = 0.2,
    ) -> None:
        super().__init__()
        self.kernel = kernel
        self.stride = stride
        self.conv3d = nn.Conv3d(in_channels, out_channels, kernel, stride, padding=0, bias=False)
        # eps 0.001 as in the TF original; momentum 0.2 is Keras' "momentum 0.8" (model.tex).
        self.bn = nn.BatchNorm3d(out_channels, eps=0.001, momentum=bn_momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv3d(_pad_same(x, self.kernel, self.stride))))


class InceptionModule(nn.Module):
    def __init__(self, in_channels: int, widths: tuple[int, ...], bn_momentum: float) -> None:
        super().__init__()
        w = widths
        self.b0 = Unit3D(in_channels, w[0], bn_momentum=bn_momentum)
        self.b1a = Unit3D(in_channels, w[1], bn_momentum=bn_momentum)
        self.b1b = Unit3D(w[1], w[2], (3, 3, 3), bn_momentum=bn_momentum)
        self.b2a = Unit3D(in_channels, w[3], bn_momentum=bn_momentum)
        self.b2b = Unit3D(w[3], w[4], (3, 3, 3), bn_momentum=bn_momentum)
        self.b3a = MaxPool3dSamePadding((3, 3, 3), (1, 1, 1))
        self.b3b = Unit3D(in_channels, w[5], bn_momentum=bn_momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.b0(x), self.b1b(self.b1a(x)), self.b2b(self.b2a(x)), self.b3b(self.b3a(x))], dim=1)


class InceptionI3d(nn.Module):
    """Inception-V1 I3D up to Mixed_5c. Submodule names are those of the PyTorch port."""

    def __init__(self, width_mult: float = 1.0, bn_momentum: float = 0.2) -> None:
        super().__init__()

        def s(c: int) -> int:
            return _scale(c, width_mult)

        m = bn_momentum
        self.Conv3d_1a_7x7 = Unit3D(3, s(64), (7, 7, 7), (2, 2, 2), m)
        self.MaxPool3d_2a_3x3 = MaxPool3dSamePadding((1, 3, 3), (1, 2, 2))
        self.Conv3d_2b_1x1 = Unit3D(s(64), s(64), bn_momentum=m)
        self.Conv3d_2c_3x3 = Unit3D(s(64), s(192), (3, 3, 3), bn_momentum=m)
        self.MaxPool3d_3a_3x3 = MaxPool3dSamePadding((1, 3, 3), (1, 2, 2))
        channels = s(192)
        self.mixed_names: list[str] = []
        for name in INCEPTION_WIDTHS:
            if name == "Mixed_4b":
                self.MaxPool3d_4a_3x3 = MaxPool3dSamePadding((3, 3, 3), (2, 2, 2))
            if name == "Mixed_5b":
                self.MaxPool3d_5a_2x2 = MaxPool3dSamePadding((2, 2, 2), (2, 2, 2))
            widths = _scaled_widths(name, width_mult)
            self.add_module(name, InceptionModule(channels, widths, m))
            self.mixed_names.append(name)
            channels = _mixed_out_channels(widths)
        self.out_channels = channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.MaxPool3d_2a_3x3(self.Conv3d_1a_7x7(x))
        x = self.MaxPool3d_3a_3x3(self.Conv3d_2c_3x3(self.Conv3d_2b_1x1(x)))
        for name in self.mixed_names:
            if name == "Mixed_4b":
                x = self.MaxPool3d_4a_3x3(x)
            if name == "Mixed_5b":
                x = self.MaxPool3d_5a_2x2(x)
            x = getattr(self, name)(x)
        return x


def padding_mask(boxes: torch.Tensor) -> torch.Tensor:
    """[B, N] bool: the slot holds the hood box, i.e. it is padding (the CLI packs it so)."""
    hood = torch.tensor(HOOD_BOX, dtype=boxes.dtype, device=boxes.device)
    return ((boxes - hood).abs() < HOOD_MATCH_TOLERANCE).all(dim=2)


def pair_geometry(boxes: torch.Tensor) -> torch.Tensor:
    """[B, N, N, GEOMETRY_FEATURES]: where box j is seen from box i, in normalised image units.

    Offsets of the centres and of the bottom edges (in a forward camera the bottom edge tells the
    distance), log size ratios, the horizontal overlap relative to the narrower box (does j stand
    in front of or behind i?), and both boxes' centre x and bottom y.
    """
    x1, y1, x2, y2 = boxes.unbind(dim=2)  # each [B, N]
    w = (x2 - x1).clamp_min(1e-3)
    h = (y2 - y1).clamp_min(1e-3)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2

    def rel(v: torch.Tensor) -> torch.Tensor:  # [B, N, N]: v_j - v_i
        return v.unsqueeze(1) - v.unsqueeze(2)

    def row(v: torch.Tensor) -> torch.Tensor:  # [B, N, N]: v_i
        return v.unsqueeze(2).expand(-1, -1, v.shape[1])

    def col(v: torch.Tensor) -> torch.Tensor:  # [B, N, N]: v_j
        return v.unsqueeze(1).expand(-1, v.shape[1], -1)

    overlap = (torch.minimum(row(x2), col(x2)) - torch.maximum(row(x1), col(x1))) / torch.minimum(row(w), col(w))
    features = [rel(cx), rel(cy), rel(y2), rel(torch.log(w)), rel(torch.log(h)), overlap.clamp(-1.0, 1.0),
                row(cx), row(y2), col(cx), col(y2)]  # fmt: skip
    return torch.stack(features, dim=3)


def box_position(boxes: torch.Tensor) -> torch.Tensor:
    """[B, N, POSITION_FEATURES]: x1, y1, x2, y2, centre x and y, log width and log height of each
    box, normalised. In a forward camera the bottom edge y2 tells the distance, the centre x the lane."""
    x1, y1, x2, y2 = boxes.unbind(dim=2)
    w = (x2 - x1).clamp_min(1e-3)
    h = (y2 - y1).clamp_min(1e-3)
    return torch.stack([x1, y1, x2, y2, (x1 + x2) / 2, (y1 + y2) / 2, torch.log(w), torch.log(h)], dim=2)


class InteractionGraph(nn.Module):
    """E = row-softmax(IS) + I.

    paper: IS_ij = phi(Gamma(v_i) || Gamma'(v_j)), all linear (so IS_ij = a(v_i) + b(v_j));
    pairwise: IS_ij = phi^T tanh(Gamma v_i + Gamma' v_j) + c;
    geometric: IS_ij = phi^T tanh(Gamma v_i + Gamma' v_j + G g_ij) + c, g_ij = pair_geometry.
    With mask_padding, the hood-box slots j are left out of every row's softmax.
    """

    def __init__(self, channels: int, self_term: bool = True, graph: str = "paper", mask_padding: bool = False) -> None:
        super().__init__()
        self.kind = graph
        self.gamma = nn.Linear(channels, channels)
        self.gamma_prime = nn.Linear(channels, channels)
        if graph == "paper":
            self.phi = nn.Linear(2 * channels, 1)
        else:
            self.phi = nn.Linear(channels, 1)
        if graph == "geometric":
            self.geometry = nn.Linear(GEOMETRY_FEATURES, channels, bias=False)
        self.self_term = self_term
        self.mask_padding = mask_padding

    def interaction_scores(self, nodes: torch.Tensor, boxes: torch.Tensor | None = None) -> torch.Tensor:
        """IS, [B, N, N], before masking."""
        if self.kind == "paper":
            # phi is linear, so phi(a || b) = phi_a . a + phi_b . b + bias.
            channels = self.gamma.out_features
            phi_w = self.phi.weight[0]
            left = self.gamma(nodes) @ phi_w[:channels]  # [B, N]: the Gamma(v_i) part
            right = self.gamma_prime(nodes) @ phi_w[channels:]  # [B, N]: the Gamma'(v_j) part
            return left.unsqueeze(2) + right.unsqueeze(1) + self.phi.bias
        hidden = self.gamma(nodes).unsqueeze(2) + self.gamma_prime(nodes).unsqueeze(1)  # [B, N, N, C]
        if self.kind == "geometric":
            if boxes is None:
                raise ValueError("the geometric graph needs the boxes")
            hidden = hidden + self.geometry(pair_geometry(boxes))
        return self.phi(torch.tanh(hidden)).squeeze(3)

    def attention(self, nodes: torch.Tensor, boxes: torch.Tensor | None = None) -> torch.Tensor:
        """row-softmax(IS) [B, N, N], padding slots masked out when the switch is on."""
        scores = self.interaction_scores(nodes, boxes)
        if self.mask_padding:
            if boxes is None:
                raise ValueError("mask_padding needs the boxes")
            scores = scores + padding_mask(boxes).unsqueeze(1).to(scores.dtype) * MASKED_SCORE
        return torch.softmax(scores, dim=2)

    def forward(self, nodes: torch.Tensor, boxes: torch.Tensor | None = None) -> torch.Tensor:
        edges = self.attention(nodes, boxes)
        if self.self_term:
            edges = edges + torch.eye(nodes.shape[1], dtype=nodes.dtype, device=nodes.device)
        return edges


class GraphConv(nn.Module):
    """V' = ReLU(E V W) (C' = C); with `geometry`, V' = ReLU([E V, sum_j E_ij g_ij] W), so the
    message also says where the attended boxes are; with `residual`, V' = V + that."""

    def __init__(self, channels: int, geometry: bool = False, residual: bool = False) -> None:
        super().__init__()
        extra = GEOMETRY_FEATURES if geometry else 0
        self.weight = nn.Linear(channels + extra, channels, bias=False)
        self.residual = residual

    def forward(self, edges: torch.Tensor, nodes: torch.Tensor, geometry: torch.Tensor | None = None) -> torch.Tensor:
        messages = edges @ nodes
        if geometry is not None:
            messages = torch.cat([messages, geometry], dim=2)
        update = F.relu(self.weight(messages))
        return nodes + update if self.residual else update


class Encoded(NamedTuple):
    """What the clip gives the boxes: Mixed_5c [B, C, T/8, H/32, W/32] and the last frame [B, 3, H, W]."""

    features: torch.Tensor
    frame: torch.Tensor


def _roi_rows(boxes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """[B*N, 5] RoIAlign rows (batch index, box in the pixels of a height x width map)."""
    batch, num = boxes.shape[0], boxes.shape[1]
    scale = torch.tensor([width, height, width, height], dtype=boxes.dtype, device=boxes.device)
    index = torch.arange(batch, dtype=boxes.dtype, device=boxes.device)
    index = index.view(batch, 1, 1).expand(batch, num, 1)
    return torch.cat([index, boxes * scale], dim=2).reshape(batch * num, 5)


class ImportanceModel(nn.Module):
    """clip [B,3,T,H,W] in [-1,1], boxes [B,N,4] normalised (x1,y1,x2,y2) -> scores [B,N]."""

    def __init__(self, preset: Preset, ablation: Ablation = Ablation(), bn_momentum: float = 0.2) -> None:
        super().__init__()
        if preset.frames % 8 != 0:
            raise ValueError(f"frames must be a multiple of 8 (I3D downsamples time by 8), got {preset.frames}")
        self.preset = preset
        self.ablation = ablation
        self.backbone = InceptionI3d(preset.width_mult, bn_momentum)
        channels = self.backbone.out_channels
        self.channels = channels
        span = preset.frames // 8  # Mixed_5c's temporal length
        self.temporal = nn.Conv3d(channels, channels, (span, 1, 1), stride=(span, 1, 1))
        if ablation.interaction_graph:
            self.graph = InteractionGraph(channels, ablation.self_term, ablation.graph, ablation.mask_padding)
            geometric = ablation.graph == "geometric"
            self.gcn = nn.ModuleList([GraphConv(channels, geometric, ablation.residual) for _ in range(3)])
        if ablation.box_position:
            self.position = nn.Linear(POSITION_FEATURES, channels)
        if ablation.frame_roi:
            self.frame_roi = nn.Linear(3 * FRAME_ROI_SIZE * FRAME_ROI_SIZE, channels)
        head_in = 2 * channels if ablation.global_descriptor else channels
        self.mlp = nn.Sequential(nn.Linear(head_in, channels), nn.ReLU(), nn.Linear(channels, 1))

    def node_features(self, features: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """RoIAlign 7x7 on the temporally aggregated map, then spatial max pool: [B, N, C]."""
        aggregated = F.relu(self.temporal(features)).squeeze(2)  # [B, C, h, w]
        batch, num = boxes.shape[0], boxes.shape[1]
        rois = _roi_rows(boxes, aggregated.shape[2], aggregated.shape[3])
        pooled = roi_align(aggregated, rois, output_size=(7, 7), spatial_scale=1.0, sampling_ratio=-1, aligned=True)
        return pooled.amax(dim=(2, 3)).reshape(batch, num, self.channels)

    def encode(self, clip: torch.Tensor) -> Encoded:
        """The clip's part of the work, once for any number of box sets."""
        return Encoded(self.backbone(clip), clip[:, :, -1])

    def nodes(self, encoded: Encoded, boxes: torch.Tensor) -> torch.Tensor:
        """The graph's input V [B, N, C]: the RoI features, plus the variants' extra cues."""
        nodes = self.node_features(encoded.features, boxes)
        if self.ablation.box_position:
            nodes = nodes + self.position(box_position(boxes))
        if self.ablation.frame_roi:
            frame = encoded.frame
            rois = _roi_rows(boxes, frame.shape[2], frame.shape[3])
            size = (FRAME_ROI_SIZE, FRAME_ROI_SIZE)
            pixels = roi_align(frame, rois, output_size=size, spatial_scale=1.0, sampling_ratio=2, aligned=True)
            nodes = nodes + self.frame_roi(pixels.reshape(boxes.shape[0], boxes.shape[1], -1))
        return nodes

    def forward(self, clip: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(self.encode(clip), boxes))

    def logits(self, encoded: Encoded, boxes: torch.Tensor) -> torch.Tensor:
        """The pre-sigmoid scores [B, N] from the encoded clip (see encode), so that one backbone
        pass can serve several sets of boxes."""
        features = encoded.features
        nodes = self.nodes(encoded, boxes)
        if self.ablation.interaction_graph:
            edges = self.graph(nodes, boxes)
            # The geometry the messages carry: E aggregates g_ij as it aggregates v_j (fixed per clip).
            geometry = None
            if self.ablation.graph == "geometric":
                geometry = (edges.unsqueeze(3) * pair_geometry(boxes)).sum(dim=2)  # [B, N, G]
            for layer in self.gcn:
                nodes = layer(edges, nodes, geometry)
        if self.ablation.global_descriptor:
            descriptor = features.mean(dim=(2, 3, 4))  # [B, C]
            tiled = descriptor.unsqueeze(1).expand(-1, nodes.shape[1], -1)
            nodes = torch.cat([nodes, tiled], dim=2)
        return self.mlp(nodes).squeeze(2)

    def describe(self) -> dict[str, object]:
        # The boxes-only switches are left out while off, so the visual models' metadata stays as it was.
        ablation = {k: v for k, v in asdict(self.ablation).items() if k not in BOXES_ONLY_KEYS or v}
        return {"preset": asdict(self.preset), "ablation": ablation, "channels": self.channels}


# ---------------------------------------------------------------------------------------------
# The boxes-only variant (issue 28): no pixels, so it can be trained on annotations alone (TOI)

BOXES_ONLY_KEYS = ("boxes_only", "box_context", "box_linear")
# Node width of the boxes-only model: its inputs are a few numbers per box.
BOXES_CHANNELS = 64
# Features of one box alone (see box_geometry).
BOX_FEATURES = 13
# Features of a box among the others of its frame (see box_context_features).
CONTEXT_FEATURES = 6


def box_geometry(boxes: torch.Tensor) -> torch.Tensor:
    """[B, N, BOX_FEATURES]: box_position's 8 (corners, centre, log width and height), then the log
    aspect, the distance of the centre to the image's vertical centre line (the ego lane's side),
    the square root of the area, and width and height, all in normalised image units."""
    x1, y1, x2, y2 = boxes.unbind(dim=2)
    w = (x2 - x1).clamp_min(1e-3)
    h = (y2 - y1).clamp_min(1e-3)
    centre = ((x1 + x2) / 2 - 0.5).abs()
    extra = [torch.log(w) - torch.log(h), centre, torch.sqrt(w * h), w, h]
    return torch.cat([box_position(boxes), torch.stack(extra, dim=2)], dim=2)


def box_context_features(boxes: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
    """[B, N, CONTEXT_FEATURES]: where box i stands among the frame's other real boxes j: the share
    of them that are larger, whose bottom edge is lower (nearer, in a forward camera) and whose
    centre is nearer the centre line; the largest horizontal overlap (relative to the narrower box)
    with a box whose bottom is lower (something in front of it), the largest share of its area
    covered by such a box, and the frame's real box count / N. `real` [B, N] is 1 for a real slot."""
    x1, y1, x2, y2 = boxes.unbind(dim=2)
    w = (x2 - x1).clamp_min(1e-3)
    h = (y2 - y1).clamp_min(1e-3)
    area, centre = w * h, ((x1 + x2) / 2 - 0.5).abs()
    num = boxes.shape[1]
    others = real.unsqueeze(1) * (1.0 - torch.eye(num, dtype=boxes.dtype, device=boxes.device))  # [B, i, j]
    count = others.sum(dim=2).clamp_min(1.0)

    def share(greater: torch.Tensor) -> torch.Tensor:  # of the others j for which greater[b, i, j]
        return (others * greater.to(boxes.dtype)).sum(dim=2) / count

    def col(v: torch.Tensor) -> torch.Tensor:  # [B, N, N]: v_j
        return v.unsqueeze(1).expand(-1, num, -1)

    def row(v: torch.Tensor) -> torch.Tensor:  # [B, N, N]: v_i
        return v.unsqueeze(2).expand(-1, -1, num)

    lower = others * (col(y2) > row(y2)).to(boxes.dtype)
    across = (torch.minimum(row(x2), col(x2)) - torch.maximum(row(x1), col(x1))).clamp_min(0.0)
    down = (torch.minimum(row(y2), col(y2)) - torch.maximum(row(y1), col(y1))).clamp_min(0.0)
    in_front = (lower * (across / torch.minimum(row(w), col(w))).clamp(0.0, 1.0)).amax(dim=2)
    covered = (lower * (across * down / row(area)).clamp(0.0, 1.0)).amax(dim=2)
    features = [share(col(area) > row(area)), share(col(y2) > row(y2)), share(col(centre) < row(centre)),
                in_front, covered, real.sum(dim=1, keepdim=True).expand(-1, num) / num]  # fmt: skip
    return torch.stack(features, dim=2)


class BoxesImportanceModel(nn.Module):
    """boxes [B,N,4] normalised (x1,y1,x2,y2), padded with the hood box -> scores [B,N]; no clip.

    Nodes: each box's geometry (and with `box_context` its place among the others) through a
    two-layer MLP to C channels; the same interaction graph and graph convolutions as the visual
    model (the geometric graph's g_ij as edge input); a global descriptor from the set of real
    boxes (mean and max of their nodes and their count, through a linear layer), tiled and
    concatenated; the shared MLP and a sigmoid. Padding slots (the hood box) are left out of the
    descriptor and of the context features; their scores mean nothing (the CLI drops them).
    """

    def __init__(self, preset: Preset, ablation: Ablation, channels: int = BOXES_CHANNELS) -> None:
        super().__init__()
        if not ablation.boxes_only:
            raise ValueError("BoxesImportanceModel is the --boxes-only variant")
        self.preset = preset
        self.ablation = ablation
        self.channels = channels
        inputs = BOX_FEATURES + (CONTEXT_FEATURES if ablation.box_context else 0)
        self.encoder = nn.Sequential(nn.Linear(inputs, channels), nn.ReLU(), nn.Linear(channels, channels), nn.ReLU())
        if ablation.interaction_graph:
            self.graph = InteractionGraph(channels, ablation.self_term, ablation.graph, ablation.mask_padding)
            geometric = ablation.graph == "geometric"
            self.gcn = nn.ModuleList([GraphConv(channels, geometric, ablation.residual) for _ in range(3)])
        if ablation.global_descriptor:
            self.descriptor = nn.Linear(2 * channels + 1, channels)
        head_in = 2 * channels if ablation.global_descriptor else channels
        self.mlp = nn.Sequential(nn.Linear(head_in, channels), nn.ReLU(), nn.Linear(channels, 1))
        if ablation.box_linear:
            self.linear = nn.Linear(BOX_FEATURES + CONTEXT_FEATURES, 1)

    def features(self, boxes: torch.Tensor, context: bool | None = None) -> torch.Tensor:
        """The node encoder's input [B, N, F] (with `context`, the context features whatever the switch)."""
        geometry = box_geometry(boxes)
        if not (self.ablation.box_context if context is None else context):
            return geometry
        real = (~padding_mask(boxes)).to(boxes.dtype)
        return torch.cat([geometry, box_context_features(boxes, real)], dim=2)

    def forward(self, boxes: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(boxes))

    def logits(self, boxes: torch.Tensor) -> torch.Tensor:
        """The pre-sigmoid scores [B, N]."""
        nodes = self.encoder(self.features(boxes))
        encoded = nodes
        if self.ablation.interaction_graph:
            edges = self.graph(nodes, boxes)
            geometry = None
            if self.ablation.graph == "geometric":
                geometry = (edges.unsqueeze(3) * pair_geometry(boxes)).sum(dim=2)
            for layer in self.gcn:
                nodes = layer(edges, nodes, geometry)
        if self.ablation.global_descriptor:
            real = (~padding_mask(boxes)).to(boxes.dtype).unsqueeze(2)  # [B, N, 1]
            count = real.sum(dim=1)  # [B, 1]
            mean = (encoded * real).sum(dim=1) / count.clamp_min(1.0)
            # The nodes are ReLU outputs (>= 0), so zeroed padding never wins the max.
            peak = (encoded * real).amax(dim=1)
            pooled = torch.cat([mean, peak, count / boxes.shape[1]], dim=1)
            descriptor = F.relu(self.descriptor(pooled))
            nodes = torch.cat([nodes, descriptor.unsqueeze(1).expand(-1, nodes.shape[1], -1)], dim=2)
        logits = self.mlp(nodes).squeeze(2)
        if self.ablation.box_linear:
            logits = logits + self.linear(self.features(boxes, context=True)).squeeze(2)
        return logits

    def describe(self) -> dict[str, object]:
        # box_linear is left out while off, so the exports from before it have the same metadata.
        ablation = {k: v for k, v in asdict(self.ablation).items() if k != "box_linear" or v}
        return {"proposals": self.preset.proposals, "ablation": ablation, "channels": self.channels}


def random_boxes(batch: int, proposals: int, seed: int, real: int | None = None) -> torch.Tensor:
    """[batch, proposals, 4] random boxes shaped like road objects (wider than tall, lower half of
    the frame more often), the last `proposals - real` slots padded with the hood box."""
    generator = torch.Generator().manual_seed(seed)
    cx = torch.rand((batch, proposals), generator=generator)
    bottom = 0.35 + 0.65 * torch.rand((batch, proposals), generator=generator)
    h = (0.02 + 0.4 * torch.rand((batch, proposals), generator=generator) ** 2).clamp_max(bottom)
    w = h * (0.4 + 2.0 * torch.rand((batch, proposals), generator=generator))
    boxes = torch.stack([cx - w / 2, bottom - h, cx + w / 2, bottom], dim=2).clamp(0.0, 1.0)
    if real is not None:
        boxes[:, real:] = torch.tensor(HOOD_BOX)
    return boxes


def random_init_boxes(model: BoxesImportanceModel, seed: int) -> None:
    """A deterministic untrained boxes-only model whose scores differ across boxes: PyTorch's init
    from `seed`, then the last layer rescaled so its logits spread by LOGIT_SPREAD_V2 around 0 over
    random boxes (a fixture's scores must vary, or tests that compare them say nothing)."""
    generator_state = torch.get_rng_state()
    torch.manual_seed(seed)
    for module in model.modules():
        if isinstance(module, nn.Linear):
            module.reset_parameters()
    torch.set_rng_state(generator_state)
    boxes = random_boxes(CALIBRATION_CLIPS, model.preset.proposals, seed + 1, real=model.preset.proposals // 2)
    real = ~padding_mask(boxes)
    with torch.no_grad():
        logits = model.logits(boxes)[real]
        spread = float(logits.std().clamp_min(1e-12)) / LOGIT_SPREAD_V2
        last = model.mlp[2]
        last.weight.div_(spread)
        last.bias.copy_((last.bias - logits.mean()) / spread)
    model.eval()


class CheckpointError(ValueError):
    """A checkpoint whose keys or shapes do not fit the model."""


def _check_and_load(module: nn.Module, state: Mapping[str, torch.Tensor], ignored_prefixes: tuple[str, ...]) -> None:
    expected = module.state_dict()
    state = {k: v for k, v in state.items() if not k.startswith(ignored_prefixes)}
    missing = sorted(k for k in expected if k not in state and not k.endswith("num_batches_tracked"))
    unexpected = sorted(k for k in state if k not in expected)
    mis_shaped = sorted(
        f"{k} (checkpoint {tuple(v.shape)}, model {tuple(expected[k].shape)})"
        for k, v in state.items()
        if k in expected and tuple(v.shape) != tuple(expected[k].shape)
    )
    problems = []
    if missing:
        problems.append("missing keys: " + ", ".join(missing))
    if unexpected:
        problems.append("unexpected keys: " + ", ".join(unexpected))
    if mis_shaped:
        problems.append("mis-shaped keys: " + ", ".join(mis_shaped))
    if problems:
        raise CheckpointError("; ".join(problems))
    module.load_state_dict(state, strict=False)


def _read_state_dict(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    try:
        # weights_only: a checkpoint from elsewhere never runs pickled code.
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise CheckpointError(f"{path}: not a state_dict of tensors (pickled objects, or not PyTorch)") from error
    except EOFError as error:
        raise CheckpointError(f"{path}: empty or cut off") from error
    except RuntimeError as error:  # torch's zip reader on a damaged archive
        raise CheckpointError(f"{path}: not a complete PyTorch file") from error
    if isinstance(state, Mapping) and "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: not a state_dict of tensors")
    return dict(state)


def load_strict(module: nn.Module, path: str | os.PathLike[str]) -> None:
    """A state_dict file (torch.save) that must fit `module` exactly; CheckpointError lists what does not."""
    _check_and_load(module, _read_state_dict(path), ignored_prefixes=())


def load_checkpoint(model: ImportanceModel, path: str) -> None:
    """A full checkpoint of this model (a state_dict saved by torch.save), loaded strictly."""
    load_strict(model, path)


def load_i3d_backbone(model: ImportanceModel, path: str) -> None:
    """Backbone-only initialisation from the PyTorch I3D port's checkpoint (e.g. rgb_imagenet.pt).

    Its classifier (`logits.*`) is not part of this model and is ignored; anything else that does
    not fit stops with an error listing the keys.
    """
    _check_and_load(model.backbone, _read_state_dict(path), ignored_prefixes=("logits.",))


def random_init(model: ImportanceModel, seed: int, version: int = 1) -> None:
    """A deterministic untrained initialisation whose scores differ across boxes.

    PyTorch's default init gives nearly the same score for every box, which makes every comparison
    vacuous. He init keeps activations alive through the deep backbone; BatchNorm statistics are
    calibrated on one synthetic batch; the last layer is rescaled so its logits spread around 0.

    Version 1 stops there; on clips unlike its calibration batch (uniform noise) a paper-size
    model's logits then lie 10-50 from 0 and every box of a clip gets the same score. Version 2
    (RANDOM_INIT_VERSION, what export.py writes) keeps them apart on any clip: see
    _center_head_on_boxes. Version 1, the default here, stays so that its exports (the fixture
    models) and trainings started from it (train.py --init-seed) can be rebuilt.
    """
    if version not in RANDOM_INIT_VERSIONS:
        raise ValueError(f"unknown random_init version {version}; choose from {RANDOM_INIT_VERSIONS}")
    generator = torch.Generator().manual_seed(seed)
    for module in model.modules():
        if isinstance(module, (nn.Conv3d, nn.Linear)):
            fan_in = module.weight[0].numel()
            std = math.sqrt(2.0 / fan_in)
            with torch.no_grad():
                module.weight.copy_(torch.randn(module.weight.shape, generator=generator) * std)
                if module.bias is not None:
                    module.bias.copy_(torch.randn(module.bias.shape, generator=generator) * 0.1)
        elif isinstance(module, nn.BatchNorm3d):
            with torch.no_grad():
                module.weight.fill_(1.0)
                module.bias.zero_()
    clip, boxes = synthetic_inputs(model.preset, batch=CALIBRATION_CLIPS, seed=seed + 1)
    momenta = {}
    for name, module in model.named_modules():
        if isinstance(module, nn.BatchNorm3d):
            momenta[name] = module.momentum
            module.reset_running_stats()
            module.momentum = None  # cumulative average: one pass gives this batch's statistics
    model.train()
    with torch.no_grad():
        model(clip, boxes)
    for name, module in model.named_modules():
        if isinstance(module, nn.BatchNorm3d):
            module.momentum = momenta[name]
    model.eval()
    if version >= 2:
        noise_generator = torch.Generator().manual_seed(seed + 2)
        size = (NOISE_CALIBRATION_CLIPS, 3, model.preset.frames, model.preset.height, model.preset.width)
        noise = torch.rand(size, generator=noise_generator) * 2 - 1
        _, noise_boxes = synthetic_inputs(model.preset, batch=NOISE_CALIBRATION_CLIPS, seed=seed + 3)
        clip, boxes = torch.cat([clip, noise]), torch.cat([boxes, noise_boxes])
    head_input = _head_input(model, clip, boxes)
    if version >= 2:
        _center_head_on_boxes(model, head_input)
    _calibrate_last_layer(model, head_input, LOGIT_SPREAD if version == 1 else LOGIT_SPREAD_V2)


def _head_input(model: ImportanceModel, clip: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """What the head's first layer sees on a batch: [B, N, C] nodes, then the global descriptor."""
    captured: list[torch.Tensor] = []
    hook = model.mlp[0].register_forward_hook(lambda _m, inputs, _out: captured.append(inputs[0].detach()))
    with torch.no_grad():
        model(clip, boxes)
    hook.remove()
    return captured[0]


def _center_head_on_boxes(model: ImportanceModel, head_input: torch.Tensor) -> None:
    """Make the head's first layer blind to the directions in which whole clips' nodes differ most.

    The RoI features are non-negative and every graph layer adds one vector common to all nodes, so
    a clip's nodes share a large common part whose size follows the clip's content (a clip of
    uniform noise has nodes 10x longer than a smooth one) and differ little around it. Removed
    from the head's view of the nodes (the top COMMON_DIRECTIONS singular vectors of the clips'
    mean nodes), the common part no longer pushes whole clips into saturation; the global
    descriptor stays seen. Measured at paper size (seeds 0-2, 6 new noise and 6 new smooth clips
    each): the least spread of a noise clip's scores is 0.012 with two directions, 8 noise clips
    and logits spread by 1.0 (0.010 on smooth clips), against 0.001-0.005 with one direction, 4
    noise clips or a spread of 1.5, which favour the smooth clips.
    """
    nodes = head_input[..., : model.channels]
    directions, _, _ = torch.linalg.svd(nodes.mean(dim=1).T, full_matrices=False)
    common = directions[:, :COMMON_DIRECTIONS]
    first = model.mlp[0]
    with torch.no_grad():
        node_weight = first.weight[:, : model.channels]
        node_weight.copy_(node_weight - (node_weight @ common) @ common.T)


def _calibrate_last_layer(model: ImportanceModel, head_input: torch.Tensor, target: float) -> None:
    """Rescale the last layer so that its logits spread around 0 (standard deviation `target`)
    over a varied batch of clips (`head_input`, _head_input's).

    With E = softmax(IS) + I every row of the softmax is the same (phi is linear), so each graph
    layer adds one vector common to all nodes; at random init it dominates, and whole clips differ
    far more than the boxes within one. Unscaled, every box of a clip saturates to the same score.
    """
    last = model.mlp[2]
    with torch.no_grad():
        logits = model.mlp(head_input)
    spread = float(logits.std().clamp_min(1e-12)) / target
    with torch.no_grad():
        last.weight.div_(spread)
        last.bias.copy_((last.bias - logits.mean()) / spread)


def synthetic_inputs(preset: Preset, batch: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth random clip in [-1, 1] and valid random boxes, for calibration and verification."""
    generator = torch.Generator().manual_seed(seed)
    size = (preset.frames, preset.height, preset.width)
    parts = []
    for item in range(batch):
        # Alternate smooth and blocky content of varying scale: natural frames and flat graphics.
        cells = 2 + int(torch.randint(0, 12, (1,), generator=generator))
        coarse = torch.rand((1, 3, preset.frames, cells, cells), generator=generator) * 2 - 1
        mode = "trilinear" if item % 2 == 0 else "nearest"
        parts.append(F.interpolate(coarse, size=size, mode=mode))
    clip = torch.cat(parts)
    noise = torch.rand(clip.shape, generator=generator) * 0.4 - 0.2
    # Clips differ in contrast and brightness, as real ones do.
    contrast = torch.rand((batch, 1, 1, 1, 1), generator=generator) * 0.8 + 0.2
    brightness = torch.rand((batch, 1, 1, 1, 1), generator=generator) * 0.8 - 0.4
    clip = ((clip + noise) * contrast + brightness).clamp(-1, 1)
    corners = torch.rand((batch, preset.proposals, 2, 2), generator=generator)
    low = corners.min(dim=2).values
    high = corners.max(dim=2).values.clamp_min(low + 0.05).clamp_max(1.0)
    boxes = torch.cat([low, high], dim=2)
    return clip, boxes


def build(preset_name: str, ablation: Ablation = Ablation()) -> ImportanceModel:
    """The model of a preset and variant; with `ablation.boxes_only` a BoxesImportanceModel (the
    preset gives only N), typed as ImportanceModel since both score boxes the same way."""
    if preset_name not in PRESETS:
        raise ValueError(f"unknown preset {preset_name!r}; choose from {', '.join(PRESETS)}")
    if ablation.boxes_only:
        return BoxesImportanceModel(PRESETS[preset_name], ablation).eval()  # type: ignore[return-value]
    return ImportanceModel(PRESETS[preset_name], ablation).eval()
