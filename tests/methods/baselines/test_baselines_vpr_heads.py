"""SALAD and BoQ heads on ImLPR's DINOv2 module: shapes, what trains, dropout placement, dimensions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lprbench.methods.vpr_heads import BoQ, BoQConfig, BoQHead, SALADConfig, SALADHead

TINY_SALAD = dict(backbone="tiny", num_clusters=8, cluster_dim=16, token_dim=16, trainable_blocks=2)
TINY_BOQ = dict(backbone="tiny", proj_channels=32, num_queries=8, row_dim=4, trainable_blocks=2)


@pytest.fixture(scope="module")
def salad():
    return SALADHead(SALADConfig(**TINY_SALAD))


@pytest.fixture(scope="module")
def boq():
    return BoQHead(BoQConfig(**TINY_BOQ))


def images(batch: int = 2, seed: int = 0) -> torch.Tensor:
    return torch.rand(batch, 3, 126, 1078, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("name", ["salad", "boq"])
def test_shape_and_unit_norm_on_the_padded_range_image(name, salad, boq):
    method = {"salad": salad, "boq": boq}[name]
    with torch.no_grad():
        d = method.network(images())
    assert d.shape == (2, method.descriptor_dim) and method.descriptor_dim == {"salad": 16 + 8 * 16, "boq": 32 * 4}[name]
    assert torch.allclose(d.norm(dim=1), torch.ones(2), atol=1e-5)


@pytest.mark.parametrize("name", ["salad", "boq"])
def test_only_the_last_blocks_and_the_head_receive_gradients(name, salad, boq):
    method = {"salad": salad, "boq": boq}[name]
    net = method.network.train()
    try:
        net(images(2, 1)).sum().backward()
        vit = net.backbone.vit
        split = vit.depth - 2
        for p in [vit.patch_embed.proj.weight, vit.pos_embed, vit.cls_token, *vit.blocks[split - 1].parameters()]:
            assert not p.requires_grad and p.grad is None
        assert all(p.grad is not None for p in vit.blocks[split].parameters())
        assert all(p.grad is not None for p in net.aggregator.parameters())
        # SALAD applies and trains DINOv2's final norm; BoQ does not use it
        assert (vit.norm.weight.grad is not None) == (name == "salad")
    finally:
        net.zero_grad(set_to_none=True)
        net.eval()


def test_salad_dropout_sits_between_the_first_conv_and_relu(salad):
    keys = set(salad.network.state_dict())
    assert {"aggregator.cluster_features.0.weight", "aggregator.cluster_features.3.weight",
            "aggregator.score.3.weight", "aggregator.token_features.2.weight", "aggregator.dust_bin"} <= keys
    assert isinstance(salad.network.aggregator.score[1], torch.nn.Dropout)
    assert salad.network.aggregator.score[1].p == 0.3
    net = salad.network
    x = images(1, 2)
    with torch.no_grad():
        assert torch.equal(net.eval()(x), net(x))  # eval: no dropout
        torch.manual_seed(0)
        trained = net.train()(x)
        net.eval()
    assert not torch.allclose(trained, net(x).detach())


def test_published_defaults():
    salad, boq = SALADConfig(), BoQConfig()
    assert (salad.backbone, salad.trainable_blocks, salad.dropout) == ("vitb14", 4, 0.3)
    assert salad.token_dim + salad.num_clusters * salad.cluster_dim == 8448
    assert (boq.backbone, boq.trainable_blocks) == ("vitb14", 2)
    assert boq.proj_channels * boq.row_dim == 12288
    head = BoQ(768, boq.proj_channels, boq.num_queries, boq.num_layers, boq.row_dim)
    assert head.boqs[0].encoder.self_attn.num_heads == 6
    with torch.no_grad():
        assert head(torch.randn(1, 768, 9, 77)).shape == (1, 12288)


def test_boq_releases_names(boq):
    keys = set(boq.network.state_dict())
    assert {"backbone.dino.pos_embed", "aggregator.proj_c.weight", "aggregator.norm_input.weight",
            "aggregator.boqs.1.queries", "aggregator.boqs.0.encoder.self_attn.in_proj_weight",
            "aggregator.boqs.0.cross_attn.in_proj_weight", "aggregator.fc.weight"} <= keys


def test_sample_pads_and_augments_like_imlpr(salad):
    view = np.random.default_rng(0).uniform(0, 255, (126, 1022, 3)).astype(np.float32)
    plain = salad.sample(view)
    assert plain.shape == (126, 1078, 3)
    assert np.array_equal(plain[:, :28], view[:, -28:]) and np.array_equal(plain[:, 28:-28], view)
    augmented = salad.sample(view, np.random.default_rng(3))
    assert augmented.shape == (126, 1078, 3) and not np.array_equal(augmented, plain)
    assert np.array_equal(augmented, salad.sample(view, np.random.default_rng(3)))
    batch = salad.collate([plain, augmented])
    assert batch.shape == (2, 3, 126, 1078) and float(batch.max()) <= 1.0
