"""A short training run of every trainable baseline on the synthetic world raises its R@1 above the untrained
model's (same seed) by a stated margin. Tiny configurations, fixed seeds, the shared trainer and the recipe
of lprbench.methods.training (TSAP), lr 1e-3 without warm-up; R@1 is inter-session on the training world
(tests/methods/baselines/baselines_world.py), so this checks that training works, not that it generalises."""

from __future__ import annotations

import importlib.util
import time

import pytest
import torch

from baselines_world import recall_at_1, world
from lprbench.methods import training as recipe
from lprbench.training.trainer import TrainerConfig, train

pytestmark = pytest.mark.slow

MARGIN = 0.15  # R@1 gain required (absolute)


def _tiny(name: str):
    if name == "bevplace++":
        from lprbench.methods.bevplace import BEVPlaceConfig, BEVPlacePP

        return BEVPlacePP(BEVPlaceConfig(image_size=48, rotations=4, num_clusters=8, batch_size=32))
    if name == "overlaptransformer":
        from lprbench.methods.overlaptransformer import OverlapTransformer, OverlapTransformerConfig

        return OverlapTransformer(OverlapTransformerConfig(rows=32, d_model=32, heads=2, feedforward=64,
                                                           features=64, clusters=8, output_dim=32, batch_size=32))
    if name == "salad":
        from lprbench.methods.vpr_heads import SALADConfig, SALADHead

        return SALADHead(SALADConfig(backbone="tiny", num_clusters=8, cluster_dim=16, token_dim=16,
                                     trainable_blocks=2, batch_size=32))
    if name == "boq":
        from lprbench.methods.vpr_heads import BoQConfig, BoQHead

        return BoQHead(BoQConfig(backbone="tiny", proj_channels=32, num_queries=8, row_dim=4, trainable_blocks=2,
                                 batch_size=32))
    from lprbench.methods.minkloc3dv2 import MinkLoc3Dv2, MinkLoc3Dv2Config

    return MinkLoc3Dv2(MinkLoc3Dv2Config(planes=(32, 64, 32, 32), feature_size=64, points=4096, batch_size=32))


METHODS = ["bevplace++", "overlaptransformer", "salad", "boq",
           pytest.param("minkloc3dv2", marks=pytest.mark.skipif(importlib.util.find_spec("spconv") is None,
                                                                 reason="spconv is not installed"))]
EPOCHS = {"bevplace++": 3, "overlaptransformer": 4, "salad": 4, "boq": 4, "minkloc3dv2": 4}


@pytest.mark.parametrize("name", METHODS)
def test_short_training_raises_recall(name, tmp_path):
    data = world()
    method = _tiny(name)
    before = recall_at_1(method, data)
    task = recipe.build_task(method, data, recipe.TrainConfig(), torch.device("cpu"))
    config = TrainerConfig(epochs=EPOCHS[name], batch_size=32, chunk=32, lr=1e-3, warmup_epochs=0, seed=0)
    began = time.perf_counter()
    summary = train(task, data, config, tmp_path)
    method.network.eval()
    after = recall_at_1(method, data)
    print(f"\n{name}: R@1 {before:.3f} -> {after:.3f} in {time.perf_counter() - began:.0f} s; "
          f"loss {summary['epochs'][0]['loss']:.3f} -> {summary['epochs'][-1]['loss']:.3f}")
    assert after >= before + MARGIN, (before, after)
    # the trained weights are what the method loads back
    reloaded = type(method)(type(method.config)(**{**method.config.to_dict(), "weights": str(tmp_path / "model.pth")}))
    assert recall_at_1(reloaded, data) == pytest.approx(after)
