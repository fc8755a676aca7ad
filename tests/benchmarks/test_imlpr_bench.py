"""ImLPR benchmarks (run with `make bench`): projection and network timed separately, throughput at batch 1
and 8, the parameter count; on a CUDA machine also batch 1 / batch 32 per precision.

Targets (issue 4): the ViT-S descriptor at batch 1 <= 250 ms on 2 CPU cores, <= 10 ms on a GPU. Medians are
printed, not asserted. The network's FLOP count and this machine's measured fp32 matrix-multiply rate are
printed beside the CPU figure, since together they bound what any fp32 implementation can reach here.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import pytest
import torch

from lprbench.data.formats import RECORD_DTYPES
from lprbench.data.types import Scan
from lprbench.methods.imlpr.method import ImLPR, ImLPRMethodConfig

pytestmark = pytest.mark.benchmark


def _median_ms(fn, repeats: int, warmup: int = 1, sync=lambda: None) -> float:
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


@pytest.fixture(scope="module")
def method() -> ImLPR:
    return ImLPR(ImLPRMethodConfig(weights="random", device="cpu"))


def _real_scan(path) -> Scan:
    records = np.fromfile(path, dtype=RECORD_DTYPES["helipr-ouster"])
    xyz = np.stack([records["x"], records["y"], records["z"]], axis=1).astype(np.float32)
    fields = {"reflectivity": records["reflectivity"].astype(np.float32), "ring": records["ring"].astype(np.int64),
              "intensity": records["intensity"].astype(np.float32)}
    return Scan(xyz, fields, format="helipr-ouster", sensor="os2-128")


def test_parameter_count(method):
    print(f"\nImLPR ViT-S parameters: {method.parameter_count:,} (released model: 25,698,369; paper: 25.7 M)")


def test_projection_ms_per_scan(method, real_scan_path):
    pytest.importorskip("lprbench.views.range_image")
    scan = _real_scan(real_scan_path)
    ms = _median_ms(lambda: method.project([scan]), repeats=5)
    print(f"\nImLPR projection (range image + wrap padding), real OS2-128 scan of {len(scan):,} points: "
          f"{ms:.1f} ms median")


def test_network_cpu(method):
    from torch.utils.flop_counter import FlopCounterMode

    threads = torch.get_num_threads()
    for batch, repeats in ((1, 9), (8, 3)):
        images = np.random.default_rng(0).uniform(0, 255, (batch, 126, 1078, 3)).astype(np.float32)
        ms = _median_ms(lambda: method.describe_images(images), repeats=repeats)
        print(f"\nImLPR ViT-S network, CPU ({threads} threads), batch {batch}: {ms:.1f} ms median, "
              f"{ms / batch:.1f} ms/scan, {1000 * batch / ms:.2f} scans/s")
    net = method.network
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        net(torch.rand(1, 3, 126, 1078))
    gflop = counter.get_total_flops() / 1e9
    a, b = torch.rand(694, 384), torch.rand(384, 1536)
    mm_ms = _median_ms(lambda: a @ b, repeats=50, warmup=5)
    rate = 2 * 694 * 384 * 1536 / (mm_ms / 1000) / 1e9
    print(f"ImLPR ViT-S: {gflop:.1f} GFLOP per 126 x 1078 image; this machine's fp32 matmul (694x384 @ 384x1536): "
          f"{rate:.0f} GFLOP/s -> at least {1000 * gflop / rate:.0f} ms per image at that rate "
          f"(target 250 ms)")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_network_gpu():
    sync = torch.cuda.synchronize
    print(f"\nGPU: {torch.cuda.get_device_name()}")
    for precision in ("fp32", "bf16", "fp16"):
        method = ImLPR(ImLPRMethodConfig(weights="random", device="cuda", precision=precision))
        for batch, repeats in ((1, 50), (32, 10)):
            images = np.random.default_rng(0).uniform(0, 255, (batch, 126, 1078, 3)).astype(np.float32)
            ms = _median_ms(lambda: method.describe_images(images), repeats=repeats, warmup=3, sync=sync)
            print(f"ImLPR ViT-S network, {precision}, batch {batch}: {ms:.2f} ms median "
                  f"(host-to-device copy included), {1000 * batch / ms:.0f} scans/s (target batch 1: 10 ms)")
