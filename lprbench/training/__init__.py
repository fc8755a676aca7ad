"""Training shared by every trainable method.

  sampler.py        who is whose positive (10 m) / negative (30 m); MinkLoc3Dv2-style pair batches
  samples.py        the training samples of one or more datasets
  tsap.py           Truncated Smooth-AP
  staged.py         multi-staged back-propagation (a large batch in chunks, exact gradients)
  trainer.py        the loop: recipes (released / paper), schedule, seeds, checkpoints, resume, loss log
  distributed.py    torchrun + DDP with one global batch's objective
  relpose_cache.py  on-disk cache of ICP-refined relative poses of sample pairs
  task.py           how a method plugs in: `TrainingTask`, `TrainingRecipe`
"""

from __future__ import annotations

from .relpose_cache import RelPoseCache
from .sampler import BatchSampler, Places
from .samples import TrainingSet
from .staged import Shard, staged_step
from .task import Batch, TrainingRecipe, TrainingTask
from .trainer import RECIPES, TrainerConfig, lr_factor, train
from .tsap import pairwise_similarity, truncated_smooth_ap

__all__ = ["RECIPES", "Batch", "BatchSampler", "Places", "RelPoseCache", "Shard", "TrainerConfig",
           "TrainingRecipe", "TrainingSet", "TrainingTask", "lr_factor", "pairwise_similarity", "staged_step",
           "train", "truncated_smooth_ap"]
