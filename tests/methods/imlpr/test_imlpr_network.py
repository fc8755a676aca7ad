"""The ImLPR network: parameter count, adapter wiring against explicit block indices, output shapes, and which
parameters each freezing mode trains."""

from __future__ import annotations

import pytest
import torch

from imlpr_helpers import TINY_IMAGE, seeded_net, tiny_config
from lprbench.errors import UsageError
from lprbench.methods.imlpr import ImLPRConfig, count_parameters
from lprbench.methods.imlpr.weights import uninitialised_network

P = "encoder.encoder.model."


def test_released_parameter_count():
    net = uninitialised_network(ImLPRConfig())
    assert count_parameters(net) == 25_698_369
    # the same total from the layer sizes: DINOv2 ViT-S/14 (+ mask token), 4 adapters, SALAD
    c, mlp, n = 384, 1536, 37 * 37 + 1
    block = 2 * 2 * c + (c * 3 * c + 3 * c) + (c * c + c) + 2 * c + (c * mlp + mlp) + (mlp * c + c)
    backbone = c + n * c + c + (3 * 14 * 14 * c + c) + 12 * block + 2 * c
    adapter = 3 * (c * 128 + 128) + (128 * 128 * 9 + 128) + (128 * 128 * 25 + 128)
    salad = 3 * (c * 512 + 512) + (512 * 256 + 256) + (512 * 128 + 128) + (512 * 64 + 64) + 1
    assert count_parameters(net.backbone) == backbone == 22_056_576
    assert count_parameters(net.adapted.multi_conv_adapters) == 4 * adapter
    assert count_parameters(net.pooling) == salad
    assert backbone + 4 * adapter + salad == 25_698_369


@pytest.mark.parametrize("backbone, dim, depth", [("vitb14", 768, 12), ("vitl14", 1024, 24)])
def test_larger_backbones_build(backbone, dim, depth):
    net = uninitialised_network(ImLPRConfig(backbone=backbone))
    assert net.backbone.embed_dim == dim and net.backbone.depth == depth
    assert len(net.adapted.multi_conv_adapters) == depth // 3
    assert net.pooling.token_features[0].in_features == dim


# -- wiring ------------------------------------------------------------------------------------------------

def _block_outputs(net, images):
    tokens = net.backbone.prepare_tokens(images)
    outputs = []
    for block in net.backbone.blocks:
        tokens = block(tokens)
        outputs.append(tokens)
    return outputs


def _finish(net, outputs, y, grid):
    x = net.backbone.norm(torch.cat([outputs[-1][:, :1], y], dim=1))
    return x[:, 1:].reshape(x.shape[0], *grid, -1).permute(0, 3, 1, 2), x[:, 0]


def _formula(net, outputs, sources, grid):
    """y_1 = A_1(p_a + p_b) + p_a, then y_i = A_i(y + p_s) + y, with explicit 1-based source blocks."""
    p = [o[:, 1:] for o in outputs]
    adapters = net.adapted.multi_conv_adapters
    y = adapters[0](p[sources[0] - 1] + p[sources[1] - 1], grid) + p[sources[0] - 1]
    for adapter, s in zip(list(adapters)[1:], sources[2:]):
        y = adapter(y + p[s - 1], grid) + y
    return y


@torch.no_grad()
def test_k3_equals_released_wiring(make_vits):
    net = make_vits().eval()
    images = torch.rand(2, 3, 28, 42)
    outputs = _block_outputs(net, images)
    # the released code, index for index: output[0] + output[2], then output[3 * (i + 1) - 1]
    output = [o[:, 1:] for o in outputs]
    adapters = net.adapted.multi_conv_adapters
    y = adapters[0](output[0] + output[2], (2, 3)) + output[0]
    for i in range(1, len(adapters)):
        y = adapters[i](y + output[3 * (i + 1) - 1], (2, 3)) + y
    features, token = net.adapted(images)
    expected_features, expected_token = _finish(net, outputs, y, (2, 3))
    torch.testing.assert_close(features, expected_features)
    torch.testing.assert_close(token, expected_token)
    assert features.shape == (2, 384, 2, 3)


@pytest.mark.parametrize("every, sources", [(4, [1, 4, 8, 12]), (6, [1, 6, 12]), (12, [1, 12])])
@torch.no_grad()
def test_other_k_follow_the_formula(make_vits, every, sources):
    # the released code would skip block 12 for k = 4 and 6; the formula reaches it
    net = make_vits(adapter_every=every).eval()
    images = torch.rand(1, 3, 28, 42)
    outputs = _block_outputs(net, images)
    expected = _finish(net, outputs, _formula(net, outputs, sources, (2, 3)), (2, 3))
    for ours, theirs in zip(net.adapted(images), expected):
        torch.testing.assert_close(ours, theirs)


