"""Speed and size of the learned baselines at their published configurations: ms per scan (describe, CPU,
views included and excluded) and parameter counts. Run on demand: pytest -m benchmark -s
tests/benchmarks/test_baselines_bench.py. Prints medians; asserts nothing about time."""

from __future__ import annotations

import importlib.util
import statistics
import time

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.benchmark

SPEC = "synth:town?sessions=1&sensor=os2-128&seed=0&duration=20"
REPEATS = 3


def _methods():
    from lprbench.methods.bevplace import BEVPlacePP
    from lprbench.methods.overlaptransformer import OverlapTransformer
    from lprbench.methods.vpr_heads import BoQHead, SALADHead

    out = [("bevplace++", BEVPlacePP), ("overlaptransformer", OverlapTransformer), ("salad", SALADHead),
           ("boq", BoQHead)]
    if importlib.util.find_spec("spconv") is not None:
        from lprbench.methods.minkloc3dv2 import MinkLoc3Dv2

        out.append(("minkloc3dv2", MinkLoc3Dv2))
    return out


@pytest.fixture(scope="module")
def scans():
    from lprbench.data import load_dataset

    frames = load_dataset(SPEC).frames[0]
    return [frames.load(k) for k in range(min(2, len(frames)))]


def _median_ms(fn, n: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(REPEATS):
        began = time.perf_counter()
        fn()
        times.append((time.perf_counter() - began) * 1000 / n)
    return statistics.median(times)


@pytest.mark.parametrize("name,cls", _methods(), ids=[n for n, _ in _methods()])
def test_ms_per_scan_and_parameters(name, cls, scans):
    method = cls()
    views = [method.view(s) for s in scans]
    batch = method.collate([method.sample(v) for v in views])
    net = method.network.eval()

    def network_only():
        with torch.no_grad():
            net(batch.to(method.device))

    total = _median_ms(lambda: method.describe(scans), len(scans))
    network = _median_ms(network_only, len(scans))
    trainable = sum(p.numel() for p in net.parameters() if p.requires_grad)
    print(f"\n{name:20s} params {method.parameter_count:>11,d} (trainable {trainable:>11,d})  "
          f"describe {total:8.1f} ms/scan  network {network:8.1f} ms/scan  "
          f"threads {torch.get_num_threads()}  device {method.device}")
    assert method.describe(scans[:1]).shape == (1, method.descriptor_dim)
    assert np.isfinite(total) and np.isfinite(network)
