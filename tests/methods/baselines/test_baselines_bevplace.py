"""BEVPlace++: shapes, NetVLAD against a loop written from the paper, the rotation invariances, weights."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import torchvision

from lprbench.errors import DataError, UsageError
from lprbench.methods.bevplace import BEVPlaceConfig, BEVPlacePP, NetVLAD, kmeans

TINY = dict(image_size=48, num_clusters=8, batch_size=4)


def bev_like(seed: int, size: int = 48) -> np.ndarray:
    """A BEV-like image in [0, 255]: wall segments and blobs inside the inscribed disc (so that 45-degree
    rotations lose nothing at the corners)."""
    rng = np.random.default_rng(seed)
    image = np.zeros((size, size), np.float32)
    c = size / 2
    for _ in range(8):
        a, r = rng.uniform(0, 2 * np.pi, 2), rng.uniform(0.15, 0.45, 2) * size
        p0 = (int(c + r[0] * np.cos(a[0])), int(c + r[0] * np.sin(a[0])))
        p1 = (int(c + r[1] * np.cos(a[1])), int(c + r[1] * np.sin(a[1])))
        cv2.line(image, p0, p1, float(rng.uniform(120, 255)), thickness=int(rng.integers(1, 3)))
    for _ in range(6):
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 0.4) * size
        cv2.circle(image, (int(c + r * np.cos(a)), int(c + r * np.sin(a))), int(rng.integers(1, 4)),
                   float(rng.uniform(60, 255)), -1)
    return image


def network_input(images) -> torch.Tensor:
    return torch.from_numpy(np.stack(images) / np.float32(256.0))[:, None].float()


@pytest.fixture(scope="module")
def tiny() -> BEVPlacePP:
    return BEVPlacePP(BEVPlaceConfig(**TINY))


def test_shape_and_unit_norm(tiny):
    x = network_input([bev_like(s) for s in range(3)])
    with torch.no_grad():
        d = tiny.network(x)
    assert d.shape == (3, 8 * 128) and tiny.descriptor_dim == 8 * 128
    assert torch.allclose(d.norm(dim=1), torch.ones(3), atol=1e-5)


def test_netvlad_matches_the_per_cluster_loop():
    """NetVLAD written as in the paper: V(k) = sum_i a_k(x_i) (x_i - c_k), softmax assignment, intra-norm."""
    torch.manual_seed(0)
    layer = NetVLAD(num_clusters=5, dim=7)
    x = torch.nn.functional.normalize(torch.randn(2, 7, 3, 4), dim=1)
    got = layer(x)
    expected = []
    for b in range(2):
        feats = x[b].reshape(7, -1).T  # (N, C)
        logits = feats @ layer.conv.weight[:, :, 0, 0].T  # (N, K)
        a = torch.softmax(logits, dim=1)
        v = torch.stack([(a[:, k:k + 1] * (feats - layer.centroids[k])).sum(0) for k in range(5)])
        v = v / v.norm(dim=1, keepdim=True)
        v = v.flatten()
        expected.append(v / v.norm())
    assert torch.allclose(got, torch.stack(expected), atol=1e-6)


@pytest.mark.parametrize("size", [32, 33])
def test_exactly_invariant_to_image_rotations_by_90_degrees(size):
    method = BEVPlacePP(BEVPlaceConfig(**{**TINY, "image_size": size}))
    x = network_input([bev_like(s, size) for s in range(2)])
    with torch.no_grad():
        d = method.network(x)
        for k in (1, 2, 3):
            dk = method.network(torch.rot90(x, k, dims=(2, 3)))
            assert (d - dk).abs().max() < 1e-6, k


def rotation_ratios(method: BEVPlacePP, images, angle: float) -> np.ndarray:
    """Per image: ||d(x) - d(rotated x)|| / mean ||d(x) - d(other scene)|| (images rotated by cv2, bilinear)."""
    size = images[0].shape[0]
    centre = ((size - 1) / 2, (size - 1) / 2)
    rotated = [cv2.warpAffine(im, cv2.getRotationMatrix2D(centre, angle, 1.0), (size, size),
                              flags=cv2.INTER_LINEAR) for im in images]
    with torch.no_grad():
        d = method.network(network_input(images)).numpy()
        r = method.network(network_input(rotated)).numpy()
    others = np.array([np.mean([np.linalg.norm(d[i] - d[j]) for j in range(len(d)) if j != i])
                       for i in range(len(d))])
    return np.linalg.norm(d - r, axis=1) / others


def test_approximately_invariant_at_45_degrees(tiny):
    """Stated tolerance, measured on 6 synthetic 48-px scenes with the untrained tiny network: a 45-degree
    rotation moves the descriptor by at most 0.6 of the mean distance to the other scenes (measured 0.46-0.52;
    the two interpolations of a thin-lined 48-px image dominate), and by under 0.7 times what the same
    weights give without the rotation-equivariant module (rotations=1; measured 0.49 vs 0.87 on average)."""
    images = [bev_like(s) for s in range(6)]
    with_rem = rotation_ratios(tiny, images, 45.0)
    without = rotation_ratios(BEVPlacePP(BEVPlaceConfig(**{**TINY, "rotations": 1})), images, 45.0)
    assert with_rem.max() < 0.6, with_rem
    assert with_rem.mean() < 0.7 * without.mean(), (with_rem, without)
    # a bilinear cv2 rotation by 90 degrees about the centre permutes pixels: invariant exactly
    assert rotation_ratios(tiny, images, 90.0).max() < 1e-3


def test_no_hard_coded_cuda_and_eval_is_deterministic(tiny):
    assert tiny.device.type in ("cpu", "cuda")
    x = network_input([bev_like(7)])
    with torch.no_grad():
        assert torch.equal(tiny.network(x), tiny.network(x))


def test_same_seed_same_network_other_seed_other_network():
    a = BEVPlacePP(BEVPlaceConfig(**TINY, seed=3)).network.state_dict()
    b = BEVPlacePP(BEVPlaceConfig(**TINY, seed=3)).network.state_dict()
    c = BEVPlacePP(BEVPlaceConfig(**TINY, seed=4)).network.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_imagenet_weights_from_a_torchvision_file(tmp_path):
    torch.manual_seed(5)
    resnet = torchvision.models.resnet34(weights=None)
    path = tmp_path / "resnet34-imagenet.pth"
    torch.save(resnet.state_dict(), path)
    method = BEVPlacePP(BEVPlaceConfig(**TINY, pretrained=str(path)))
    encoder = method.network.rem.encoder
    assert torch.equal(encoder[0].weight, resnet.conv1.weight)
    assert torch.equal(encoder[5][1].conv2.weight, resnet.layer2[1].conv2.weight)
    init = method.fingerprint()["initialisation"]
    assert init["kind"] == "imagenet" and len(init["sha256"]) == 64
    assert BEVPlacePP(BEVPlaceConfig(**TINY)).fingerprint()["initialisation"]["kind"] == "scratch"


def test_a_file_that_is_not_resnet34_is_one_data_error(tmp_path):
    path = tmp_path / "resnet18.pth"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    with pytest.raises(DataError, match="resnet18.pth"):
        BEVPlacePP(BEVPlaceConfig(**TINY, pretrained=str(path)))


def test_authors_checkpoint_layout_loads_strictly(tmp_path, tiny):
    """REIN's names (rem.encoder.*, pooling.conv.weight, pooling.centroids) inside {"state_dict": ...}."""
    state = {k: v + 1.0 if v.is_floating_point() else v for k, v in tiny.network.state_dict().items()}
    assert {"pooling.conv.weight", "pooling.centroids", "rem.encoder.0.weight"} <= set(state)
    path = tmp_path / "model_best.pth.tar"
    torch.save({"epoch": 3, "state_dict": state}, path)
    loaded = BEVPlacePP(BEVPlaceConfig(**TINY, weights=str(path)))
    assert torch.equal(loaded.network.pooling.centroids, state["pooling.centroids"])
    assert loaded.fingerprint()["weights_sha256"] is not None


