"""The importance model as the paper defines it (model.tex), and checkpoint loading."""

from __future__ import annotations

import pytest
import torch

import importance_model as im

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


def test_i3d_port_checkpoint_loads_and_changes_the_output(tmp_path) -> None:
    path = tmp_path / "rgb_imagenet.pt"
    torch.save(i3d_port_state_dict(1), path)
    model = im.build("paper")
    im.random_init(model, 0)
    clip, boxes = im.synthetic_inputs(model.preset, batch=1, seed=9)
    with torch.no_grad():
        before = model(clip, boxes)
    im.load_i3d_backbone(model, str(path))
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(model.backbone.Mixed_4d.b1b.conv3d.weight, loaded["Mixed_4d.b1b.conv3d.weight"])
    with torch.no_grad():
        after = model(clip, boxes)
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
