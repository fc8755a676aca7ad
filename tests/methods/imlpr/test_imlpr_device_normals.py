"""ImLPR with normals=device (the normal-ratio channel computed in finish, on the network's device; the CPU
here) against the default path, where the loader workers compute it."""

from __future__ import annotations

import numpy as np
import pytest

import lprbench.views.normal_ratio_torch as normal_ratio_torch
from lprbench.data import load_dataset
from lprbench.errors import UsageError
from lprbench.methods.imlpr.method import ImLPR, ImLPRMethodConfig, PendingImage

TINY = {"backbone": "tiny", "num_clusters": 8, "cluster_dim": 16, "token_dim": 32, "weights": "random"}


@pytest.fixture(scope="module")
def scans():
    """Three synthetic VLP-16 scans of a town, every third point (8-9k points each: quick on the CPU)."""
    frames = load_dataset("synth:town?sessions=1&sensor=vlp-16&seed=0&duration=30&accumulate=off").frames[0]
    return [s.select(np.arange(len(s)) % 3 == 0) for s in (frames.load(k) for k in (0, 7, 14))]


@pytest.mark.parametrize("channels", [{}, {"channels": "normal,range", "channel_fill": "repeat"}])
def test_descriptors_equal_the_default_path(scans, channels):
    cpu = ImLPR(ImLPRMethodConfig(**TINY, **channels))
    device = ImLPR(ImLPRMethodConfig(**TINY, **channels, normals="device"))
    prepared = [device.prepare(s) for s in scans]
    assert all(isinstance(p, PendingImage) for p in prepared)
    want = cpu.finish([cpu.prepare(s) for s in scans])
    got = device.finish(prepared)
    assert got.shape == want.shape == (3, 160)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # the network input itself: every slot the normal channel fills (two of three under repeat) filled
    np.testing.assert_allclose(device.inputs(scans).numpy(), cpu.inputs(scans).numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(device.describe(scans), want, rtol=0, atol=1e-5)


def test_yaw_sweep_computes_the_normals_once_per_scan(scans, monkeypatch):
    cpu, device = ImLPR(ImLPRMethodConfig(**TINY)), ImLPR(ImLPRMethodConfig(**TINY, normals="device"))
    calls = []
    original = normal_ratio_torch.singular_value_ratio_torch
    monkeypatch.setattr(normal_ratio_torch, "singular_value_ratio_torch",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    angles = [7.3, 123.45]
    want = [cpu.prepare_yawed(s, angles) for s in scans[:2]]
    got = [device.prepare_yawed(s, angles) for s in scans[:2]]
    for i in range(len(angles)):  # as extraction calls finish: per angle, on the batch of scans
        np.testing.assert_allclose(device.finish([g[i] for g in got]), cpu.finish([w[i] for w in want]),
                                   rtol=0, atol=1e-5)
    assert len(calls) == 2  # one per scan, not per angle


def test_the_setting_is_recorded_and_checked():
    cpu, device = ImLPR(ImLPRMethodConfig(**TINY)), ImLPR(ImLPRMethodConfig(**TINY, normals="device"))
    assert cpu.config.to_dict()["normals"] == "cpu" and device.config.to_dict()["normals"] == "device"
    assert cpu.fingerprint() != device.fingerprint()  # the cache key: one path's descriptors never serve the other
    assert ImLPRMethodConfig.from_overrides({"normals": "device"}).normals == "device"
    with pytest.raises(UsageError, match="cpu, device"):
        ImLPRMethodConfig(normals="gpu")
    with pytest.raises(UsageError, match="input=bev"):
        ImLPRMethodConfig(normals="device", input="bev")
    with pytest.raises(UsageError, match="channels=reflectivity,range"):
        ImLPRMethodConfig(normals="device", channels="reflectivity,range")


def test_a_cpu_device_is_warned_about(caplog):
    with caplog.at_level("WARNING", logger="lprbench.methods.imlpr"):
        ImLPR(ImLPRMethodConfig(**TINY))
        assert not caplog.records
        ImLPR(ImLPRMethodConfig(**TINY, normals="device"))
    assert "normals=device on cpu" in caplog.text and "20x slower" in caplog.text
