"""A short training run of every trainable baseline on the synthetic world raises its R@1 above the untrained
model's (same seed) by a stated margin. Tiny configurations, fixed seeds, the shared trainer and the recipe of
lprbench.methods.training (TSAP), 12 epochs of batches of 32, lr 1e-3 without warm-up (cosine schedule).

R@1 (baselines_world.py): inter-session on the training world, so this checks that training works, not that
it generalises. Queries are turned by a random yaw for the methods whose training makes them yaw-robust (the
BEV rotation and range-image roll augmentations, or OverlapTransformer's construction); MinkLoc3Dv2 trains
with the authors' +-5 degree rotations only, so its queries keep their heading.

Measured on this machine (R@1 untrained -> trained; all deterministic: CPU, one thread, fixed seeds):
  bevplace++ 0.37 -> 0.73, overlaptransformer 0.62 -> 0.81, salad 0.46 -> 0.60, boq 0.44 -> 0.73 (yaw-turned
  queries), minkloc3dv2 0.55 -> 0.77 (queries as recorded, 0.25 m voxels). Without the yaw turn the untrained range-image heads
  already reach 0.72-0.77, and 12 short epochs of masked, rolled images do not raise SALAD's (0.77 -> 0.71).
"""

from __future__ import annotations

import importlib.util
import time

import pytest
import torch

from baselines_world import recall_at_1, world
from lprbench.methods import training as recipe
from lprbench.training.trainer import TrainerConfig, train

pytestmark = pytest.mark.slow

MARGIN = 0.08  # R@1 gain required (absolute; 8 of the 100 queries)
EPOCHS = 12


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

    # 0.25 m voxels: at the default 0.5 m the untrained tiny network already scores 0.69, and 12 epochs raise it
    # to 0.76 only (measured), too close to the noise of 100 queries
    return MinkLoc3Dv2(MinkLoc3Dv2Config(planes=(32, 64, 32, 32), feature_size=64, points=4096,
                                         quantization_step=0.25, batch_size=32))


METHODS = ["bevplace++", "overlaptransformer", "salad", "boq",
           pytest.param("minkloc3dv2", marks=pytest.mark.skipif(importlib.util.find_spec("spconv") is None,
                                                                 reason="spconv is not installed"))]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("name", METHODS)
def test_short_training_raises_recall(name, tmp_path):
    data = world()
    method = _tiny(name)
    rotate = name != "minkloc3dv2"
    before = recall_at_1(method, data, rotate_queries=rotate)
    task = recipe.build_task(method, data, recipe.TrainConfig(), torch.device("cpu"))
    config = TrainerConfig(epochs=EPOCHS, batch_size=32, chunk=32, lr=1e-3, warmup_epochs=0, seed=0)
    began = time.perf_counter()
    summary = train(task, data, config, tmp_path)
    method.network.eval()
    after = recall_at_1(method, data, rotate_queries=rotate)
    print(f"\n{name}: R@1 {before:.3f} -> {after:.3f} in {time.perf_counter() - began:.0f} s; "
          f"loss {summary['epochs'][0]['loss']:.3f} -> {summary['epochs'][-1]['loss']:.3f}")
    assert after >= before + MARGIN, (before, after)
    # the trained weights are what the method loads back
    reloaded = type(method)(type(method.config)(**{**method.config.to_dict(), "weights": str(tmp_path / "model.pth")}))
    assert recall_at_1(reloaded, data, rotate_queries=rotate) == pytest.approx(after)
