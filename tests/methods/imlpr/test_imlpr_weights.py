"""Weights: the released key names, strict loading of whole-network checkpoints, backbone-only formats
(official DINOv2, timm safetensors, torch-hub and Hugging Face cache folders) and their errors."""

from __future__ import annotations

import hashlib

import pytest
import torch
from safetensors.torch import save_file

from imlpr_helpers import TINY_IMAGE, seeded_net, tiny_config
from lprbench.errors import DataError, UnavailableError
from lprbench.methods.imlpr import ImLPRConfig, load, load_backbone_weights, save_checkpoint
from lprbench.methods.imlpr.weights import find_backbone_file, infer_config, read_checkpoint, uninitialised_network

BLOCK_KEYS = ("norm1.weight", "norm1.bias", "attn.qkv.weight", "attn.qkv.bias", "attn.proj.weight",
              "attn.proj.bias", "ls1.gamma", "norm2.weight", "norm2.bias", "mlp.fc1.weight", "mlp.fc1.bias",
              "mlp.fc2.weight", "mlp.fc2.bias", "ls2.gamma")


def official_dinov2_keys(depth: int) -> list[str]:
    """The torch-hub DINOv2 model's parameter names (dinov2/models/vision_transformer.py, block_chunks=0)."""
    return ["cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "patch_embed.proj.bias",
            "norm.weight", "norm.bias"] + [f"blocks.{i}.{k}" for i in range(depth) for k in BLOCK_KEYS]


def released_keys(depth: int = 12, adapters: int = 4) -> set[str]:
    """The names the released modules give (models/ImLPR.py: ImLPR.encoder = AdaptedViT, whose .encoder =
    AdaptedDINOv2 with .model (hub DINOv2) and .multi_conv_adapters; ImLPR.pooling = SALAD)."""
    backbone = ["encoder.encoder.model." + k for k in official_dinov2_keys(depth)]
    convs = [f"encoder.encoder.multi_conv_adapters.{i}.{c}.{w}" for i in range(adapters)
             for c in ("conv1x1", "conv1x1_for_3", "conv1x1_for_5", "conv3x3", "conv5x5") for w in ("weight", "bias")]
    pooling = [f"pooling.{s}.{j}.{w}" for s in ("token_features", "cluster_features", "score") for j in (0, 2)
               for w in ("weight", "bias")] + ["pooling.dust_bin"]
    return set(backbone + convs + pooling)


def test_state_dict_names_are_the_released_ones():
    names = set(uninitialised_network(ImLPRConfig()).state_dict())
    assert names == released_keys()
    for literal in ("encoder.encoder.model.mask_token", "encoder.encoder.model.blocks.0.attn.qkv.weight",
                    "encoder.encoder.model.blocks.11.ls2.gamma", "encoder.encoder.model.norm.weight",
                    "encoder.encoder.multi_conv_adapters.3.conv5x5.weight", "pooling.token_features.2.weight",
                    "pooling.cluster_features.0.bias", "pooling.score.2.weight", "pooling.dust_bin"):
        assert literal in names


@pytest.fixture
def released_file(tmp_path, vits_state):
    """The default model saved the way the released training saves it: torch.save(model.state_dict())."""
    path = tmp_path / "ImLPR_default.pth"
    torch.save(vits_state, path)
    return path


def test_released_checkpoint_loads_strictly(released_file, vits_state):
    net = load(released_file)
    assert not net.training
    assert net.config == ImLPRConfig()
    assert net.weights_sha256 == hashlib.sha256(released_file.read_bytes()).hexdigest()
    assert all(p.device.type == "cpu" for p in net.parameters())
    loaded = net.state_dict()
    assert set(loaded) == set(vits_state)
    for k, v in vits_state.items():
        assert torch.equal(loaded[k], v), k


@pytest.mark.parametrize("wrap", ["module", "state_dict", "model"])
def test_dataparallel_prefix_and_nesting(tmp_path, wrap):
    net = seeded_net(tiny_config()).eval()
    state = net.state_dict()
    content = {"module." + k: v for k, v in state.items()} if wrap == "module" else {wrap: state, "epoch": 3}
    torch.save(content, tmp_path / "c.pth")
    images = torch.rand(1, 3, *TINY_IMAGE)
    with torch.no_grad():
        torch.testing.assert_close(load(tmp_path / "c.pth")(images)[1], net(images)[1], rtol=0, atol=0)


