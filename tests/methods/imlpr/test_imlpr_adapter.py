"""MultiConv adapter: both token layouts against explicit index arithmetic, branch widths."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from lprbench.errors import UsageError
from lprbench.methods.imlpr.adapter import MultiConvAdapter, branch_widths


def _convolve(adapter: MultiConvAdapter, x: torch.Tensor) -> torch.Tensor:
    """The adapter's arithmetic on an already laid-out map, with functional convolutions."""
    def conv(layer, inp, pad):
        return F.conv2d(inp, layer.weight, layer.bias, padding=pad)

    r = torch.relu(x)
    return torch.cat([
        conv(adapter.conv1x1, r, 0),
        conv(adapter.conv3x3, conv(adapter.conv1x1_for_3, r, 0), 1),
        conv(adapter.conv5x5, conv(adapter.conv1x1_for_5, r, 0), 2),
    ], dim=1) + r


@pytest.fixture
def tokens() -> torch.Tensor:
    return torch.randn(2, 3 * 7, 12, generator=torch.Generator().manual_seed(1))  # B=2, 3 x 7 grid, C=12


def test_released_layout_reinterprets_contiguous_memory(tokens):
    torch.manual_seed(0)
    adapter = MultiConvAdapter(12, "released")
    # numpy's reshape of a C-ordered array is exactly a reinterpretation of its memory
    as_map = torch.from_numpy(tokens.numpy().reshape(2, 12, 3, 7).copy())
    expected = torch.from_numpy(_convolve(adapter, as_map).detach().numpy().reshape(2, 21, 12).copy())
    torch.testing.assert_close(adapter(tokens, (3, 7)), expected)
    # a non-contiguous view (the patch rows of a token tensor) is laid out by its values, not its storage
    with_cls = torch.cat([torch.zeros(2, 1, 12), tokens], dim=1)
    torch.testing.assert_close(adapter(with_cls[:, 1:], (3, 7)), expected)


def test_spatial_layout_is_a_clean_permutation(tokens):
    torch.manual_seed(0)
    adapter = MultiConvAdapter(12, "spatial")
    as_map = torch.empty(2, 12, 3, 7)
    for r in range(3):
        for q in range(7):
            as_map[:, :, r, q] = tokens[:, r * 7 + q, :]
    y = _convolve(adapter, as_map).detach()
    expected = torch.empty_like(tokens)
    for r in range(3):
        for q in range(7):
            expected[:, r * 7 + q, :] = y[:, :, r, q]
    torch.testing.assert_close(adapter(tokens, (3, 7)), expected)


def test_layouts_are_different_models(tokens):
    torch.manual_seed(0)
    released = MultiConvAdapter(12, "released")
    spatial = MultiConvAdapter(12, "spatial")
    spatial.load_state_dict(released.state_dict())
    assert not torch.allclose(released(tokens, (3, 7)), spatial(tokens, (3, 7)), atol=1e-3)


@pytest.mark.parametrize("channels, widths", [(384, (128, 128, 128)), (768, (256, 256, 256)),
                                              (1024, (342, 341, 341)), (12, (4, 4, 4)), (13, (5, 4, 4))])
def test_branch_widths_sum_to_channels(channels, widths):
    assert branch_widths(channels) == widths
    assert sum(widths) == channels


def test_vit_l_adapter_keeps_1024_channels():
    adapter = MultiConvAdapter(1024)
    assert adapter.conv1x1.out_channels + adapter.conv3x3.out_channels + adapter.conv5x5.out_channels == 1024
    out = adapter(torch.randn(1, 2 * 3, 1024), (2, 3))
    assert out.shape == (1, 6, 1024)


def test_released_parameter_names_and_shapes():
    shapes = {k: tuple(v.shape) for k, v in MultiConvAdapter(384).state_dict().items()}
    assert shapes == {
        "conv1x1.weight": (128, 384, 1, 1), "conv1x1.bias": (128,),
        "conv1x1_for_3.weight": (128, 384, 1, 1), "conv1x1_for_3.bias": (128,),
        "conv1x1_for_5.weight": (128, 384, 1, 1), "conv1x1_for_5.bias": (128,),
        "conv3x3.weight": (128, 128, 3, 3), "conv3x3.bias": (128,),
        "conv5x5.weight": (128, 128, 5, 5), "conv5x5.bias": (128,),
    }


def test_unknown_layout():
    with pytest.raises(UsageError, match="released, spatial"):
        MultiConvAdapter(12, "rows")

