"""Box-only torchvision Mask R-CNN detectors for export, under the detector contract v1.

The mask branch is removed: only boxes are needed, they are identical without it, and the mask
head is a large share of the cost.
"""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from collections.abc import Iterator

import torch
import torchvision.ops.poolers
from torch import nn
from torchvision.models import detection
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNPredictor
from torchvision.models.detection.rpn import AnchorGenerator
from torchvision.ops import MultiScaleRoIAlign

from importance import model as importance_model

# torchvision's COCO category names by id (91 slots; "N/A" marks ids COCO does not use).
COCO_LABELS: list[str] = list(detection.MaskRCNN_ResNet50_FPN_Weights.COCO_V1.meta["categories"])

# person, bicycle, car, motorcycle, bus, train, truck, traffic light, stop sign (model.tex).
ROAD_CLASSES = [1, 2, 3, 4, 6, 7, 8, 10, 13]

# torchvision's default box score threshold: keeps NMS input bounded (0 floods it).
BOX_SCORE_THRESH = 0.05

# Spread of the tiny detector's class logits over RoIs at its untrained calibration.
CLASS_LOGIT_SPREAD = 2.0

ARCHS = {
    "maskrcnn_resnet50_fpn_v2": (detection.maskrcnn_resnet50_fpn_v2, detection.MaskRCNN_ResNet50_FPN_V2_Weights),
    "maskrcnn_resnet50_fpn": (detection.maskrcnn_resnet50_fpn, detection.MaskRCNN_ResNet50_FPN_Weights),
}


class WeightsUnavailable(RuntimeError):
    """Pretrained weights could not be obtained (e.g. no network)."""


def strip_masks(model: detection.MaskRCNN) -> detection.MaskRCNN:
    """Remove the mask branch; RoIHeads then returns boxes, labels and scores only."""
    model.roi_heads.mask_roi_pool = None
    model.roi_heads.mask_head = None
    model.roi_heads.mask_predictor = None
    return model


def build_torchvision(arch: str, weights: str, min_size: int) -> detection.MaskRCNN:
    """`weights` is "coco" (torchvision's pretrained download), "random", or a state_dict path."""
    if arch not in ARCHS:
        raise ValueError(f"unknown detector arch {arch!r}; choose from {', '.join(ARCHS)}")
    builder, weight_enum = ARCHS[arch]
    kwargs = {"min_size": min_size, "box_score_thresh": BOX_SCORE_THRESH}
    if weights == "coco":
        try:
            model = builder(weights=weight_enum.COCO_V1, **kwargs)
        except Exception as error:  # urllib/hub raise many types; all mean "no weights"
            raise WeightsUnavailable(
                f"could not obtain torchvision's COCO weights for {arch} ({type(error).__name__}: {error}); "
                "on a machine without network access pass --weights PATH (a state_dict) or --weights random"
            ) from error
    else:
        torch.manual_seed(0)  # random weights are the same on every export
        model = builder(weights=None, weights_backbone=None, **kwargs)
        if weights != "random":
            importance_model.load_strict(model, weights)
    return strip_masks(model).eval()


class TinyBackbone(nn.Sequential):
    """Four strided convolutions to one 16-channel map at 1/16 resolution."""

    def __init__(self, channels: int = 16) -> None:
        layers: list[nn.Module] = []
        in_channels = 3
        for out_channels in (8, 12, channels, channels):
            layers += [nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1), nn.ReLU()]
            in_channels = out_channels
        super().__init__(*layers)
        self.out_channels = channels


def build_tiny(seed: int, min_size: int = 320, max_size: int = 544) -> detection.MaskRCNN:
    """A real torchvision Mask R-CNN (mask branch then removed) with a tiny backbone, random weights.

    Untrained, its class scores would be near-uniform over the 91 COCO slots (about 1/91 each) and
    nothing would pass any useful threshold. The classifier bias is therefore raised for the road
    classes, so that the untrained detector yields road-class boxes that depend on the image content;
    the metadata threshold is then chosen so each fixture clip gets between 3 and 40 of them.
    """
    torch.manual_seed(seed)
    backbone = TinyBackbone()
    anchors = AnchorGenerator(sizes=((32, 64, 128, 256),), aspect_ratios=((0.5, 1.0, 2.0),))
    box_pool = MultiScaleRoIAlign(featmap_names=["0"], output_size=7, sampling_ratio=2)
    mask_pool = MultiScaleRoIAlign(featmap_names=["0"], output_size=14, sampling_ratio=2)
    representation = 64
    model = detection.MaskRCNN(
        backbone,
        min_size=min_size,
        max_size=max_size,
        rpn_anchor_generator=anchors,
        box_roi_pool=box_pool,
        box_head=TwoMLPHead(backbone.out_channels * 7 * 7, representation),
        box_predictor=FastRCNNPredictor(representation, len(COCO_LABELS)),
        mask_roi_pool=mask_pool,
        mask_predictor=MaskRCNNPredictor(256, 256, len(COCO_LABELS)),
        rpn_pre_nms_top_n_test=300,
        rpn_post_nms_top_n_test=100,
        box_score_thresh=BOX_SCORE_THRESH,
        box_detections_per_img=100,
    )
    model = strip_masks(model).eval()
    _calibrate_classifier(model, torch.Generator().manual_seed(seed))
    return model


