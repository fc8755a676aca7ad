"""ImLPR (CoRL 2025): DINOv2 + MultiConv adapters + SALAD on LiDAR range images.

    import lprbench.methods.imlpr as imlpr
    net = imlpr.load("ImLPR_default.pth", device="cpu")        # eval mode, released architecture
    local_features, descriptor = net(images)                    # (B, 3, 126, 1078) in [0, 1]
    # -> (B, 384, 9, 77), (B, 8448) unit-norm

The Method wrapper that projects scans to range images is `lprbench.methods.imlpr.method.ImLPR`.
"""

from __future__ import annotations

from .network import ImLPRConfig, ImLPRNet, count_parameters
from .weights import load, load_backbone_weights, save_checkpoint

__all__ = ["ImLPRConfig", "ImLPRNet", "count_parameters", "load", "load_backbone_weights", "save_checkpoint"]
