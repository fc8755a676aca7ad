"""Fixtures of the ImLPR tests: one seeded random ViT-S model, reused (initialising ViT-S takes ~2 s)."""

from __future__ import annotations

import pytest
import torch

from lprbench.methods.imlpr.network import ImLPRConfig, ImLPRNet
from lprbench.methods.imlpr.salad import SALAD
from lprbench.methods.imlpr.weights import uninitialised_network


@pytest.fixture(scope="session")
def vits_state() -> dict[str, torch.Tensor]:
    """State dict of the default (released-architecture) model, randomly initialised with seed 0."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return ImLPRNet().state_dict()


@pytest.fixture
def make_vits(vits_state):
    """A ViT-S ImLPR model of any config (freezing, trained blocks, layout, adapters every k >= 3, SALAD
    sizes): backbone and adapters from the session's random model, SALAD freshly initialised (seed 1) when its
    sizes differ from the released ones. Small SALADs allow small test images (more patches than clusters)."""

    def make(**settings) -> ImLPRNet:
        net = uninitialised_network(ImLPRConfig(**settings))
        encoder = {k: v for k, v in vits_state.items() if k.startswith("encoder.")}
        own = net.state_dict()
        net.load_state_dict({k: v for k, v in encoder.items() if k in own}, strict=False)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(1)
            c = net.config
            pooling = SALAD(384, c.num_clusters, c.cluster_dim, c.token_dim).state_dict()
        released = {k[len("pooling."):]: v for k, v in vits_state.items() if k.startswith("pooling.")}
        if all(released[k].shape == v.shape for k, v in pooling.items()):
            pooling = released
        net.pooling.load_state_dict(pooling)
        return net

    return make
