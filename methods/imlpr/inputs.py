"""What ImLPR's three-channel patch embedding is fed: the range-image channels chosen, or a BEV image.

The paper's ExpA trains ImLPR on one or two of the three range-image channels and its ExpB-1 on BEV images,
but says neither how fewer than three channels reach DINOv2's RGB patch embedding nor what size the BEV
image has. lprbench's choices, each a setting recorded with the model and its descriptors:

  channels      ordered subset of reflectivity, range, normal (`normal_ratio` is accepted for normal);
                default all three in the released order.
  channel_fill  how fewer than three channels become three:
                  zero   (default) the chosen channels fill the first slots in the order given, the rest are
                         zero: channels=reflectivity,range is the released image with its normal-ratio slot
                         blanked, so a variant differs from the full model only in what it lacks;
                  repeat the chosen channels are cycled (a, b -> a, b, a; a -> a, a, a: a grey image, as
                         BEVPlace++ and most single-channel uses of ImageNet networks replicate theirs).
  input         riv (default): the range image, 126 x 1022 + 28 wrap-padding columns each side = 126 x 1078,
                a 9 x 77 patch grid;
                bev: BEVPlace++'s BEV density image (lprbench.views.bev, default BEVConfig: +-40 m, 0.4 m
                cells, 201 x 201, one channel, filled to three by channel_fill), zero-padded by 4 rows /
                columns before and 5 after to 210 x 210 — a 15 x 15 grid of 14-px patches, 5.6 m each, with
                the sensor at the image centre and no resampling of the 0.4 m cells. Patch-InfoNCE mines
                correspondences from the range channel, so it is off for BEV (the paper's ExpB-1 trains with
                L_TSAP only); the training augmentation for BEV is a random rotation about the sensor
                (nearest-neighbour, the image analogue of the range image's column roll), and the range
                image's masks are not applied (they are defined on the cylindrical image).
"""

from __future__ import annotations

import numpy as np

from lprbench.errors import UsageError, choices_message

INPUT_VIEWS = ("riv", "bev")
CHANNEL_FILLS = ("zero", "repeat")
NETWORK_CHANNELS = 3
CHANNEL_ALIASES = {"normal_ratio": "normal"}
ALL_CHANNELS = "reflectivity,range,normal"  # the released image (lprbench.views.range_image.CHANNELS)
BEV_PAD = (4, 5)  # rows / columns of zeros before and after the 201-px BEV image: 210 = 15 patches of 14 px


def parse_channels(text: str) -> tuple[str, ...]:
    """`"reflectivity, range"` -> ("reflectivity", "range"), validated against the range image's channels."""
    from lprbench.views.range_image import CHANNELS

    names = tuple(CHANNEL_ALIASES.get(c.strip(), c.strip()) for c in str(text).split(",") if c.strip())
    if not names:
        raise UsageError("channels: give at least one of " + ", ".join(CHANNELS))
    for name in names:
        if name not in CHANNELS:
            raise UsageError(choices_message("range-image channel", name, CHANNELS))
    if len(set(names)) != len(names):
        raise UsageError(f"channels={text}: a channel is named twice")
    return names


def check_input(view: str, fill: str) -> None:
    if view not in INPUT_VIEWS:
        raise UsageError(choices_message("ImLPR input view", view, INPUT_VIEWS))
    if fill not in CHANNEL_FILLS:
        raise UsageError(choices_message("channel fill", fill, CHANNEL_FILLS))


def fill_channels(image: np.ndarray, fill: str) -> np.ndarray:
    """(H, W) or (H, W, n <= 3) image -> (H, W, 3) float32 by `fill` (see the module docstring)."""
    image = np.asarray(image, np.float32)
    if image.ndim == 2:
        image = image[:, :, None]
    n = image.shape[-1]
    if n == NETWORK_CHANNELS:
        return image
    if not 1 <= n < NETWORK_CHANNELS:
        raise ValueError(f"expected 1 to {NETWORK_CHANNELS} channels, got an image of shape {image.shape}")
    if fill == "repeat":
        return np.ascontiguousarray(image[:, :, slot_sources(n, fill)])
    zeros = np.zeros(image.shape[:2] + (NETWORK_CHANNELS - n,), np.float32)
    return np.concatenate([image, zeros], axis=-1)


def slot_sources(n: int, fill: str) -> list[int | None]:
    """Which of n chosen channels fills each of the network's three slots under `fill` (None: zeros)."""
    if fill == "repeat":
        return [i % n for i in range(NETWORK_CHANNELS)]
    return [i if i < n else None for i in range(NETWORK_CHANNELS)]


def pad_bev(image: np.ndarray) -> np.ndarray:
    """(201, 201, C) BEV image -> (210, 210, C), zeros around it (BEV_PAD)."""
    before, after = BEV_PAD
    return np.pad(image, ((before, after), (before, after), (0, 0)))


def rotate_bev(image: np.ndarray, angle_deg: float) -> np.ndarray:
    """The padded BEV image rotated by `angle_deg` about its centre (the sensor), nearest neighbour, zeros
    where nothing maps."""
    from scipy.ndimage import rotate

    return rotate(image, angle_deg, axes=(1, 0), reshape=False, order=0, mode="constant", cval=0.0)


__all__ = ["ALL_CHANNELS", "BEV_PAD", "CHANNEL_FILLS", "INPUT_VIEWS", "check_input", "fill_channels", "pad_bev", "parse_channels",
           "rotate_bev", "slot_sources"]
