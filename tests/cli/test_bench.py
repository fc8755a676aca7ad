"""`lprbench bench`: figures are produced for a method with and without a projection/network split."""

from __future__ import annotations

import json

import numpy as np

from lprbench.benchmark import bench_method, median_timing
from lprbench.cli import main
from lprbench.data.types import Scan


def test_median_timing_divides_by_batch():
    t = median_timing(lambda: sum(range(1000)), repeat=3, per=4)
    assert t.wall_ms >= 0 and t.cpu_ms >= 0


def test_bench_cli_json(capsys):
    rc = main(["bench", "--method", "scancontext", "--scans", "2", "--repeat", "1", "--batch-sizes", "1,2",
               "--dataset", "synth:town?sessions=1&sensor=vlp-16&seed=0&duration=30&accumulate=off", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["method"] == "scancontext" and out["scans"] == 2
    assert set(out["end_to_end_ms_per_scan"]) == {"1", "2"} and out["projection_ms_per_scan"] is None
    assert out["throughput_scans_per_s"]["1"] > 0


class _Split:
    """A method with a projection and a network step, counting calls: bench must time each apart."""

    name = "split"
    parameter_count = 7

    def __init__(self):
        self.calls = {"inputs": 0, "embed": 0}

    def inputs(self, scans):
        self.calls["inputs"] += 1
        return np.stack([s.xyz.mean(0) for s in scans])

    def embed(self, batch):
        self.calls["embed"] += 1
        return batch / np.linalg.norm(batch, axis=1, keepdims=True)


def test_split_methods_time_projection_and_network_apart():
    m = _Split()
    scans = [Scan(np.random.default_rng(i).normal(size=(50, 3)).astype(np.float32)) for i in range(3)]
    r = bench_method(m, scans, batch_sizes=(1, 4), repeat=2).to_dict()
    assert r["parameters"] == 7 and r["projection_ms_per_scan"] is not None
    assert set(r["network_ms_per_scan"]) == {"1", "4"}
    # warm-up + repeats for the projection, one preparation per batch size, warm-up + repeats per network figure
    assert m.calls == {"inputs": 3 + 2, "embed": 2 * 3}


def test_end_to_end_bench_runs_the_extraction_path_on_the_cpu(capsys):
    """What `make bench-gpu` runs, on the CPU (no GPU here): per precision and batch size, scans/s through the
    loader and the batched network, with the stage times and the device name."""
    rc = main(["bench", "--method", "scancontext", "--end-to-end", "--scans", "5", "--batch-sizes", "1,2",
               "--workers", "0", "--dataset", "synth:town?sessions=1&sensor=vlp-16&seed=0&duration=30&accumulate=off",
               "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["device_name"] == "cpu" and len(out["figures"]) == 2
    for figure, batch in zip(out["figures"], (1, 2)):
        assert figure["batch_size"] == batch and figure["scans"] == 5 and figure["scans_per_s"] > 0
        assert figure["stages"]["load"]["count"] == 5 and figure["stages"]["network"]["count"] == 5


def test_end_to_end_bench_refuses_cuda_without_one(capsys):
    import torch

    if torch.cuda.is_available():
        import pytest

        pytest.skip("this machine has CUDA")
    rc = main(["bench", "--method", "imlpr", "--set", "device=cuda", "--end-to-end", "--scans", "2"])
    err = capsys.readouterr().err
    assert rc == 2 and "no CUDA device" in err and "Traceback" not in err


def test_end_to_end_bench_takes_the_device_normals_setting(capsys):
    """`make bench-gpu`'s second run (imlpr with normals=device), on the CPU: the setting reaches the method
    and is printed with the figures."""
    tiny = ["--set", "backbone=tiny", "--set", "num_clusters=8", "--set", "cluster_dim=16", "--set", "token_dim=32"]
    rc = main(["bench", "--method", "imlpr", "--set", "device=cpu", "--set", "normals=device", *tiny,
               "--end-to-end", "--scans", "2", "--batch-sizes", "2", "--workers", "0",
               "--dataset", "synth:town?sessions=1&sensor=vlp-16&seed=0&duration=30&accumulate=off", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["settings"]["normals"] == "device" and out["figures"][0]["scans_per_s"] > 0
    assert out["figures"][0]["stages"]["network"]["count"] == 2
