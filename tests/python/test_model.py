"""The importance model as the paper defines it (model.tex), and checkpoint loading."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import onnx
import pytest
import torch
import torchvision

from importance import model as im
from importance import onnx_export

REPO = Path(__file__).resolve().parents[2]

# Keys and shapes of the PyTorch I3D port's rgb_imagenet.pt, written out independently of our
# module tree: if a layer is renamed or resized, these stop matching.
I3D_PORT_SAMPLE_SHAPES = {
    "Conv3d_1a_7x7.conv3d.weight": (64, 3, 7, 7, 7),
    "Conv3d_1a_7x7.bn.running_mean": (64,),
    "Conv3d_2b_1x1.conv3d.weight": (64, 64, 1, 1, 1),
    "Conv3d_2c_3x3.conv3d.weight": (192, 64, 3, 3, 3),
    "Mixed_3b.b0.conv3d.weight": (64, 192, 1, 1, 1),
    "Mixed_3b.b1a.conv3d.weight": (96, 192, 1, 1, 1),
    "Mixed_3b.b1b.conv3d.weight": (128, 96, 3, 3, 3),
    "Mixed_3b.b2b.conv3d.weight": (32, 16, 3, 3, 3),
    "Mixed_3b.b3b.conv3d.weight": (32, 192, 1, 1, 1),
    "Mixed_4b.b0.conv3d.weight": (192, 480, 1, 1, 1),
    "Mixed_4f.b0.conv3d.weight": (256, 528, 1, 1, 1),
    "Mixed_5b.b0.conv3d.weight": (256, 832, 1, 1, 1),
    "Mixed_5c.b0.conv3d.weight": (384, 832, 1, 1, 1),
    "Mixed_5c.b3b.bn.running_var": (128,),
}
I3D_LOGITS = {"logits.conv3d.weight": (400, 1024, 1, 1, 1), "logits.conv3d.bias": (400,)}


def i3d_port_state_dict(seed: int) -> dict[str, torch.Tensor]:
    """A state dict laid out as the I3D port's checkpoint: no num_batches_tracked, with logits."""
    backbone = im.InceptionI3d()
    generator = torch.Generator().manual_seed(seed)
    state = {}
    for key, value in backbone.state_dict().items():
        if key.endswith("num_batches_tracked"):
            continue
        tensor = torch.randn(value.shape, generator=generator) * 0.05
        state[key] = tensor.abs() + 0.5 if key.endswith("running_var") else tensor
    for key, shape in I3D_LOGITS.items():
        state[key] = torch.randn(shape, generator=generator)
    return state


@pytest.fixture(scope="module")
def tiny() -> im.ImportanceModel:
    model = im.build("tiny")
    im.random_init(model, 0)
    return model


def test_mixed_5c_shape_of_the_paper_preset() -> None:
    model = im.build("paper")
    clip = torch.zeros((1, 3, 16, 200, 320))
    with torch.no_grad():
        features = model.backbone(clip)
    assert tuple(features.shape) == (1, 1024, 2, 7, 10)
    assert model.channels == 1024


def test_same_padding_matches_tensorflow() -> None:
    # TF "SAME": output = ceil(in / stride); total padding split with the extra one at the back.
    assert im.same_padding(200, 7, 2) == (2, 3)
    assert im.same_padding(25, 3, 2) == (1, 1)
    assert im.same_padding(16, 7, 2) == (2, 3)
    assert im.same_padding(2, 2, 2) == (0, 0)
    assert im.same_padding(13, 2, 2) == (0, 1)
    # A kernel smaller than the stride's remainder: TF pads nothing (ceil(13 / 2) = 7 = (13 - 1) / 2 + 1).
    assert im.same_padding(13, 1, 2) == (0, 0)
    assert im.same_padding(14, 1, 3) == (0, 0)


def test_a_scaled_layer_keeps_at_least_one_channel() -> None:
    """At a width multiplier below 1/16 the narrowest branches (16 channels) round to 0; they keep 1."""
    assert im._scale(16, 1 / 64) == 1
    assert im._scale(16, 0.125) == 2
    assert im._scaled_widths("Mixed_3b", 1 / 64) == (1, 2, 2, 1, 1, 1)