def test_missing_unexpected_and_misshaped_keys_are_listed(tmp_path, vits_state):
    state = dict(vits_state)
    del state["pooling.dust_bin"]
    state["pooling.extra.weight"] = torch.zeros(3)
    state["encoder.encoder.multi_conv_adapters.0.conv3x3.weight"] = torch.zeros(128, 128, 5, 5)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(DataError) as info:
        load(tmp_path / "bad.pth")
    message = str(info.value)
    assert str(tmp_path / "bad.pth") in message
    assert "missing keys (1): pooling.dust_bin" in message
    assert "unexpected keys (1): pooling.extra.weight" in message
    assert "encoder.encoder.multi_conv_adapters.0.conv3x3.weight (128, 128, 5, 5) (expected (128, 128, 3, 3))" \
        in message


def test_absent_and_unreadable_files(tmp_path):
    with pytest.raises(UnavailableError, match="not found"):
        load(tmp_path / "nothing.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a pickle")
    with pytest.raises(DataError, match="not a readable weights file"):
        load(tmp_path / "junk.pth")
    torch.save([torch.zeros(2)], tmp_path / "list.pth")
    with pytest.raises(DataError, match="not a state dict"):
        load(tmp_path / "list.pth")


def test_backbone_file_given_as_whole_network(tmp_path):
    net = seeded_net(tiny_config())
    torch.save(net.backbone.state_dict(), tmp_path / "dinov2.pth")
    with pytest.raises(DataError, match="backbone-only"):
        load(tmp_path / "dinov2.pth")


def test_architecture_is_read_off_the_weights(tmp_path):
    state = seeded_net(tiny_config(adapter_every=2)).state_dict()  # 6 blocks, 3 adapters: only k = 2 fits
    torch.save(state, tmp_path / "k2.pth")
    assert infer_config(read_checkpoint(tmp_path / "k2.pth")) == tiny_config(adapter_every=2)
    no_adapters = {k: v for k, v in state.items() if ".multi_conv_adapters." not in k}
    torch.save(no_adapters, tmp_path / "k0.pth")
    assert load(tmp_path / "k0.pth").config.adapter_every == 0
    # one adapter over 6 blocks fits k = 4, 5 and 6 (different wirings): the weights cannot tell
    one = {k: v for k, v in state.items() if not any(f".multi_conv_adapters.{i}." in k for i in (1, 2))}
    torch.save(one, tmp_path / "k456.pth")
    with pytest.raises(DataError, match="every 4 or 5 or 6 blocks; pass an ImLPRConfig"):
        load(tmp_path / "k456.pth")
    assert load(tmp_path / "k456.pth", config=tiny_config(adapter_every=5)).config.adapter_every == 5
    # 5 blocks of width 48 are no known backbone
    five = {k: v for k, v in no_adapters.items() if ".blocks.5." not in k}
    torch.save(five, tmp_path / "b5.pth")
    with pytest.raises(DataError, match="width 48 with 5 blocks is none of"):
        load(tmp_path / "b5.pth")


def test_lprbench_checkpoint_keeps_its_config(tmp_path):
    config = tiny_config(adapter_layout="spatial", adapter_every=2, freezing="frozen")
    net = seeded_net(config).eval()
    save_checkpoint(tmp_path / "run" / "epoch1.pth", net, epoch=1)
    loaded = load(tmp_path / "run" / "epoch1.pth")
    assert loaded.config == config
    # the uninitialised build keeps the frozen mode's requires_grad flags
    assert {n for n, p in loaded.named_parameters() if not p.requires_grad} == \
        {n for n, p in net.named_parameters() if not p.requires_grad} != set()
    images = torch.rand(2, 3, *TINY_IMAGE)
    with torch.no_grad():
        torch.testing.assert_close(loaded(images)[1], net(images)[1], rtol=0, atol=0)


# -- backbone-only weights -----------------------------------------------------------------------------------

def _official_state(net, offset: float = 0.0) -> dict[str, torch.Tensor]:
    """Tensors under the official DINOv2 names, shaped like the network's backbone, each filled with its own
    value (so a key loaded into the wrong parameter shows)."""
    shapes = {k: v.shape for k, v in net.backbone.state_dict().items()}
    return {k: torch.full(shapes[k], offset + i / 1000) for i, k in enumerate(official_dinov2_keys(net.backbone.depth))}


