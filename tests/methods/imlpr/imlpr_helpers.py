"""Helpers shared by the ImLPR tests: tiny configurations and seeded random networks."""

from __future__ import annotations

import torch

from lprbench.methods.imlpr.network import ImLPRConfig, ImLPRNet

TINY_IMAGE = (28, 140)  # 2 x 10 patches of 14 px


def tiny_config(**settings) -> ImLPRConfig:
    """A 6-block 48-dim backbone with a small SALAD: images of 28 x 140 px give 20 patches > 8 clusters."""
    return ImLPRConfig(**{"backbone": "tiny", "num_clusters": 8, "cluster_dim": 16, "token_dim": 32, **settings})


def seeded_net(config: ImLPRConfig, seed: int = 0) -> ImLPRNet:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ImLPRNet(config)