def test_batch_norm_momentum_is_the_papers_by_default() -> None:
    """experiment.tex: BatchNorm "with momentum 0.8" (Keras' weight of the old statistics), which is
    PyTorch's momentum 0.2 (the weight of the new batch), in every layer of the backbone."""
    for module in (im.InceptionI3d(0.125), im.Unit3D(3, 4), im.build("tiny")):
        norms = [m for m in module.modules() if isinstance(m, torch.nn.BatchNorm3d)]
        assert norms and all(m.momentum == pytest.approx(0.2) for m in norms)


def test_edge_rows_sum_to_two_with_diagonal_at_least_one(tiny: im.ImportanceModel) -> None:
    nodes = torch.rand((2, 40, tiny.channels))
    with torch.no_grad():
        edges = tiny.graph(nodes)
    assert torch.allclose(edges.sum(dim=2), torch.full((2, 40), 2.0), atol=1e-5)
    assert bool((torch.diagonal(edges, dim1=1, dim2=2) >= 1.0).all())


def test_softmax_rows_do_not_depend_on_the_row(tiny: im.ImportanceModel) -> None:
    # phi is linear, so IS_ij - IS_kj does not depend on j: every row has the same softmax.
    nodes = torch.rand((1, 40, tiny.channels))
    with torch.no_grad():
        rows = torch.softmax(tiny.graph.interaction_scores(nodes), dim=2)[0]
    assert torch.allclose(rows, rows[0:1].expand_as(rows), atol=1e-6)


def test_without_self_term_every_node_gets_the_same_features() -> None:
    model = im.build("tiny", im.Ablation(self_term=False))
    im.random_init(model, 0)
    nodes = torch.rand((1, 40, model.channels))
    with torch.no_grad():
        edges = model.graph(nodes)
        updated = model.gcn[0](edges, nodes)[0]
    assert torch.allclose(updated, updated[0:1].expand_as(updated), atol=1e-5)
    assert float(updated.std(dim=1).mean()) > 0  # not trivially all zero


def test_with_self_term_nodes_keep_their_own_features(tiny: im.ImportanceModel) -> None:
    nodes = torch.rand((1, 40, tiny.channels))
    with torch.no_grad():
        updated = tiny.gcn[0](tiny.graph(nodes), nodes)[0]
    assert float((updated - updated[0:1]).abs().max()) > 1e-3


def test_random_init_scores_differ_across_boxes(tiny: im.ImportanceModel) -> None:
    clip, boxes = im.synthetic_inputs(tiny.preset, batch=4, seed=555)
    with torch.no_grad():
        scores = tiny(clip, boxes)
    assert tuple(scores.shape) == (4, 40)
    assert bool(((scores > 0) & (scores < 1)).all())
    assert float(scores.std(dim=1).min()) > 0.01


def test_an_unknown_random_init_version_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown random_init version 3"):
        im.random_init(im.build("tiny"), 0, 3)


def test_random_init_version_2_changes_only_the_head() -> None:
    first, second = im.build("tiny"), im.build("tiny")
    im.random_init(first, 5, 1)
    im.random_init(second, 5, 2)
    changed = {name for (name, a), b in zip(first.state_dict().items(), second.state_dict().values(), strict=True)
               if not torch.equal(a, b)}  # fmt: skip
    assert changed == {"mlp.0.weight", "mlp.2.weight", "mlp.2.bias"}
    # The head's first layer no longer sees the directions of the nodes' common part.
    node_weight = second.mlp[0].weight[:, : second.channels].detach()
    assert int(torch.linalg.matrix_rank(node_weight)) == second.channels - im.COMMON_DIRECTIONS
    torch.testing.assert_close(second.mlp[0].weight[:, second.channels :], first.mlp[0].weight[:, first.channels :])


def test_random_init_is_deterministic() -> None:
    first, second = im.build("tiny"), im.build("tiny")
    im.random_init(first, 5)
    im.random_init(second, 5)
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def test_ablations_build_and_run() -> None:
    clip, boxes = im.synthetic_inputs(im.PRESETS["tiny"], batch=1, seed=3)
    for ablation in (im.Ablation(interaction_graph=False), im.Ablation(global_descriptor=False)):
        model = im.build("tiny", ablation)
        im.random_init(model, 1)
        with torch.no_grad():
            assert tuple(model(clip, boxes).shape) == (1, 40)
    assert not hasattr(im.build("tiny", im.Ablation(interaction_graph=False)), "graph")