def test_netvlad_initialisation_formula():
    """alpha = -log(0.01) / mean(top-1 minus top-2 similarity to the normalised centroids)."""
    layer = NetVLAD(num_clusters=2, dim=2)
    centroids = np.array([[2.0, 0.0], [0.0, 1.0]], np.float32)
    features = np.array([[1.0, 0.0], [0.6, 0.8]], np.float32)
    # similarities: feature 0 -> (1, 0): gap 1; feature 1 -> (0.6, 0.8): gap 0.2; mean gap 0.6
    alpha = layer.init_from_features(centroids, features)
    assert alpha == pytest.approx(-math.log(0.01) / 0.6)
    assert torch.allclose(layer.conv.weight[:, :, 0, 0], torch.tensor([[alpha, 0.0], [0.0, alpha]]))
    assert torch.equal(layer.centroids, torch.from_numpy(centroids))


def test_kmeans_finds_separated_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [10, 0], [0, 10]], float)
    points = np.concatenate([c + rng.normal(0, 0.1, (50, 2)) for c in centres])
    found = kmeans(points, 3, 20, seed=1)
    assert np.sort(np.linalg.norm(found[:, None] - centres[None], axis=2).min(0)).max() < 0.1


def test_config_checks():
    with pytest.raises(UsageError):
        BEVPlaceConfig(rotations=7)
    cfg = BEVPlaceConfig.from_overrides({"rotations": "4", "pretrained": "none"})
    assert cfg.rotations == 4 and cfg.pretrained is None
