"""The ImLPR paper's ablations (Sec. 4.4 and appendix), as data: which variant, trained and evaluated how.

Every ablation is reported as inter-session results (protocol `inter`) averaged over Roundabout-O, Town-O,
DCC and Roundabout-V (ABLATION_DATASETS). A variant is
    label       the paper's name (ExpC-4, ...)
    method      the registered method
    overrides   method settings of the evaluation (`lprbench run --set KEY=VALUE`), as strings
    training    training settings the variant's checkpoint was trained with (`lprbench train --set ...`):
                variants that differ only here (ExpD, and ExpA-3 / ExpB-2 against the default) are told apart
                by their weights file, whose sha256 config.json records
    description what the paper's table row says
`unsupported(variant)` names the overrides the method's config does not (yet) accept, so that a table can say
"not available" instead of failing.

Freezing: the paper's "trained blocks" are the `frozen` mode (methods/imlpr/network.py); the released code's
own mode trains every block whatever the count, so the ExpC rows set freezing=frozen.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

ABLATION_PROTOCOL = "inter"
ABLATION_DATASETS = ("Roundabout-O", "Town-O", "DCC", "Roundabout-V")


class Variant(NamedTuple):
    label: str
    method: str
    overrides: dict[str, str]
    training: dict[str, str] = {}
    description: str = ""


_NO_PATCH_LOSS = {"patch_weight": "0"}
_NO_AUGMENTATION = {"roll": "false", "block_masks": "false", "band_mask": "false", "line_masks": "false"}


def _expc(label: str, adapter: bool, blocks: int) -> Variant:
    return Variant(label, "imlpr",
                   {"adapter_every": "3" if adapter else "0", "trained_blocks": str(blocks), "freezing": "frozen"},
                   {}, f"MultiConv adapter {'yes' if adapter else 'no'}, {blocks} trained DINOv2 blocks")


ABLATIONS: dict[str, list[Variant]] = {
    # Table "image channels" (main text): Patch-InfoNCE left out, as it needs the range channel
    "ExpA": [
        Variant("ExpA-1", "imlpr", {"channels": "reflectivity"}, _NO_PATCH_LOSS, "reflectivity only"),
        Variant("ExpA-2", "imlpr", {"channels": "reflectivity,range"}, _NO_PATCH_LOSS, "reflectivity + range"),
        Variant("ExpA-3", "imlpr", {}, _NO_PATCH_LOSS, "reflectivity + range + normal ratio"),
    ],
    # Table "BEV / RIV, adapter, loss" (main text)
    "ExpB": [
        Variant("ExpB-1", "imlpr", {"input": "bev"}, _NO_PATCH_LOSS, "BEV input, adapter, L_TSAP"),
        Variant("ExpB-2", "imlpr", {}, _NO_PATCH_LOSS, "RIV input, adapter, L_TSAP"),
        Variant("ExpB-3", "imlpr", {"adapter_every": "0"}, {}, "RIV input, no adapter, L_P + L_TSAP"),
        Variant("ExpB-4", "imlpr", {}, {}, "RIV input, adapter, L_P + L_TSAP (the released model)"),
    ],
    # Table "adapter and trained block" (appendix)
    "ExpC": [_expc("ExpC-1", False, 0), _expc("ExpC-2", False, 2), _expc("ExpC-3", True, 0),
             _expc("ExpC-4", True, 2), _expc("ExpC-5", True, 6), _expc("ExpC-6", True, 10)],
    # Table "yaw change and mask types" (appendix): training augmentations only
    "ExpD": [
        Variant("ExpD-1", "imlpr", {}, _NO_AUGMENTATION, "no augmentation"),
        Variant("ExpD-2", "imlpr", {}, {**_NO_AUGMENTATION, "roll": "true"}, "random yaw (column roll)"),
        Variant("ExpD-3", "imlpr", {}, {**_NO_AUGMENTATION, "roll": "true", "block_masks": "true",
                                        "line_masks": "true"}, "yaw + line and square masks"),
        Variant("ExpD-4", "imlpr", {}, {}, "yaw + line, square and cylindrical masks (the released model)"),
    ],
    # Table "feature dimension and computation time" (appendix): the last 2 blocks trained in each
    "ExpE": [
        Variant("ExpE-1", "imlpr", {"backbone": "vits14"}, {}, "ViT-S/14, 384 dims"),
        Variant("ExpE-2", "imlpr", {"backbone": "vitb14"}, {}, "ViT-B/14, 768 dims"),
        Variant("ExpE-3", "imlpr", {"backbone": "vitl14"}, {}, "ViT-L/14, 1024 dims"),
    ],
}


# what each table ablates, as users name it (`lprbench table --ablation adapter`)
ALIASES = {"channels": "ExpA", "input": "ExpB", "adapter": "ExpC", "augmentation": "ExpD", "backbone": "ExpE"}


def get_ablation(name: str) -> list[Variant]:
    from lprbench.errors import UsageError, choices_message

    key = ALIASES.get(name, name)
    if key not in ABLATIONS:
        raise UsageError(choices_message("ablation", name, [*ABLATIONS, *ALIASES]))
    return ABLATIONS[key]


def unsupported(variant: Variant) -> list[str]:
    """The overrides the variant's method config has no field for (empty: the variant can be evaluated)."""
    from lprbench.methods.registry import get_method

    fields = {f.name for f in dataclasses.fields(get_method(variant.method).Config)}
    return [key for key in variant.overrides if key not in fields]