class SmallBackbone(nn.Sequential):
    """Six 3x3 convolutions (the last dilated) to one 64-channel map at 1/8 resolution: a 12 px
    wide pedestrian 20 m ahead spans more than one cell there, against less than one at 1/16."""

    SPEC = ((3, 16, 2, 1), (16, 32, 2, 1), (32, 32, 1, 1), (32, 48, 2, 1), (48, 48, 1, 1), (48, 64, 1, 2))
    OUT_CHANNELS = 64

    def __init__(self) -> None:
        layers: list[nn.Module] = []
        for cin, cout, stride, dilation in self.SPEC:
            layers += [nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation), nn.ReLU()]
        super().__init__(*layers)
        self.out_channels = self.OUT_CHANNELS


def build_small(seed: int) -> detection.FasterRCNN:
    """A box-only torchvision detector (Faster R-CNN = Mask R-CNN without its mask branch) with
    SmallBackbone, anchors from 12 px with tall ratios for pedestrians and traffic lights, at the
    frame's own resolution for 640x360 (min size 360, max size 640)."""
    torch.manual_seed(seed)
    anchors = AnchorGenerator(sizes=((12, 24, 48, 96, 192),), aspect_ratios=((0.5, 1.0, 2.0, 3.5),))
    return _small_faster_rcnn(SmallBackbone(), anchors, ["0"])


def _small_faster_rcnn(
    backbone: nn.Module, anchors: AnchorGenerator, levels: list[str], proposals: tuple[int, int] = (300, 100)
) -> detection.FasterRCNN:
    """The Faster R-CNN around the small backbones: RoIAlign 7x7 on `levels`, a 128-wide box head,
    `proposals` = the RPN's test-time boxes per level before NMS and in all after it."""
    return detection.FasterRCNN(
        backbone,
        min_size=360,
        max_size=640,
        rpn_anchor_generator=anchors,
        box_roi_pool=MultiScaleRoIAlign(featmap_names=levels, output_size=7, sampling_ratio=2),
        box_head=TwoMLPHead(SmallBackbone.OUT_CHANNELS * 7 * 7, 128),
        box_predictor=FastRCNNPredictor(128, len(COCO_LABELS)),
        rpn_pre_nms_top_n_test=proposals[0],
        rpn_post_nms_top_n_test=proposals[1],
        box_score_thresh=BOX_SCORE_THRESH,
        box_detections_per_img=100,
    ).eval()


class SmallFpnBackbone(SmallBackbone):
    """SmallBackbone (the same layers, so its trained weights load) with a second output at 1/4
    resolution: the stride-4 features through a 1x1 lateral convolution plus the 1/8 map upsampled,
    as in an FPN. A 6-18 px wide pedestrian or traffic light covers two to four cells there.
    The lateral convolution starts at zero, so the 1/4 level starts as the 1/8 map upsampled."""

    STRIDE_4_LAYERS = 6  # three convolutions with their ReLUs: strides 2, 2, 1

    def __init__(self) -> None:
        super().__init__()
        self.lateral = nn.Conv2d(self.SPEC[2][1], self.out_channels, 1)
        nn.init.zeros_(self.lateral.weight)
        nn.init.zeros_(self.lateral.bias)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:  # type: ignore[override]
        layers = list(self.children())[: 2 * len(self.SPEC)]  # not the lateral convolution
        fine = image
        for layer in layers[: self.STRIDE_4_LAYERS]:
            fine = layer(fine)
        coarse = fine
        for layer in layers[self.STRIDE_4_LAYERS :]:
            coarse = layer(coarse)
        upsampled = nn.functional.interpolate(coarse, size=fine.shape[-2:], mode="nearest")
        return OrderedDict([("0", self.lateral(fine) + upsampled), ("1", coarse)])


