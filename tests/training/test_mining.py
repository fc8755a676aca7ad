"""Patch correspondence mining on a ray-cast scene pair with a known transform, at several relative yaws."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.methods.imlpr import augment
from lprbench.methods.imlpr.mining import MiningConfig, backproject, majority_targets, mine, refine_relative_pose

from training_scene import expected_correspondences, pose, range_image

YAWS_DEG = (0.0, 37.3, 90.0, 181.7, 300.0)
GW = 73


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for yaw in YAWS_DEG:
        T1, T2 = pose(1.0, 0.5, 0.3), pose(3.0, -0.5, 0.3 + np.radians(yaw))
        r1, target, true = expected_correspondences(T1, T2)
        out[yaw] = dict(r1=r1, r2=range_image(T2), rel=np.linalg.inv(T1) @ T2, target=target.reshape(-1),
                        true=true.reshape(-1))
    return out


@pytest.fixture(scope="module")
def mined(scenes):
    return {(yaw, mode): mine(s["r1"], s["r2"], s["rel"], MiningConfig(mode=mode), refine=True)
            for yaw, s in scenes.items() for mode in ("corrected", "released")}


@pytest.mark.parametrize("yaw", YAWS_DEG)
def test_corrected_finds_the_known_pairs_at_any_yaw(scenes, mined, yaw):
    s, pairs = scenes[yaw], mined[(yaw, "corrected")]
    p1 = pairs[:, 0] * GW + pairs[:, 1]
    assert len(np.unique(p1)) == len(p1)
    hit = s["true"][p1]
    assert hit.sum() >= 0.85 * s["true"].sum()  # recall of the oracle's correspondences
    assert hit.mean() >= 0.95  # precision
    expected = s["target"][p1]
    dr = np.abs(expected // GW - pairs[:, 2])
    dc = np.abs(expected % GW - pairs[:, 3])
    dc = np.minimum(dc, GW - dc)
    assert np.mean((dr == 0) & (dc == 0)) >= 0.8  # the same target patch
    assert np.mean((dr <= 1) & (dc <= 1)) >= 0.95  # else a neighbour (majority split at patch borders)


def test_corrected_count_does_not_depend_on_yaw_and_released_does(mined):
    corrected = np.array([len(mined[(y, "corrected")]) for y in YAWS_DEG])
    released = np.array([len(mined[(y, "released")]) for y in YAWS_DEG])
    assert corrected.max() - corrected.min() <= 0.05 * corrected.mean()
    # released: close to the corrected count only when the images are aligned (yaw 0), far fewer otherwise
    assert released[0] >= 0.5 * corrected[0]
    assert (released[1:] < 0.4 * corrected[1:]).all()
    assert (released[1:] < 0.6 * released[0]).all()


def test_mining_commutes_with_the_augmentation_roll(scenes, mined):
    # rolling both images by whole patches and composing the relative pose with the rolls gives the same
    # pairs, shifted
    s = scenes[37.3]
    k1, k2 = 5, 11
    y1, y2 = 2 * np.pi * 14 * k1 / 1022, 2 * np.pi * 14 * k2 / 1022
    pairs = mine(np.roll(s["r1"], 14 * k1, axis=1), np.roll(s["r2"], 14 * k2, axis=1),
                 augment.rolled_relative_pose(s["rel"], y1, y2), MiningConfig(mode="corrected"))
    reference = mine(s["r1"], s["r2"], s["rel"], MiningConfig(mode="corrected"))
    shifted = {(a, (b + k1) % GW, c, (d + k2) % GW) for a, b, c, d in reference.tolist()}
    got = set(map(tuple, pairs.tolist()))
    assert len(got & shifted) >= 0.98 * max(len(got), len(shifted))


def test_icp_recovers_a_perturbed_initial_pose(scenes):
    s = scenes[90.0]
    noise = augment.rz(np.radians(1.0))
    noise[:3, 3] = (0.3, -0.2, 0.05)
    refined = refine_relative_pose(s["r1"], s["r2"], noise @ s["rel"], MiningConfig())
    from_truth = refine_relative_pose(s["r1"], s["r2"], s["rel"], MiningConfig())
    # the 0.37 m / 1 degree error shrinks to the ICP's own optimum (0.4 m voxels, point-to-point: about 0.1 m
    # from the truth on this scene), the same one it reaches from the true pose
    error = np.linalg.inv(s["rel"]) @ refined
    assert np.linalg.norm(error[:3, 3]) < 0.15
    assert np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1))) < 0.1
    assert np.allclose(refined, from_truth, atol=0.02)


def test_backprojection_grid_and_empty_pixels():
    ranges = np.zeros((126, 1022))
    ranges[0, 0] = 10.0
    ranges[5, 511] = 20.0
    pts = backproject(ranges, MiningConfig()).reshape(126, 1022, 3)
    assert np.allclose(pts[0, 0], [10 * np.cos(np.radians(11.5)), 0, 10 * np.sin(np.radians(11.5))])
    el5 = np.radians(11.5 - 5 * 21.6 / 126)
    assert np.allclose(pts[5, 511], [-20 * np.cos(el5), 20 * np.cos(el5) * np.sin(np.pi), 20 * np.sin(el5)])
    assert (pts[1:4] == 0).all()  # empty pixels go to the origin


def test_majority_vote_ties_take_the_lowest_target():
    rows1 = np.array([0, 0, 0, 0, 20])
    cols1 = np.array([0, 1, 2, 3, 0])
    rows2 = np.array([0, 0, 14, 14, 0])
    cols2 = np.array([30, 30, 0, 0, 0])
    out = majority_targets(rows1, cols1, rows2, cols2, (9, 73), 14)
    assert out[0] == 2 and out[73] == 0 and (np.delete(out, [0, 73]) == -1).all()
