"""MultiConv adapter (from SelaVPR++, as ImLPR uses it) on the patch tokens of a ViT.

y = concat(conv1x1(r), conv3x3(conv1x1(r)), conv5x5(conv1x1(r))) + r,  r = ReLU(x),
with the three branches summing to the C input channels, so the output has C channels again.

How the (B, N, C) token tensor becomes a (B, C, H', W') map is a switch:
  - `released`: the authors' code reinterprets the contiguous token memory as (B, C, H', W') without a
    transpose (and back the same way), so the "spatial" kernels run over a scrambled layout. The released
    checkpoint was trained like this and only reproduces its descriptors this way (the default).
  - `spatial`: a clean permutation, map[b, c, r, q] = tokens[b, r * W' + q, c] — a different model.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lprbench.errors import UsageError, choices_message

LAYOUTS = ("released", "spatial")


def branch_widths(channels: int) -> tuple[int, int, int]:
    """Widths of the 1x1, 3x3 and 5x5 branches: C/3 each when 3 divides C (384 -> 128, 768 -> 256).

    For other C the released code crashes (its branches sum to 3 * (C // 3) < C); we give the remainder to the
    first branches in order, so ViT-L's 1024 channels split as (342, 341, 341).
    """
    base, extra = divmod(channels, 3)
    return tuple(base + (1 if i < extra else 0) for i in range(3))  # type: ignore[return-value]


def tokens_to_map(tokens: torch.Tensor, grid: tuple[int, int], layout: str) -> torch.Tensor:
    """(B, N, C) patch tokens -> (B, C, H', W') map, N = H' * W'."""
    batch, _, channels = tokens.shape
    if layout == "released":
        return tokens.contiguous().view(batch, channels, *grid)
    return tokens.transpose(1, 2).reshape(batch, channels, *grid)


def map_to_tokens(feature_map: torch.Tensor, layout: str) -> torch.Tensor:
    """Inverse of tokens_to_map: (B, C, H', W') -> (B, N, C)."""
    batch, channels = feature_map.shape[:2]
    if layout == "released":
        return feature_map.contiguous().view(batch, -1, channels)
    return feature_map.flatten(2).transpose(1, 2)


class MultiConvAdapter(nn.Module):
    """Parameter names are the released ones: conv1x1, conv1x1_for_3, conv1x1_for_5, conv3x3, conv5x5."""

    def __init__(self, channels: int, layout: str = "released"):
        super().__init__()
        if layout not in LAYOUTS:
            raise UsageError(choices_message("adapter layout", layout, LAYOUTS))
        self.layout = layout
        w1, w3, w5 = branch_widths(channels)
        self.conv1x1 = nn.Conv2d(channels, w1, kernel_size=1)
        self.conv1x1_for_3 = nn.Conv2d(channels, w3, kernel_size=1)
        self.conv1x1_for_5 = nn.Conv2d(channels, w5, kernel_size=1)
        self.conv3x3 = nn.Conv2d(w3, w3, kernel_size=3, padding=1)
        self.conv5x5 = nn.Conv2d(w5, w5, kernel_size=5, padding=2)

    def forward(self, tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        """tokens (B, N, C) on a grid (H', W') of patches -> (B, N, C)."""
        x = F.relu(tokens_to_map(tokens, grid, self.layout))
        y = torch.cat([
            self.conv1x1(x),
            self.conv3x3(self.conv1x1_for_3(x)),
            self.conv5x5(self.conv1x1_for_5(x)),
        ], dim=1) + x
        return map_to_tokens(y, self.layout)