def build_small_fpn(seed: int) -> detection.FasterRCNN:
    """build_small with SmallFpnBackbone: anchors of 6-24 px on the 1/4 level and 12-192 px (those
    of `small`) on the 1/8 level; RoIs under 112 px pool from the 1/4 level (torchvision's rule)."""
    torch.manual_seed(seed)
    anchors = AnchorGenerator(
        sizes=((6, 9, 12, 18, 24), (12, 24, 48, 96, 192)), aspect_ratios=((0.5, 1.0, 2.0, 3.5),) * 2
    )
    # 300 proposals, not small's 100: on the validation clips the important objects found rise from
    # 90.8% to 92.1% (the pipeline's AP11 0.878 -> 0.866); the training-time counts are unchanged.
    return _small_faster_rcnn(SmallFpnBackbone(), anchors, ["0", "1"], proposals=(1000, 300))


SYNTHETIC_ARCHS = ("tiny", "small", "small-fpn")


def build_synthetic(arch: str, seed: int) -> detection.FasterRCNN:
    """The small detectors trained on synth.py frames: `tiny` (build_tiny), `small` (build_small) or
    `small-fpn` (build_small_fpn)."""
    if arch == "tiny":
        return build_tiny(seed)
    if arch == "small":
        return build_small(seed)
    if arch == "small-fpn":
        return build_small_fpn(seed)
    raise ValueError(f"unknown detector arch {arch!r}; choose from {', '.join(SYNTHETIC_ARCHS)}")


def _calibrate_classifier(model: detection.MaskRCNN, generator: torch.Generator) -> None:
    """Give the untrained classifier road-class scores that spread over (0, 1) with the content.

    Logit rows are random directions scaled to a fixed spread over the RoIs of two synthetic
    images; the 82 other COCO slots get a very low bias, so softmax competes among the road
    classes and the background instead of flattening every score to about 1/91.
    """
    captured: list[torch.Tensor] = []
    hook = model.roi_heads.box_head.register_forward_hook(lambda _m, _i, out: captured.append(out.detach()))
    with torch.no_grad():
        model(synthetic_images(generator))
    hook.remove()
    features = torch.cat(captured)  # [RoIs, representation]
    classes = len(COCO_LABELS)
    weight = torch.randn((classes, features.shape[1]), generator=generator)
    logits = features @ weight.T
    scale = CLASS_LOGIT_SPREAD / logits.std(dim=0).clamp_min(1e-6)
    bias = torch.full((classes,), -20.0)
    bias[ROAD_CLASSES] = 0.0
    bias[0] = 1.0  # background: most RoIs stay below a useful threshold
    predictor = model.roi_heads.box_predictor
    with torch.no_grad():
        predictor.cls_score.weight.copy_(weight * scale.unsqueeze(1))
        predictor.cls_score.bias.copy_(bias - logits.mean(dim=0) * scale)


def synthetic_images(generator: torch.Generator) -> list[torch.Tensor]:
    """Two smooth random images of different sizes, values in [0, 1]."""
    images = []
    for height, width in ((360, 640), (300, 420)):
        coarse = torch.rand((1, 3, 12, 20), generator=generator)
        image = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bilinear")[0]
        images.append((image + torch.rand(image.shape, generator=generator) * 0.1).clamp(0, 1))
    return images


class BoxOnlyDetector(nn.Module):
    """image [3, h, w] in [0, 1] -> boxes [K, 4] (input pixels), labels int64 [K], scores [K]."""

    def __init__(self, model: detection.MaskRCNN) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        result = self.model([image])[0]
        return result["boxes"], result["labels"], result["scores"]


def _merge_levels_by_gather(levels: torch.Tensor, unmerged_results: list[torch.Tensor]) -> torch.Tensor:
    """Put per-level RoIAlign results back in RoI order with one Concat and one Gather.

    torchvision's export version scatters each level into a zero tensor (ScatterElements over the
    whole [RoIs, C, 7, 7] block, once per level), which ONNX Runtime runs on one thread. Here only
    a 1-D inverse permutation is scattered; the values are the same.
    """
    order = torch.cat([torch.where(levels == level)[0] for level in range(len(unmerged_results))])
    positions = torch.arange(order.size(0), dtype=order.dtype, device=order.device)
    inverse = torch.zeros_like(order).scatter(0, order, positions)
    return torch.cat(unmerged_results)[inverse]


@contextlib.contextmanager
def export_friendly_roi_merge() -> Iterator[None]:
    """While tracing for export, MultiScaleRoIAlign merges levels by gather (see above)."""
    original = torchvision.ops.poolers._onnx_merge_levels
    torchvision.ops.poolers._onnx_merge_levels = _merge_levels_by_gather
    try:
        yield
    finally:
        torchvision.ops.poolers._onnx_merge_levels = original