def test_i3d_port_checkpoint_has_the_expected_layout() -> None:
    state = i3d_port_state_dict(0)
    for key, shape in I3D_PORT_SAMPLE_SHAPES.items():
        assert tuple(state[key].shape) == shape, key


def test_the_hood_box_is_the_contracts() -> None:
    """Padding slots are the ones equal to this box (the attention mask finds them so), and the
    Rust side pads with the contract's box: a changed constant would mask no slot at all."""
    assert im.HOOD_BOX == (0.07, 0.91, 0.97, 1.0)
    boxes = torch.tensor([[[0.1, 0.2, 0.3, 0.4], [0.07, 0.91, 0.97, 1.0]]])
    assert im.padding_mask(boxes).tolist() == [[False, True]]


def test_the_backbone_has_every_weight_of_inception_v1_i3d() -> None:
    """The I3D port's rgb_imagenet.pt holds 12,697,264 parameters, of which 410,000 are its
    400-class logits: every branch width of every mixing layer counts, also the inner ones that
    no interface shows (b1a, b2a) and that a checkpoint from another layout would not fit."""
    backbone = im.InceptionI3d()
    assert sum(p.numel() for p in backbone.parameters()) == 12_697_264 - 410_000
    assert backbone.out_channels == 1024


def test_i3d_port_checkpoint_loads_and_changes_the_output(tmp_path) -> None:
    path = tmp_path / "rgb_imagenet.pt"
    torch.save(i3d_port_state_dict(1), path)
    model = im.build("paper").eval()
    # The backbone's own output: a paper-size random init (a minute on one core) adds nothing here.
    clip, _ = im.synthetic_inputs(model.preset, batch=1, seed=9)
    with torch.no_grad():
        before = model.backbone(clip)
    im.load_i3d_backbone(model, str(path))
    loaded = torch.load(path, weights_only=True)
    state = model.backbone.state_dict()
    taken = [key for key in loaded if key in state]
    assert len(taken) == len(state) - sum(key.endswith("num_batches_tracked") for key in state)
    assert all(torch.equal(state[key], loaded[key]) for key in taken)
    with torch.no_grad():
        after = model.backbone(clip)
    assert float((after - before).abs().max()) > 1e-3


def test_strict_loading_names_the_bad_keys(tmp_path) -> None:
    state = i3d_port_state_dict(2)
    del state["Mixed_4c.b2a.conv3d.weight"]
    state["Mixed_9z.b0.conv3d.weight"] = torch.zeros(1)
    state["Mixed_3c.b0.conv3d.weight"] = torch.zeros((1, 1, 1, 1, 1))
    path = tmp_path / "bad.pt"
    torch.save(state, path)
    model = im.build("paper")
    with pytest.raises(im.CheckpointError) as caught:
        im.load_i3d_backbone(model, str(path))
    message = str(caught.value)
    assert "missing keys: Mixed_4c.b2a.conv3d.weight" in message
    assert "unexpected keys: Mixed_9z.b0.conv3d.weight" in message
    assert "Mixed_3c.b0.conv3d.weight (checkpoint (1, 1, 1, 1, 1), model (128, 256, 1, 1, 1))" in message


def test_full_checkpoint_round_trip_and_strictness(tmp_path, tiny: im.ImportanceModel) -> None:
    path = tmp_path / "full.pt"
    torch.save(tiny.state_dict(), path)
    other = im.build("tiny")
    im.load_checkpoint(other, str(path))
    clip, boxes = im.synthetic_inputs(tiny.preset, batch=1, seed=4)
    with torch.no_grad():
        assert torch.equal(tiny(clip, boxes), other(clip, boxes))
    state = tiny.state_dict()
    state.pop("mlp.0.weight")
    torch.save(state, path)
    with pytest.raises(im.CheckpointError, match="missing keys: mlp.0.weight"):
        im.load_checkpoint(im.build("tiny"), str(path))


