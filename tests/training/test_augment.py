"""ImLPR's augmentations: roll then pad, masks on the padded image over every channel, the pose update."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.methods.imlpr import augment
from lprbench.methods.imlpr.augment import Augmentation, AugmentSwitches


def image(seed=0, h=126):
    return np.random.default_rng(seed).uniform(1, 255, (h, 1022, 3)).astype(np.float32)


def no_masks(shift):
    return Augmentation(shift, np.zeros((0, 3), int), None, np.zeros((0, 4), int))


def test_roll_then_pad():
    img = image()
    out = augment.apply(img, no_masks(100))
    assert out.shape == (126, 1078, 3)
    rolled = np.concatenate([img[:, -100:], img[:, :-100]], axis=1)  # content moves to higher columns
    assert np.array_equal(out[:, 28:-28], rolled)
    assert np.array_equal(out[:, :28], rolled[:, -28:])  # the pads copy the ROLLED image's ends
    assert np.array_equal(out[:, -28:], rolled[:, :28])
    assert no_masks(511).yaw == pytest.approx(np.pi)  # shift / 1022 * 2 pi


def test_masks_live_on_the_padded_image_and_multiply_every_channel():
    # a band that covers only the right pad: the columns it copies (the rolled image's first ones) stay
    img = image(1)
    aug = Augmentation(0, np.zeros((0, 3), int), (1050, 28), np.zeros((0, 4), int))
    out = augment.apply(img, aug)
    assert (out[:, 1050:] == 0).all()
    assert np.array_equal(out[:, 28:56], img[:, :28])
    # a block and a line, each zeroing all three channels and nothing else
    aug = Augmentation(0, np.array([[10, 5, 7]]), None, np.array([[120, 1070, 14, 140]]))
    out = augment.apply(img, aug)
    zero = (out == 0).all(-1)
    expected = np.zeros((126, 1078), bool)
    expected[10:17, 5:12] = True
    expected[120:, 1070:] = True  # clipped at the border, no wrap
    assert np.array_equal(zero, expected)
    assert ((out == 0).any(-1) == zero).all()


def test_band_wraps_modulo_the_padded_width():
    m = augment.mask(Augmentation(0, np.zeros((0, 3), int), (1070, 20), np.zeros((0, 4), int)), 126)
    cols = np.flatnonzero((m == 0).all(0))
    assert cols.tolist() == list(range(0, 12)) + list(range(1070, 1078))


def test_drawn_masks_follow_the_released_distributions():
    rng = np.random.default_rng(0)
    sides, counts, bands, lines = [], [], [], []
    for _ in range(400):
        a = augment.draw(rng, 126)
        assert 0 <= a.shift < 1022
        if len(a.blocks):
            side = a.blocks[0, 2]
            assert (a.blocks[:, 2] == side).all() and 1 <= side <= 14  # one side per image
            assert (a.blocks[:, 0] + side <= 126).all() and (a.blocks[:, 1] + side <= 1078).all()
            sides.append(side)
            counts.append(len(a.blocks) / (126 * 1078 // side ** 2))  # = the ratio, up to int()
        start, width = a.band
        assert 0 <= start < 1078 and 1 <= width <= int(1078 * 0.3)
        bands.append(width)
        assert len(a.lines) <= int(126 * 0.1) + 1
        for row, col, rows, cols in a.lines:
            assert 0 <= row < 126 and 0 <= col < 1078 and 1 <= rows <= 14 and 1 <= cols <= 140
        lines.append(len(a.lines))
    assert set(sides) == set(range(1, 15))
    assert 0.0 <= min(counts) and max(counts) < 0.4 and np.mean(counts) == pytest.approx(0.2, abs=0.03)
    assert max(bands) > 250 and min(bands) < 50
    assert max(lines) >= 10


def test_switches_turn_augmentations_off():
    a = augment.draw(np.random.default_rng(0), 126, AugmentSwitches(False, False, False, False))
    assert a.shift == 0 and len(a.blocks) == 0 and a.band is None and len(a.lines) == 0
    img = image(2)
    assert np.array_equal(augment.apply(img, a)[:, 28:-28], img)


def test_released_pose_update_is_a_world_frame_rotation():
    yaw = 0.7
    R = augment.rz(0.3) @ np.array([[1, 0, 0, 0], [0, np.cos(0.1), -np.sin(0.1), 0], [0, np.sin(0.1), np.cos(0.1), 0],
                                    [0, 0, 0, 1]])
    pose = R.copy()
    pose[:3, 3] = (4, 5, 6)
    out = augment.released_rolled_pose(pose, yaw)
    assert np.allclose(out[:3, :3], augment.rz(-yaw)[:3, :3] @ R[:3, :3])  # R_z(-yaw) . R
    assert np.allclose(out[:3, 3], (4, 5, 6))
    # for a level pose (pure yaw) it equals the exact body-frame update T . R_z(-yaw)
    level = augment.rz(0.3)
    assert np.allclose(augment.released_rolled_pose(level, yaw), level @ augment.rz(-yaw))


def test_rolled_relative_pose_maps_rolled_backprojections():
    # a point seen at azimuth a in image 2 appears at a + yaw2 after rolling image 2; the composed transform
    # must map it to where image 1's roll puts it
    rng = np.random.default_rng(3)
    T = augment.rz(0.4)
    T[:3, 3] = (2, -1, 0.1)
    y1, y2 = 2 * np.pi * 100 / 1022, 2 * np.pi * 733 / 1022
    p2 = rng.normal(size=3) * 10
    p2_rolled = augment.rz(y2)[:3, :3] @ p2
    p1_rolled = augment.rz(y1)[:3, :3] @ (T[:3, :3] @ p2 + T[:3, 3])
    M = augment.rolled_relative_pose(T, y1, y2)
    assert np.allclose(M[:3, :3] @ p2_rolled + M[:3, 3], p1_rolled)
