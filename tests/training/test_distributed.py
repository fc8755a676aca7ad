"""The distributed path (gloo, 2 CPU processes) gives the single-process gradients of the same global batch."""

from __future__ import annotations

import json

import pytest
import torch
import torch.multiprocessing as mp

from lprbench.training.distributed import Context, shard_bounds
from lprbench.training.staged import staged_step

from training_toy import ToyNet, coupled_loss, distributed_worker, toy_batch, train_toy


def test_shard_bounds_cover_the_batch():
    for total in (4, 7, 2048):
        for world in (1, 2, 3):
            bounds = [shard_bounds(total, r, world) for r in range(world)]
            assert bounds[0][0] == 0 and bounds[-1][1] == total
            assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))
            assert max(b - a for a, b in bounds) - min(b - a for a, b in bounds) <= 1


def test_two_gloo_processes_match_single_process(tmp_path):
    n, chunk = 11, 3  # uneven shards (5 + 6 rows), several chunks per process
    mp.spawn(distributed_worker, args=(2, str(tmp_path / "init"), str(tmp_path), n, chunk), nprocs=2, join=True)
    results = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]

    torch.manual_seed(0)
    network = ToyNet().double()
    x, pos, neg, pairs = toy_batch(n)
    value, _ = staged_step(network, x, lambda o: coupled_loss(o, pos, neg, pairs), chunk)
    expected = {k: p.grad for k, p in network.named_parameters()}

    assert results[0]["rows"] == (0, n // 2) and results[1]["rows"] == (n // 2, n)
    # several chunks per process, yet each gradient bucket is all-reduced once: one sync per batch
    assert n // 2 > chunk
    for result in results:
        assert result["bucket_syncs"] and sorted(result["bucket_syncs"]) == sorted(set(result["bucket_syncs"]))
    for result in results:
        assert result["loss"] == pytest.approx(value, abs=1e-12)
        for name, g in expected.items():
            assert torch.allclose(result["grads"][name], g, atol=1e-12), name

    # the whole trainer on 2 processes (batch 10, chunks of 2 per process) equals the single-process run
    single = train_toy(tmp_path / "one")
    two = torch.load(tmp_path / "run" / "model.pth", weights_only=True)["state_dict"]
    for name, weights in single.network.state_dict().items():
        assert torch.allclose(two[name], weights, atol=1e-5), name
    a = json.loads((tmp_path / "one" / "train_config.json").read_text())
    b = json.loads((tmp_path / "run" / "train_config.json").read_text())
    assert a["processes"] == 1 and b["processes"] == 2
    assert {k: v for k, v in a.items() if k != "processes"} == {k: v for k, v in b.items() if k != "processes"}


def test_single_process_context_is_a_no_op():
    ctx = Context()
    shard = ctx.shard(8)
    assert (shard.start, shard.stop, shard.world, shard.gather) == (0, 8, 1, None)
    assert ctx.gather_objects([1, 2]) == [1, 2]
    net = ToyNet()
    assert ctx.wrap(net) is net