def graph_model(graph: str, mask_padding: bool = False, residual: bool = False) -> im.ImportanceModel:
    model = im.build("tiny", im.Ablation(graph=graph, mask_padding=mask_padding, residual=residual))
    im.random_init(model, 4)
    return model


def padded_boxes(real: int, seed: int = 8) -> torch.Tensor:
    """[1, 40, 4] random boxes in the first `real` slots, the hood box after them (as the CLI packs)."""
    _, boxes = im.synthetic_inputs(im.PRESETS["tiny"], batch=1, seed=seed)
    boxes[:, real:] = torch.tensor(im.HOOD_BOX)
    return boxes


def attention_rows_spread(model: im.ImportanceModel, boxes: torch.Tensor) -> float:
    """max over j of (max_i - min_i) of (E - I)_ij: 0 when every row is the same."""
    nodes = torch.rand((1, 40, model.channels), generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        rows = model.graph(nodes, boxes)[0] - torch.eye(40)
    return float((rows.max(dim=0).values - rows.min(dim=0).values).max())


@pytest.mark.parametrize("graph", ["pairwise", "geometric"])
def test_pairwise_graphs_give_each_node_its_own_attention_row(graph: str) -> None:
    assert attention_rows_spread(graph_model(graph), padded_boxes(40)) > 1e-3


def test_the_paper_graph_gives_every_node_the_same_attention_row() -> None:
    # The same measurement as above: on the paper's graph it is 0 (IS_ij = a(v_i) + b(v_j)).
    assert attention_rows_spread(graph_model("paper"), padded_boxes(40)) < 1e-6


@pytest.mark.parametrize("graph", im.GRAPHS)
def test_masked_padding_slots_get_no_attention(graph: str) -> None:
    boxes = padded_boxes(6)
    nodes = torch.rand((1, 40, 128), generator=torch.Generator().manual_seed(5))
    masked = graph_model(graph, mask_padding=True)
    unmasked = graph_model(graph, mask_padding=False)
    with torch.no_grad():
        on = masked.graph.attention(nodes, boxes)[0]
        off = unmasked.graph.attention(nodes, boxes)[0]
    assert float(on[:, 6:].abs().max()) < 1e-12
    assert torch.allclose(on.sum(dim=1), torch.ones(40), atol=1e-5)
    assert float(off[:6, 6:].sum(dim=1).min()) > 0.1  # without the switch the padding takes attention


def test_a_clip_with_only_padding_has_finite_scores_under_the_mask() -> None:
    clip, _ = im.synthetic_inputs(im.PRESETS["tiny"], batch=1, seed=9)
    with torch.no_grad():
        scores = graph_model("geometric", mask_padding=True)(clip, padded_boxes(0))
    assert bool(torch.isfinite(scores).all())


def test_padding_mask_finds_exactly_the_hood_slots() -> None:
    boxes = padded_boxes(3)
    boxes[0, 1] = torch.tensor([0.07, 0.91, 0.97, 0.99])  # a detection next to the hood box is real
    assert im.padding_mask(boxes)[0].tolist() == [False] * 3 + [True] * 37


def test_pair_geometry_hand_computed() -> None:
    # i: a box at the left; j: a wider box below it, overlapping half of i horizontally.
    boxes = torch.tensor([[[0.1, 0.2, 0.3, 0.4], [0.2, 0.5, 0.6, 0.9]]])
    g = im.pair_geometry(boxes)[0, 0, 1].tolist()
    expected = [0.4 - 0.2, 0.7 - 0.3, 0.9 - 0.4, math.log(0.4 / 0.2), math.log(0.4 / 0.2), 0.1 / 0.2,
                0.2, 0.4, 0.4, 0.9]  # fmt: skip
    assert g == pytest.approx(expected, abs=1e-6)
    assert im.pair_geometry(boxes)[0, 1, 1, :6].tolist() == pytest.approx([0, 0, 0, 0, 0, 1], abs=1e-6)


def test_pair_geometry_of_distant_and_degenerate_boxes() -> None:
    """Boxes far apart overlap by -1 (the clamp), not by minus their distance in narrow widths; a box
    with no width or height (a detector's degenerate box) counts as 1e-3 of the frame, so its log
    size ratios stay finite."""
    boxes = torch.tensor([[[0.0, 0.5, 0.1, 0.6], [0.8, 0.5, 0.9, 0.6], [0.5, 0.5, 0.5, 0.5]]])
    g = im.pair_geometry(boxes)[0]
    assert float(g[0, 1, 5]) == -1.0
    assert float(g[2, 0, 3]) == pytest.approx(math.log(0.1 / 1e-3), abs=1e-4)
    assert float(g[2, 0, 4]) == pytest.approx(math.log(0.1 / 1e-3), abs=1e-4)


@pytest.mark.parametrize("residual", [False, True])
def test_graph_conv_residual_form(residual: bool) -> None:
    layer = im.GraphConv(4, residual=residual)
    with torch.no_grad():
        layer.weight.weight.copy_(-torch.eye(4))  # ReLU(-x) = 0 for x >= 0: the update vanishes
    nodes = torch.rand((1, 3, 4))
    out = layer(torch.eye(3).unsqueeze(0), nodes)
    assert torch.equal(out, nodes if residual else torch.zeros_like(nodes))
    # With W = I the update is E V itself (V >= 0), added to V or in its place.
    with torch.no_grad():
        layer.weight.weight.copy_(torch.eye(4))
    edges = torch.softmax(torch.rand((1, 3, 3)), dim=2)
    update = edges @ nodes
    torch.testing.assert_close(layer(edges, nodes), nodes + update if residual else update)


def test_graph_layers_default_to_the_papers_form() -> None:
    """E = softmax(IS) + I over every slot, and V' = ReLU(E V W) from the messages alone."""
    graph, conv = im.InteractionGraph(4), im.GraphConv(4)
    assert (graph.kind, graph.self_term, graph.mask_padding) == ("paper", True, False)
    assert (conv.weight.in_features, conv.residual) == (4, False)


@pytest.mark.parametrize("graph", im.GRAPHS)
def test_interaction_scores_hand_computed(graph: str) -> None:
    """Each IS_ij from the formulas of InteractionGraph's docstring, one pair at a time:
    paper phi(Gamma v_i || Gamma' v_j); pairwise phi^T tanh(Gamma v_i + Gamma' v_j) + c;
    geometric the same with G g_ij (no bias of its own) inside the tanh."""
    torch.manual_seed(3)
    layer = im.InteractionGraph(4, graph=graph)
    nodes = torch.rand((1, 3, 4))
    boxes = torch.tensor([[[0.1, 0.2, 0.3, 0.5], [0.4, 0.3, 0.9, 0.8], [0.2, 0.6, 0.5, 0.9]]])
    with torch.no_grad():
        got = layer.interaction_scores(nodes, boxes)[0]
        geometry = im.pair_geometry(boxes)[0]
        for i in range(3):
            for j in range(3):
                v_i, v_j = layer.gamma(nodes[0, i]), layer.gamma_prime(nodes[0, j])
                if graph == "paper":
                    expected = layer.phi(torch.cat([v_i, v_j]))
                else:
                    hidden = v_i + v_j
                    if graph == "geometric":
                        hidden = hidden + layer.geometry.weight @ geometry[i, j]
                    expected = layer.phi(torch.tanh(hidden))
                assert float(got[i, j]) == pytest.approx(float(expected[0]), abs=1e-6), (i, j)


def test_variant_flags_round_trip() -> None:
    parser = argparse.ArgumentParser()
    im.add_variant_arguments(parser)
    for ablation in (im.Ablation(), im.Ablation(interaction_graph=False), im.Ablation(self_term=False),
                     im.Ablation(graph="geometric", mask_padding=True, residual=True),
                     im.Ablation(interaction_graph=False, box_position=True),
                     im.Ablation(box_position=True, frame_roi=True)):  # fmt: skip
        assert im.ablation_from_args(parser.parse_args(im.variant_flags(ablation))) == ablation
    with pytest.raises(ValueError, match="unknown graph"):
        im.Ablation(graph="dense")


def test_box_position_hand_computed() -> None:
    boxes = torch.tensor([[[0.1, 0.2, 0.3, 0.6]]])
    expected = [0.1, 0.2, 0.3, 0.6, 0.2, 0.4, math.log(0.2), math.log(0.4)]
    assert im.box_position(boxes)[0, 0].tolist() == pytest.approx(expected, abs=1e-6)
    degenerate = torch.tensor([[[0.5, 0.5, 0.5, 0.5]]])
    assert im.box_position(degenerate)[0, 0, 6:].tolist() == pytest.approx([math.log(1e-3)] * 2, abs=1e-4)


@pytest.mark.parametrize("box_position", [False, True])
def test_box_position_tells_boxes_apart_on_a_uniform_feature_map(box_position: bool) -> None:
    # A uniform Mixed_5c map gives every box the same RoI features: only --box-position can tell
    # a box low in the frame (near) from one at the horizon (far).
    model = im.build("tiny", im.Ablation(interaction_graph=False, box_position=box_position))
    im.random_init(model, 4)
    encoded = im.Encoded(torch.ones((1, model.channels, 2, 2, 3)), torch.zeros((1, 3, 64, 96)))
    boxes = torch.tensor([[[0.4, 0.6, 0.6, 0.9], [0.45, 0.45, 0.5, 0.5]]])
    with torch.no_grad():
        logits = model.logits(encoded, boxes)[0]
    assert (abs(float(logits[0] - logits[1])) > 1e-3) == box_position


@pytest.mark.parametrize("frame_roi", [False, True])
def test_frame_roi_sees_the_colour_of_a_small_box(frame_roi: bool) -> None:
    # Two equal boxes over a red and a green patch of the last frame, with the same Mixed_5c
    # features: only --frame-roi tells them apart.
    model = im.build("tiny", im.Ablation(interaction_graph=False, frame_roi=frame_roi))
    im.random_init(model, 4)
    frame = torch.zeros((1, 3, 64, 96))
    frame[0, 0, 10:14, 20:22] = 1.0  # red
    frame[0, 1, 10:14, 60:62] = 1.0  # green
    encoded = im.Encoded(torch.ones((1, model.channels, 2, 2, 3)), frame)
    boxes = torch.tensor([[[20 / 96, 10 / 64, 22 / 96, 14 / 64], [60 / 96, 10 / 64, 62 / 96, 14 / 64]]])
    with torch.no_grad():
        logits = model.logits(encoded, boxes)[0]
    assert (abs(float(logits[0] - logits[1])) > 1e-3) == frame_roi


def test_encode_keeps_the_last_frame() -> None:
    model = im.build("tiny")
    clip, _ = im.synthetic_inputs(model.preset, batch=1, seed=3)
    with torch.no_grad():
        encoded = model.encode(clip)
    assert torch.equal(encoded.frame, clip[:, :, -1])


def test_the_paper_preset_is_the_papers_input() -> None:
    """experiment.tex: "RGB clips with dimension 16 x 200 x 320 x 3", "40 box nodes per sample",
    and the full Inception-V1 width (Mixed_5c has 1024 channels)."""
    paper = im.PRESETS["paper"]
    assert (paper.frames, paper.height, paper.width, paper.proposals) == (16, 200, 320, 40)
    assert (paper.width_mult, paper.channels) == (1.0, 1024)


def test_the_small_preset_is_the_tiny_one_at_twice_the_side() -> None:
    """Its reason to exist: Mixed_5c of 4x6 instead of 2x3, at the tiny width and the same contract."""
    tiny, small = im.PRESETS["tiny"], im.PRESETS["small"]
    assert (small.height, small.width) == (2 * tiny.height, 2 * tiny.width)
    assert (small.frames, small.proposals, small.width_mult) == (tiny.frames, tiny.proposals, tiny.width_mult)
    with torch.no_grad():
        features = im.build("small").backbone(torch.zeros((1, 3, small.frames, small.height, small.width)))
    assert tuple(features.shape[-2:]) == (4, 6)


def test_presets_and_ablations_are_immutable_values() -> None:
    """PRESETS is one module-level table and ablations are recorded in the exported metadata: a
    caller that changed one in place would change every later build and export."""
    for value, field in ((im.PRESETS["tiny"], "height"), (im.Ablation(), "graph")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(value, field, 1)
    assert hash(im.Ablation()) == hash(im.Ablation())


def test_the_default_random_init_is_the_newest_version() -> None:
    """export.py writes RANDOM_INIT_VERSION; a version without its code path would be refused."""
    assert im.RANDOM_INIT_VERSION == max(im.RANDOM_INIT_VERSIONS) == 2


def test_random_init_version_2_calibrates_on_smooth_and_noise_clips() -> None:
    """As _center_head_on_boxes documents it: the 16 smooth clips of version 1 and 8 uniform-noise
    clips, the head blind to the top 2 directions of the clips' mean nodes, and logits with mean 0
    and standard deviation 1.0 over that batch. The batch is rebuilt here from that description."""
    model, seed = im.build("tiny"), 5
    im.random_init(model, seed, 2)
    preset = model.preset
    smooth, smooth_boxes = im.synthetic_inputs(preset, batch=16, seed=seed + 1)
    noise_size = (8, 3, preset.frames, preset.height, preset.width)
    noise = torch.rand(noise_size, generator=torch.Generator().manual_seed(seed + 2))
    _, noise_boxes = im.synthetic_inputs(preset, batch=8, seed=seed + 3)
    head_input = im._head_input(model, torch.cat([smooth, noise * 2 - 1]), torch.cat([smooth_boxes, noise_boxes]))
    with torch.no_grad():
        logits = model.mlp(head_input)
    assert abs(float(logits.mean())) < 1e-4
    assert abs(float(logits.std()) - 1.0) < 1e-4
    directions, _, _ = torch.linalg.svd(head_input[..., : model.channels].mean(dim=1).T, full_matrices=False)
    node_weight = model.mlp[0].weight[:, : model.channels].detach()
    assert float((node_weight @ directions[:, :2]).abs().max()) < 1e-5
    assert float((node_weight @ directions[:, 2:3]).abs().max()) > 1e-3


def test_the_hood_match_tolerance_only_absorbs_float32_rounding() -> None:
    """Padding slots are the metadata's box in float32 (a few 1e-8 from the decimals); a box 1.5e-6
    away in one coordinate is a real detection, however close."""
    hood = torch.tensor(im.HOOD_BOX)
    boxes = hood.repeat(1, 3, 1)
    boxes[0, 1, 0] += 5e-7
    boxes[0, 2, 0] += 1.5e-6
    assert im.padding_mask(boxes)[0].tolist() == [True, True, False]


@pytest.mark.parametrize("bundled", ["importance.onnx", "importance-full.onnx"])
def test_the_bundled_models_have_the_architecture_their_metadata_names(bundled: str) -> None:
    """The demo models were exported from trained checkpoints; the model that their metadata's preset
    and ablation build now must have the same weights, shape for shape, or those checkpoints (and
    the trainings that made them) would no longer load. Covers the variant-only sizes that no
    other test fixes: the geometric graph's pair features, --box-position, --frame-roi's grid."""
    committed = onnx.load(REPO / "fixtures" / "models" / "synth" / bundled)
    metadata = json.loads({p.key: p.value for p in committed.metadata_props}["importance-cli"])
    ablation = im.Ablation(**metadata["ablation"])
    model = im.build(metadata["preset"], ablation).eval()
    inputs = im.synthetic_inputs(model.preset, batch=1, seed=0)
    fresh = onnx.load_from_string(onnx_export._onnx_bytes(model, inputs, input_names=["clip", "boxes"]))

    def weight_shapes(graph: onnx.ModelProto) -> list[tuple[int, ...]]:
        return sorted(tuple(t.dims) for t in graph.graph.initializer if len(t.dims) >= 2)

    assert weight_shapes(fresh) == weight_shapes(committed)


@pytest.mark.parametrize(("box_position", "frame_roi"), [(True, False), (False, True), (True, True)])
def test_nodes_add_the_variants_cues_to_the_roi_features(box_position: bool, frame_roi: bool) -> None:
    """V = RoI features + P p_i (--box-position) + F roi(frame) (--frame-roi): the last input frame's
    pixels under each box, RoIAligned 7x7 with 2x2 samples a bin and half-pixel alignment."""
    torch.manual_seed(4)
    ablation = im.Ablation(interaction_graph=False, box_position=box_position, frame_roi=frame_roi)
    model = im.build("tiny", ablation).eval()
    clip, boxes = im.synthetic_inputs(model.preset, batch=1, seed=21)
    with torch.no_grad():
        encoded = model.encode(clip)
        expected = model.node_features(encoded.features, boxes)
        if box_position:
            expected = expected + model.position(im.box_position(boxes))
        if frame_roi:
            height, width = model.preset.height, model.preset.width
            pixel_boxes = boxes[0] * torch.tensor([width, height, width, height])
            pixels = torchvision.ops.roi_align(clip[:, :, -1], [pixel_boxes], 7, sampling_ratio=2, aligned=True)
            expected = expected + model.frame_roi(pixels.flatten(1)).unsqueeze(0)
        torch.testing.assert_close(model.nodes(encoded, boxes), expected)


def test_random_init_defaults_to_version_1() -> None:
    """random_init's own default stays version 1, which the fixture models and trainings started with
    --init-seed were made with (export.py asks for RANDOM_INIT_VERSION explicitly)."""
    default, first = im.build("tiny"), im.build("tiny")
    im.random_init(default, 6)
    im.random_init(first, 6, 1)
    assert all(
        torch.equal(a, b) for a, b in zip(default.state_dict().values(), first.state_dict().values(), strict=True)
    )


def test_only_a_mapping_of_tensors_is_a_checkpoint(tmp_path) -> None:
    for name, content in (("list.pt", [torch.zeros(1)]), ("numbers.pt", {"temporal.bias": 3})):
        torch.save(content, tmp_path / name)
        with pytest.raises(im.CheckpointError, match="not a state_dict of tensors"):
            im.load_checkpoint(im.build("tiny"), str(tmp_path / name))


class _Planted:
    """A pickle that, once unpickled, creates its marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return Path.touch, (self.marker,)


def test_a_checkpoint_never_runs_pickled_code(tmp_path) -> None:
    """Checkpoints come from elsewhere: torch.load(weights_only=True) unpickles tensors only."""
    marker = tmp_path / "ran"
    torch.save({"temporal.bias": _Planted(marker)}, tmp_path / "planted.pt")
    with pytest.raises(im.CheckpointError, match="planted.pt: not a state_dict of tensors"):
        im.load_checkpoint(im.build("tiny"), str(tmp_path / "planted.pt"))
    assert not marker.exists()


def test_a_file_that_is_no_checkpoint_is_told_apart(tmp_path) -> None:
    """One line naming the file and what is wrong with it, for export.py and train.py to print."""
    torch.save({"temporal.bias": torch.zeros(3)}, tmp_path / "good.pt")
    whole = (tmp_path / "good.pt").read_bytes()
    cases = {"empty.pt": (b"", "empty or cut off"), "cut.pt": (whole[: len(whole) // 2], "not a complete PyTorch file"),
             "text.pt": (b"clip,box\n", "not a state_dict of tensors")}  # fmt: skip
    for name, (content, reason) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(im.CheckpointError, match=f"{name}: {reason}"):
            im.load_checkpoint(im.build("tiny"), str(tmp_path / name))


def test_synthetic_inputs_are_valid_model_inputs() -> None:
    """What calibration and export verification feed the model: clips in [-1, 1] (the CLI's range),
    boxes normalised, ordered, at least 0.05 wide and high and inside the frame."""
    clip, boxes = im.synthetic_inputs(im.PRESETS["tiny"], batch=8, seed=12)
    assert float(clip.min()) >= -1.0 and float(clip.max()) <= 1.0
    assert float(clip.min()) == -1.0 and float(clip.max()) == 1.0  # brightness reaches both ends
    x1, y1, x2, y2 = boxes.unbind(dim=2)
    assert bool(((x1 >= 0) & (y1 >= 0) & (x2 <= 1) & (y2 <= 1)).all())
    assert bool(((x2 - x1 >= 0.05 - 1e-6) | (x2 == 1)).all()) and bool(((y2 - y1 >= 0.05 - 1e-6) | (y2 == 1)).all())
