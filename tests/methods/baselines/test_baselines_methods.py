"""The baselines behind the Method interface, from scans through lprbench's views: descriptors, fingerprints,
and the invariances measured on whole clouds (synthetic street scans, baselines_scans.py)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from baselines_scans import street_scan

TINY = {
    "bevplace++": dict(image_size=48, num_clusters=8),
    "overlaptransformer": dict(d_model=32, heads=2, feedforward=64, features=64, clusters=8, output_dim=16),
    "salad": dict(backbone="tiny", num_clusters=8, cluster_dim=16, token_dim=16, trainable_blocks=2),
    "boq": dict(backbone="tiny", proj_channels=32, num_queries=8, row_dim=4, trainable_blocks=2),
    "minkloc3dv2": dict(planes=(8, 16, 8, 8), feature_size=16, points=2048),
}


def make(name: str, **settings):
    from lprbench.methods.bevplace import BEVPlacePP
    from lprbench.methods.overlaptransformer import OverlapTransformer
    from lprbench.methods.vpr_heads import BoQHead, SALADHead

    classes = {"bevplace++": BEVPlacePP, "overlaptransformer": OverlapTransformer, "salad": SALADHead,
               "boq": BoQHead}
    if name == "minkloc3dv2":
        from lprbench.methods.minkloc3dv2 import MinkLoc3Dv2

        classes[name] = MinkLoc3Dv2
    cls = classes[name]
    return cls(cls.Config(**{**TINY[name], **settings}))


NAMES = ["bevplace++", "overlaptransformer", "salad", "boq",
         pytest.param("minkloc3dv2", marks=pytest.mark.skipif(importlib.util.find_spec("spconv") is None,
                                                               reason="spconv is not installed"))]


@pytest.fixture(scope="module")
def scans():
    return [street_scan(0, columns=256), street_scan(1, columns=256)]


@pytest.mark.parametrize("name", NAMES)
def test_describe_gives_unit_float32_rows(name, scans):
    method = make(name)
    d = method.describe(scans)
    assert d.shape == (2, method.descriptor_dim) and d.dtype == np.float32
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert method.describe([]).shape == (0, method.descriptor_dim)
    record = method.fingerprint()
    assert record["method"] == name and record["parameters"] == method.parameter_count > 0
    assert record["initialisation"]["seed"] == 0 and record["weights_sha256"] is None
    assert method.trainable and method.published_loss["kind"] in ("tsap", "triplet", "multisimilarity")


def test_overlaptransformer_is_invariant_to_cloud_rotations_by_whole_columns():
    """Rotating the cloud by 2 pi j / 1021 (the RIV's column period) permutes the range image's columns."""
    method = make("overlaptransformer")
    base = street_scan(2)
    d = method.describe([base])
    for j in (1, 100, 511):
        rotated = base.transformed(_rz(2 * np.pi * j / 1021))
        assert np.abs(method.describe([rotated]) - d).max() < 1e-5, j


def test_bevplace_is_invariant_to_cloud_rotations_by_90_degrees_on_the_centred_grid():
    """With the centred BEV grid and grid-anchored voxels a 90-degree rotation of the cloud rotates the whole
    BEV image exactly (lprbench.views.bev), so the descriptor is unchanged; the released grid (sensor on a
    pixel corner, voxels anchored at the cloud's extent) only approximately so."""
    scan = street_scan(3, columns=512)
    centred = make("bevplace++", image_size=201, num_clusters=8, bev_grid="centred", bev_voxel_anchor="grid")
    views = [centred.view(scan.transformed(_rz(k * np.pi / 2))) for k in range(4)]
    for k in range(1, 4):
        assert np.array_equal(views[k], np.rot90(views[0], k)), k
    d = centred.describe([scan])
    assert np.abs(centred.describe([scan.transformed(_rz(np.pi / 2))]) - d).max() < 1e-6


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out