@torch.no_grad()
def test_k2_on_tiny_backbone():
    net = seeded_net(tiny_config(adapter_every=2)).eval()
    images = torch.rand(1, 3, *TINY_IMAGE)
    outputs = _block_outputs(net, images)
    expected = _finish(net, outputs, _formula(net, outputs, [1, 2, 4, 6], (2, 10)), (2, 10))
    for ours, theirs in zip(net.adapted(images), expected):
        torch.testing.assert_close(ours, theirs)


@torch.no_grad()
def test_without_adapters_the_last_block_is_used():
    net = seeded_net(tiny_config(adapter_every=0)).eval()
    assert len(net.adapted.multi_conv_adapters) == 0
    images = torch.rand(1, 3, *TINY_IMAGE)
    outputs = _block_outputs(net, images)
    expected = _finish(net, outputs, outputs[-1][:, 1:], (2, 10))
    for ours, theirs in zip(net.adapted(images), expected):
        torch.testing.assert_close(ours, theirs)


def test_tiny_forward_shapes_and_unit_norm():
    net = seeded_net(tiny_config()).eval()
    local, descriptor = net(torch.rand(3, 3, *TINY_IMAGE))
    assert local.shape == (3, 48, 2, 10)
    assert descriptor.shape == (3, 32 + 8 * 16)
    torch.testing.assert_close(descriptor.norm(dim=1), torch.ones(3))


@pytest.mark.slow
@torch.no_grad()
def test_released_input_size(make_vits):
    net = make_vits().eval()
    local, descriptor = net(torch.rand(2, 3, 126, 1078))
    assert local.shape == (2, 384, 9, 77)
    assert descriptor.shape == (2, 8448) and descriptor.dtype == torch.float32
    torch.testing.assert_close(descriptor.norm(dim=1), torch.ones(2))


@pytest.mark.parametrize("settings", [dict(freezing="thawed"), dict(adapter_layout="rows"),
                                      dict(trained_blocks=13), dict(adapter_every=-1), dict(backbone="vitg14"),
                                      dict(num_clusters=0)])
def test_invalid_settings(settings):
    with pytest.raises(UsageError):
        ImLPRConfig(**settings)


# -- freezing ----------------------------------------------------------------------------------------------

SMALL_SALAD = {"num_clusters": 8, "cluster_dim": 16, "token_dim": 32}
EMBEDDINGS = {P + "patch_embed.proj.weight", P + "patch_embed.proj.bias", P + "pos_embed", P + "cls_token"}


def _block(i: int) -> str:
    return f"{P}blocks.{i}."


def _gradient_names(net) -> set[str]:
    """Parameters that get a non-zero gradient from a loss on both outputs (descriptor and local features)."""
    net.train()
    images = torch.rand(2, 3, 28, 70, generator=torch.Generator().manual_seed(0))  # 10 patches > 8 clusters
    local, descriptor = net(images)
    g = torch.Generator().manual_seed(1)
    loss = (descriptor * torch.randn(descriptor.shape, generator=g)).sum() + \
        (local * torch.randn(local.shape, generator=g)).sum()
    loss.backward()
    return {n for n, p in net.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


def _names(net, without: set[str] = frozenset(), only: set[str] | None = None) -> set[str]:
    names = set(dict(net.named_parameters()))
    keep = {n for n in names if only is None or any(n == o or n.startswith(o) for o in only)}
    return {n for n in keep if not any(n == w or n.startswith(w) for w in without)}


# the released code's measured effect (n = 2: all but block 10, 1-based, and mask_token), and what its slicing
# implies for the other n: blocks[:-0] is empty, so n = 0 detaches right after the embeddings
RELEASED_WITHOUT_GRADIENT = {
    0: EMBEDDINGS | {P + "mask_token"},
    2: {_block(9), P + "mask_token"},
    10: {_block(1), P + "mask_token"},
}


@pytest.mark.parametrize("n", [0, 2, 10])
def test_released_freezing_gradients(make_vits, n):
    net = make_vits(trained_blocks=n, freezing="released", **SMALL_SALAD)
    assert all(p.requires_grad for p in net.parameters())  # the released code optimises every parameter
    assert _gradient_names(net) == _names(net, without=RELEASED_WITHOUT_GRADIENT[n])


@pytest.mark.parametrize("n", [0, 2])
def test_frozen_freezing_gradients(make_vits, n):
    net = make_vits(trained_blocks=n, freezing="frozen", **SMALL_SALAD)
    trained = {P + "norm.", "encoder.encoder.multi_conv_adapters.", "pooling."} | \
        {_block(i) for i in range(12 - n, 12)}
    expected = _names(net, only=trained)
    assert {name for name, p in net.named_parameters() if p.requires_grad} == expected
    assert _gradient_names(net) == expected