def _assert_backbone_is(net, state):
    own = net.backbone.state_dict()
    for k, v in state.items():
        torch.testing.assert_close(own[k], v, rtol=0, atol=0)


def test_official_dinov2_file(tmp_path):
    net = seeded_net(tiny_config())
    state = _official_state(net)
    torch.save(state, tmp_path / "dinov2_tiny.pth")
    sha = load_backbone_weights(net, tmp_path / "dinov2_tiny.pth")
    assert sha == hashlib.sha256((tmp_path / "dinov2_tiny.pth").read_bytes()).hexdigest()
    _assert_backbone_is(net, state)


def test_timm_safetensors_without_mask_token(tmp_path):
    net = seeded_net(tiny_config())
    mask_before = net.backbone.mask_token.detach().clone()
    state = {k: v for k, v in _official_state(net).items() if k != "mask_token"}
    save_file(state, str(tmp_path / "model.safetensors"))
    load_backbone_weights(net, tmp_path / "model.safetensors")
    _assert_backbone_is(net, state)
    torch.testing.assert_close(net.backbone.mask_token.detach(), mask_before)


def test_backbone_errors(tmp_path):
    net = seeded_net(tiny_config())
    state = _official_state(net)
    state["blocks.0.attn.qkv.weight"] = torch.zeros(3, 3)
    del state["norm.bias"]
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(DataError, match=r"missing keys \(1\): norm.bias.*wrong shapes \(1\): blocks.0.attn.qkv"):
        load_backbone_weights(net, tmp_path / "bad.pth")
    torch.save(net.state_dict(), tmp_path / "whole.pth")
    with pytest.raises(DataError, match="whole ImLPR checkpoint"):
        load_backbone_weights(net, tmp_path / "whole.pth")
    with pytest.raises(UnavailableError, match="has no pre-trained weights"):
        load_backbone_weights(net, tmp_path)


def test_cache_folder_layouts(tmp_path):
    hub = tmp_path / "torch" / "hub"
    (hub / "checkpoints").mkdir(parents=True)
    (hub / "checkpoints" / "dinov2_vitb14_pretrain.pth").touch()
    assert find_backbone_file(hub, "vitb14") == hub / "checkpoints" / "dinov2_vitb14_pretrain.pth"
    assert find_backbone_file(tmp_path / "torch", "vitb14") == hub / "checkpoints" / "dinov2_vitb14_pretrain.pth"
    snapshot = tmp_path / "hf" / "hub" / "models--timm--vit_large_patch14_dinov2.lvd142m" / "snapshots" / "0123abc"
    snapshot.mkdir(parents=True)
    (snapshot / "model.safetensors").touch()
    assert find_backbone_file(tmp_path / "hf", "vitl14") == snapshot / "model.safetensors"
    with pytest.raises(UnavailableError, match="dinov2_vits14_pretrain.pth"):
        find_backbone_file(tmp_path / "hf", "vits14")


def test_vits_from_a_torch_hub_folder(tmp_path, make_vits):
    net = make_vits()
    state = _official_state(net, offset=1.0)
    (tmp_path / "checkpoints").mkdir()
    torch.save(state, tmp_path / "checkpoints" / "dinov2_vits14_pretrain.pth")
    load_backbone_weights(net, tmp_path)  # the folder torch.hub.get_dir() names
    _assert_backbone_is(net, state)


def test_timm_download_path(make_vits, monkeypatch):
    import timm

    net = make_vits()
    state = {k: v for k, v in _official_state(net, offset=2.0).items() if k != "mask_token"}
    asked = {}

    class Downloaded:
        def state_dict(self):
            return state

    def fake_create_model(name, pretrained=False, **kwargs):
        asked.update(name=name, pretrained=pretrained, **kwargs)
        return Downloaded()

    monkeypatch.setattr(timm, "create_model", fake_create_model)
    assert load_backbone_weights(net, "timm") == "timm:vit_small_patch14_dinov2"
    assert asked == {"name": "vit_small_patch14_dinov2", "pretrained": True, "img_size": 518, "num_classes": 0}
    _assert_backbone_is(net, state)

    def offline(*args, **kwargs):
        raise OSError("no network")

    monkeypatch.setattr(timm, "create_model", offline)
    with pytest.raises(UnavailableError, match="timm could not provide vit_small_patch14_dinov2 weights.*no network"):
        load_backbone_weights(net, "timm")
