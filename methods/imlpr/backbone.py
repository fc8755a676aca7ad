"""DINOv2 ViT backbones (S/14, B/14, L/14) built from timm's blocks, with DINOv2's own position embedding.

The module's parameter names are those of the official DINOv2 hub model (`cls_token`, `pos_embed`,
`mask_token`, `patch_embed.proj.*`, `blocks.<i>.*`, `norm.*`), which timm's DINOv2 models share except for
`mask_token`: the released ImLPR checkpoint stores the hub model, `mask_token` included, so we keep that
(unused) parameter to load it strictly.

Position embeddings stay at the 37 x 37 grid of the 518-px pre-training and are interpolated at every forward
pass exactly as DINOv2 does it (bicubic, no antialiasing, scale factor (grid + 0.1) / 37). timm's own
resampling (antialiased, by output size) gives different values, and the released checkpoint's fine-tuned
37 x 37 grid only reproduces the authors' features through DINOv2's formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from lprbench.errors import UsageError, choices_message

PATCH_SIZE = 14
PRETRAIN_IMAGE_SIZE = 518  # DINOv2's pre-training resolution: a 37 x 37 patch grid
PRETRAIN_GRID = PRETRAIN_IMAGE_SIZE // PATCH_SIZE
INTERPOLATE_OFFSET = 0.1  # DINOv2's "interpolate_offset"


@dataclass(frozen=True)
class BackboneSpec:
    timm_name: str  # timm architecture whose blocks we build
    embed_dim: int
    depth: int
    num_heads: int
    hub_file: str | None  # file name of the official DINOv2 weights in a torch-hub cache


BACKBONES: dict[str, BackboneSpec] = {
    "vits14": BackboneSpec("vit_small_patch14_dinov2", 384, 12, 6, "dinov2_vits14_pretrain.pth"),
    "vitb14": BackboneSpec("vit_base_patch14_dinov2", 768, 12, 12, "dinov2_vitb14_pretrain.pth"),
    "vitl14": BackboneSpec("vit_large_patch14_dinov2", 1024, 24, 16, "dinov2_vitl14_pretrain.pth"),
    # Not a DINOv2 model: a 6-block, 48-dim ViT/14 of the same structure for CPU tests and tiny trainings.
    "tiny": BackboneSpec("vit_small_patch14_dinov2", 48, 6, 2, None),
}


def get_backbone_spec(name: str) -> BackboneSpec:
    if name not in BACKBONES:
        raise UsageError(choices_message("ImLPR backbone", name, BACKBONES))
    return BACKBONES[name]


def interpolate_pos_embed(pos_embed: torch.Tensor, grid_h: int, grid_w: int) -> torch.Tensor:
    """DINOv2's run-time position embedding for a grid_h x grid_w patch grid.

    pos_embed: (1, 1 + M*M, C), the class position first, then the M x M grid in row-major order.
    Returns (1, 1 + grid_h*grid_w, C) in pos_embed's dtype, computed in float32 as DINOv2 does. The scale factor
    (not the output size) drives the bicubic sampling positions, so the 0.1 offset changes the values.
    """
    n_grid = pos_embed.shape[1] - 1
    side = round(n_grid ** 0.5)
    if side * side != n_grid:
        raise ValueError(f"position embedding of {n_grid} grid tokens is not a square grid")
    if grid_h == grid_w == side:  # DINOv2's early exit: the pre-training grid is used as stored
        return pos_embed
    dim = pos_embed.shape[-1]
    grid = pos_embed[:, 1:].float().reshape(1, side, side, dim).permute(0, 3, 1, 2)
    scale = ((grid_h + INTERPOLATE_OFFSET) / side, (grid_w + INTERPOLATE_OFFSET) / side)
    grid = F.interpolate(grid, scale_factor=scale, mode="bicubic", antialias=False)
    if grid.shape[-2:] != (grid_h, grid_w):
        raise ValueError(f"interpolated position grid {tuple(grid.shape[-2:])} != {(grid_h, grid_w)}")
    grid = grid.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, dim)
    return torch.cat([pos_embed[:, :1].float(), grid], dim=1).to(pos_embed.dtype)


class DinoV2(nn.Module):
    """A DINOv2 ViT (no registers) that exposes its token stream block by block.

    Input images (B, 3, H, W) with H and W multiples of 14; tokens are (B, 1 + H/14 * W/14, C), class token
    first, patches in row-major order.
    """

    def __init__(self, name: str = "vits14", *, pretrained_timm: bool = False):
        super().__init__()
        import timm

        spec = get_backbone_spec(name)
        if pretrained_timm and spec.hub_file is None:
            raise UsageError(f"backbone {name!r} has no pre-trained weights")
        # init_values=1.0 is DINOv2's LayerScale initialisation (timm's default is 1e-5); pre-trained weights
        # overwrite it, but random models (tests, tiny trainings) then start like the hub model.
        vit = timm.create_model(
            spec.timm_name, pretrained=pretrained_timm, img_size=PRETRAIN_IMAGE_SIZE, num_classes=0,
            embed_dim=spec.embed_dim, depth=spec.depth, num_heads=spec.num_heads,
            **({} if pretrained_timm else {"init_values": 1.0}),
        )
        self.spec = spec
        self.embed_dim = spec.embed_dim
        self.patch_embed = vit.patch_embed
        self.patch_embed.strict_img_size = False  # any multiple of 14; we check divisibility ourselves
        self.cls_token = vit.cls_token
        self.pos_embed = vit.pos_embed
        self.blocks = vit.blocks
        self.norm = vit.norm
        self.mask_token = nn.Parameter(torch.zeros(1, spec.embed_dim))  # DINOv2's; unused at inference

    @property
    def depth(self) -> int:
        return len(self.blocks)

    def prepare_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """Patch embedding, class token, position embedding: (B, 3, H, W) -> (B, 1 + N, C)."""
        _, _, height, width = images.shape
        if height % PATCH_SIZE or width % PATCH_SIZE:
            raise ValueError(f"image size {height} x {width} is not a multiple of the {PATCH_SIZE}-px patch")
        tokens = self.patch_embed(images)
        tokens = torch.cat([self.cls_token.expand(tokens.shape[0], -1, -1), tokens], dim=1)
        return tokens + interpolate_pos_embed(self.pos_embed, height // PATCH_SIZE, width // PATCH_SIZE).to(
            tokens.dtype)
