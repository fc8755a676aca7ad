"""The ImLPR Method: config, weights resolution, availability, batched descriptors, fingerprint."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from imlpr_helpers import seeded_net, tiny_config
from lprbench.data.types import Scan
from lprbench.errors import UnavailableError, UsageError
from lprbench.methods.imlpr import save_checkpoint
from lprbench.methods.imlpr.method import ImLPR, ImLPRMethodConfig, images_to_tensor

TINY = {"backbone": "tiny", "num_clusters": 8, "cluster_dim": 16, "token_dim": 32}


def test_class_declarations():
    assert (ImLPR.name, ImLPR.input, ImLPR.trainable, ImLPR.needs_weights, ImLPR.gpu) == \
        ("imlpr", "range_image", True, True, True)


def test_config_from_cli_strings():
    config = ImLPRMethodConfig.from_overrides({"backbone": "vitb14", "trained_blocks": "6", "freezing": "frozen",
                                               "adapter_layout": "spatial", "batch_size": "4", "precision": "bf16"})
    assert (config.backbone, config.trained_blocks, config.freezing, config.adapter_layout, config.batch_size,
            config.precision) == ("vitb14", 6, "frozen", "spatial", 4, "bf16")
    assert config.network_config().backbone == "vitb14"
    assert set(config.to_dict()) >= {"weights", "device", "seed", "preset", "num_clusters", "pretrained"}
    with pytest.raises(UsageError, match="fp32"):
        ImLPRMethodConfig(precision="int4")


def test_absent_weights_say_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setenv("LPRBENCH_WEIGHTS_DIR", str(tmp_path / "w"))
    available, reason = ImLPR.availability()
    assert not available and str(tmp_path / "w" / "ImLPR_default.pth") in reason and "--set weights=" in reason
    assert ImLPR.availability(ImLPRMethodConfig(weights="random")) == (True, "")
    with pytest.raises(UnavailableError, match=str(tmp_path / "w" / "ImLPR_default.pth")):
        ImLPR(ImLPRMethodConfig())
    with pytest.raises(UnavailableError, match="elsewhere.pth not found"):
        ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "elsewhere.pth")))


def test_default_location_is_used(tmp_path, monkeypatch):
    net = seeded_net(tiny_config())
    (tmp_path / "w").mkdir()
    save_checkpoint(tmp_path / "w" / "ImLPR_default.pth", net)
    monkeypatch.setenv("LPRBENCH_WEIGHTS_DIR", str(tmp_path / "w"))
    assert ImLPR.availability() == (True, "")
    method = ImLPR(ImLPRMethodConfig(**TINY))
    assert method.config.weights == str(tmp_path / "w" / "ImLPR_default.pth")
    assert method.fingerprint()["weights_sha256"] == \
        hashlib.sha256((tmp_path / "w" / "ImLPR_default.pth").read_bytes()).hexdigest()


def test_fp16_needs_cuda():
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(UsageError, match="needs a CUDA device"):
        ImLPR(ImLPRMethodConfig(weights="random", precision="fp16", **TINY))


def test_describe_images_equals_the_network(tmp_path):
    net = seeded_net(tiny_config()).eval()
    save_checkpoint(tmp_path / "c.pth", net)
    method = ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "c.pth"), batch_size=2, **TINY))
    images = np.random.default_rng(0).uniform(0, 255, (3, 28, 140, 3)).astype(np.float32)
    out = method.describe_images(images)
    assert out.shape == (3, 160) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1, atol=1e-6)
    with torch.no_grad():
        expected = net(torch.from_numpy(images.transpose(0, 3, 1, 2).copy()) / 255.0)[1].numpy()
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-6)
    assert method.descriptor_dim == 160


def test_images_to_tensor_matches_the_released_preprocessing():
    image = np.random.default_rng(1).uniform(0, 255, (1, 4, 5, 3)).astype(np.float32)
    tensor = images_to_tensor(image)
    released = image[0].transpose(2, 0, 1).astype(np.float32) / 255.0  # eval/evaluate.py
    assert tensor.shape == (1, 3, 4, 5) and tensor.dtype == torch.float32
    np.testing.assert_array_equal(tensor[0].numpy(), released)


def test_checkpoint_config_must_match(tmp_path):
    save_checkpoint(tmp_path / "released.pth", seeded_net(tiny_config()))
    with pytest.raises(UsageError, match="adapter_layout='released'"):
        ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "released.pth"), adapter_layout="spatial", **TINY))
    save_checkpoint(tmp_path / "spatial.pth", seeded_net(tiny_config(adapter_layout="spatial")))
    assert ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "spatial.pth"), **TINY)).config.adapter_layout == "spatial"


def test_random_weights_are_seeded_and_recorded():
    a = ImLPR(ImLPRMethodConfig(weights="random", seed=3, **TINY))
    b = ImLPR(ImLPRMethodConfig(weights="random", seed=3, **TINY))
    images = np.full((1, 28, 140, 3), 100, np.float32)
    np.testing.assert_array_equal(a.describe_images(images), b.describe_images(images))
    assert a.config.weights is None
    assert a.initialisation() == {"kind": "random", "seed": 3, "pretrained": None, "pretrained_sha256": None}


def test_describe_scans_through_the_range_image_view(tmp_path):
    views = pytest.importorskip("lprbench.views.range_image")
    method = ImLPR(ImLPRMethodConfig(weights="random", batch_size=1, **TINY))
    rng = np.random.default_rng(0)
    scans = []
    for _ in range(2):
        xyz = rng.uniform(-30, 30, (1500, 3)).astype(np.float32)
        xyz[:, 2] = rng.uniform(-2, 3, 1500)
        scans.append(Scan(xyz, {"reflectivity": rng.uniform(0, 255, 1500).astype(np.float32),
                                "ring": rng.integers(0, 128, 1500).astype(np.uint16)}, format="helipr-ouster"))
    out = method.describe(scans)
    assert out.shape == (2, 160) and out.dtype == np.float32
    assert not np.allclose(out[0], out[1])
    expected = views.pad_wrap(views.range_image(scans[0], views.preset("helipr-ouster")), 28)
    np.testing.assert_allclose(out[:1], method.describe_images(expected[None]), atol=1e-6)
    assert "helipr-ouster" in method.fingerprint()["preprocessing"]["range_image"]


def test_unknown_preset_is_refused_early():
    pytest.importorskip("lprbench.views.presets")
    with pytest.raises(UsageError, match="helipr-ouster"):
        ImLPR(ImLPRMethodConfig(weights="random", preset="kitti", **TINY))


def test_untrained_network_from_backbone_weights(tmp_path):
    backbone = {k: torch.full_like(v, 0.5) for k, v in seeded_net(tiny_config()).backbone.state_dict().items()}
    torch.save(backbone, tmp_path / "dinov2_tiny.pth")
    method = ImLPR(ImLPRMethodConfig(weights="random", pretrained=str(tmp_path / "dinov2_tiny.pth"), **TINY))
    for k, v in method.network.backbone.state_dict().items():
        assert torch.equal(v, backbone[k]), k
    init = method.fingerprint()["initialisation"]
    assert init["pretrained_sha256"] == hashlib.sha256((tmp_path / "dinov2_tiny.pth").read_bytes()).hexdigest()


def test_a_trained_checkpoint_brings_its_architecture(tmp_path):
    """`lprbench train` saves the ImLPRConfig beside the tensors; `run --weights` must rebuild that network
    without the architecture being repeated, and refuse an explicit setting that contradicts it."""
    net = seeded_net(tiny_config(adapter_every=2))
    save_checkpoint(tmp_path / "model.pth", net)
    method = ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "model.pth")))
    assert (method.config.backbone, method.config.adapter_every, method.config.num_clusters) == ("tiny", 2, 8)
    for name, value in net.state_dict().items():
        assert torch.equal(method.network.state_dict()[name], value), name
    with pytest.raises(UsageError, match="adapter_every"):
        ImLPR(ImLPRMethodConfig(weights=str(tmp_path / "model.pth"), adapter_every=6))
