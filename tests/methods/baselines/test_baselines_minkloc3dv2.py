"""MinkLoc3Dv2 on spconv: the CPU backward patch, submanifold convolution against a dense reference, voxels,
translation by the pyramid stride, ECA and GeM by hand, availability without spconv."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from lprbench.data.types import Scan
from lprbench.methods import minkloc3dv2 as mk

spconv_missing = importlib.util.find_spec("spconv") is None
needs_spconv = pytest.mark.skipif(spconv_missing, reason="spconv is not installed (pip install spconv)")

TINY = dict(planes=(8, 16, 8, 8), feature_size=16, conv0_kernel=3, points=2048)


def town_like(seed: int, n: int = 4000) -> Scan:
    """Walls and a ground plane around the sensor, metres."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, n)
    radius = np.where(rng.random(n) < 0.5, rng.uniform(8, 30, n), rng.uniform(2, 40, n))
    z = np.where(radius > 20, rng.uniform(-1.5, 6, n), -1.7)
    xyz = np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)
    return Scan(xyz.astype(np.float32))


@pytest.fixture(scope="module")
def tiny():
    return mk.MinkLoc3Dv2(mk.MinkLoc3Dv2Config(**TINY))


def test_unavailable_without_spconv_says_why(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name.startswith("spconv") else real(name, *a))
    available, reason = mk.MinkLoc3Dv2.availability()
    assert not available and "spconv" in reason and "pip install spconv" in reason


@needs_spconv
def test_submanifold_convolution_equals_dense_convolution_with_its_gradient():
    """On a fully occupied grid a 3^3 submanifold convolution is a zero-padded dense convolution (weights in
    spconv's (out, k, k, k, in) layout); the backward pass runs on the CPU through the stream patch."""
    spc = mk._spconv()
    torch.manual_seed(0)
    conv = spc.SubMConv3d(2, 3, 3, bias=False)
    grid = torch.stack(torch.meshgrid(*[torch.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    indices = torch.cat([torch.zeros(len(grid), 1, dtype=torch.int64), grid], 1).int()
    features = torch.randn(len(grid), 2, requires_grad=True)
    out = conv(spc.SparseConvTensor(features, indices, [4, 4, 4], 1))
    dense_in = features.detach().clone().requires_grad_(True)
    volume = dense_in.T.reshape(1, 2, 4, 4, 4)
    weight = conv.weight.detach().clone().requires_grad_(True)
    dense = torch.nn.functional.conv3d(volume, weight.permute(0, 4, 1, 2, 3), padding=1)
    order = out.indices[:, 1:].long()
    expected = dense[0][:, order[:, 0], order[:, 1], order[:, 2]].T
    assert torch.allclose(out.features, expected, atol=1e-5)
    upstream = torch.randn_like(expected)
    (out.features * upstream).sum().backward()
    (expected * upstream).sum().backward()
    assert torch.allclose(conv.weight.grad, weight.grad, atol=1e-4)
    assert torch.allclose(features.grad, dense_in.grad, atol=1e-4)


@needs_spconv
def test_shape_unit_norm_and_a_training_backward(tiny):
    scans = [town_like(s) for s in range(3)]
    d = tiny.describe(scans)
    assert d.shape == (3, 16) and d.dtype == np.float32
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(d, tiny.describe(scans))  # seeded point sampling: deterministic
    net = tiny.network.train()
    try:
        net(tiny.inputs(scans)).pow(2).sum().backward()
        assert all(p.grad is not None for p in net.parameters())
    finally:
        net.zero_grad(set_to_none=True)
        net.eval()


def test_voxels_are_unique_non_negative_and_stride_aligned():
    points = torch.tensor([[[0.1, 0.2, 0.3], [0.2, 0.1, 0.4], [-3.0, 2.0, 9.9], [np.nan] * 3],
                           [[0.1, 0.2, 0.3], [np.nan] * 3, [np.nan] * 3, [np.nan] * 3]], dtype=torch.float32)
    voxels, shape, batch = mk.voxelize(points, 0.5)
    cells = {tuple(v) for v in voxels.tolist()}
    assert batch == 2 and len(cells) == len(voxels) == 3  # two points of cloud 0 share a voxel
    assert voxels.min() >= 0 and all(s % 16 == 0 for s in shape)
    # floor(x / 0.5) = (0, 0, 0) and (-6, 4, 19); the shift is a multiple of 16: (-16, 0, 0)
    assert cells == {(0, 16, 0, 0), (0, 10, 4, 19), (1, 16, 0, 0)}


@needs_spconv
def test_translation_by_the_pyramid_stride_changes_nothing(tiny):
    """Moving a cloud by 16 voxels keeps every level's 2x2x2 grouping: the descriptor is the same."""
    cloud = tiny.view(town_like(1))
    step = tiny.config.quantization_step
    moved = cloud + np.array([16 * step, -32 * step, 48 * step], np.float32)
    a = tiny.network(tiny.collate([cloud]))
    b = tiny.network(tiny.collate([moved]))
    assert torch.allclose(a, b, atol=1e-6)


def test_points_are_cut_to_the_configured_number():
    xyz = town_like(0, n=5000).xyz.copy()
    xyz[7] = np.nan
    picked = mk.sample_points(xyz, 2048, np.random.default_rng(0))
    assert picked.shape == (2048, 3) and np.isfinite(picked).all()
    assert len({tuple(p) for p in picked.tolist()}) == 2048  # without replacement
    assert np.array_equal(picked, mk.sample_points(xyz, 2048, np.random.default_rng(0)))
    assert len(mk.sample_points(xyz[:100], 2048, np.random.default_rng(0))) == 99


def test_eca_kernel_and_gem_by_hand():
    assert [mk.ECALayer(c).conv.kernel_size[0] for c in (32, 64, 128, 256)] == [3, 3, 5, 5]
    gem = mk.GeM()
    features = torch.tensor([[1.0, 2.0], [3.0, 0.0], [2.0, 2.0]])
    got = gem(features, torch.tensor([0, 0, 1]), 2)
    expected = torch.tensor([[((1 + 27) / 2) ** (1 / 3), ((8 + 1e-18) / 2) ** (1 / 3)], [2.0, 2.0]])
    assert torch.allclose(got, expected, atol=1e-5)


@needs_spconv
def test_training_augmentation_is_a_function_of_the_generator(tiny):
    cloud = tiny.view(town_like(2))
    shared = tiny.shared_augmentation(np.random.default_rng(1))
    a = tiny.sample(cloud, np.random.default_rng(5), shared)
    b = tiny.sample(cloud, np.random.default_rng(5), shared)
    c = tiny.sample(cloud, np.random.default_rng(6), shared)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert len(a) <= len(cloud) and np.array_equal(tiny.sample(cloud), cloud)
