"""DINOv2 backbone: the run-time position-embedding interpolation against a bicubic written from the formula,
and the official parameter names."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from timm.layers import resample_abs_pos_embed

from lprbench.methods.imlpr.backbone import DinoV2, interpolate_pos_embed

A = -0.75  # the cubic-convolution coefficient of PyTorch's (and OpenCV's) bicubic


def _cubic(x: float) -> float:
    x = abs(x)
    if x <= 1:
        return ((A + 2) * x - (A + 3)) * x * x + 1
    if x < 2:
        return ((A * x - 5 * A) * x + 8 * A) * x - 4 * A
    return 0.0


def _bicubic_weights(n_in: int, n_out: int, scale_factor: float) -> np.ndarray:
    """(n_out, n_in) interpolation matrix: output i samples the input at (i + 0.5) / scale_factor - 0.5
    (half-pixel centres, the sampling step given by the scale factor, not by n_in / n_out), 4 taps with the
    indices clamped to the border."""
    w = np.zeros((n_out, n_in))
    for i in range(n_out):
        src = (i + 0.5) / scale_factor - 0.5
        base = math.floor(src)
        t = src - base
        for tap, dist in zip(range(base - 1, base + 3), (t + 1, t, 1 - t, 2 - t)):
            w[i, min(max(tap, 0), n_in - 1)] += _cubic(dist)
    return w


def dinov2_reference(pos_embed: np.ndarray, grid_h: int, grid_w: int) -> np.ndarray:
    """DINOv2's formula by hand: scale factors (grid + 0.1) / 37 per axis, separable bicubic, class row kept."""
    side = int(math.isqrt(pos_embed.shape[1] - 1))
    grid = pos_embed[0, 1:].reshape(side, side, -1).astype(np.float64)
    wh = _bicubic_weights(side, grid_h, (grid_h + 0.1) / side)
    ww = _bicubic_weights(side, grid_w, (grid_w + 0.1) / side)
    out = np.einsum("ia,jb,abc->ijc", wh, ww, grid).reshape(grid_h * grid_w, -1)
    return np.concatenate([pos_embed[0, :1], out])[None]


@pytest.fixture(scope="module")
def pos_embed() -> torch.Tensor:
    g = torch.Generator().manual_seed(3)
    # smooth plus noise, like a trained embedding (a pure-noise grid would exaggerate the differences)
    yy, xx = torch.meshgrid(torch.linspace(0, 3, 37), torch.linspace(0, 3, 37), indexing="ij")
    smooth = torch.stack([torch.sin(yy * (1 + c % 3) + xx * (c % 5)) for c in range(16)], dim=-1)
    grid = smooth + 0.3 * torch.randn(37, 37, 16, generator=g)
    return torch.cat([torch.randn(1, 16, generator=g), grid.reshape(-1, 16)])[None]


@pytest.mark.parametrize("grid", [(9, 77), (2, 10), (5, 5), (40, 12)])
def test_interpolation_equals_dinov2_formula(pos_embed, grid):
    ours = interpolate_pos_embed(pos_embed, *grid)
    assert ours.shape == (1, 1 + grid[0] * grid[1], 16)
    np.testing.assert_allclose(ours.numpy(), dinov2_reference(pos_embed.numpy(), *grid), rtol=0, atol=2e-5)


def test_interpolation_differs_from_timm_resampling(pos_embed):
    ours = interpolate_pos_embed(pos_embed, 9, 77)[0, 1:]
    for antialias in (True, False):  # timm's default (antialiased) and even without antialiasing: by size
        timm_grid = resample_abs_pos_embed(pos_embed, [9, 77], num_prefix_tokens=1, antialias=antialias)[0, 1:]
        relative = ((ours - timm_grid).norm() / ours.norm()).item()
        assert relative > 0.01, (antialias, relative)


def test_pretraining_grid_is_used_as_stored(pos_embed):
    assert interpolate_pos_embed(pos_embed, 37, 37) is pos_embed


def test_official_dinov2_parameter_names():
    backbone = DinoV2("tiny")
    names = set(backbone.state_dict())
    for name in ("cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "patch_embed.proj.bias",
                 "norm.weight", "norm.bias", "blocks.5.norm1.weight", "blocks.5.attn.qkv.weight",
                 "blocks.5.attn.qkv.bias", "blocks.5.attn.proj.weight", "blocks.5.ls1.gamma",
                 "blocks.5.norm2.bias", "blocks.5.mlp.fc1.weight", "blocks.5.mlp.fc2.bias", "blocks.5.ls2.gamma"):
        assert name in names
    assert not any(n.startswith(("head", "fc_norm", "norm_pre", "reg_token", "register_tokens")) for n in names)
    assert backbone.pos_embed.shape == (1, 37 * 37 + 1, 48)
    assert backbone.mask_token.shape == (1, 48)


def test_tokens_use_runtime_interpolation():
    backbone = DinoV2("tiny").eval()
    images = torch.rand(2, 3, 28, 140)
    tokens = backbone.prepare_tokens(images)
    patches = backbone.patch_embed.proj(images).flatten(2).transpose(1, 2)
    expected = torch.cat([backbone.cls_token.expand(2, -1, -1), patches], 1) + torch.from_numpy(
        dinov2_reference(backbone.pos_embed.detach().numpy(), 2, 10)).float()
    torch.testing.assert_close(tokens, expected, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="multiple of the 14-px patch"):
        backbone.prepare_tokens(torch.rand(1, 3, 30, 140))
