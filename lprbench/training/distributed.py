"""Training on several processes (GPUs or CPU cores) with one global batch's objective.

Launch (one process per GPU; CUDA uses NCCL, the CPU gloo):
    torchrun --standalone --nproc_per_node=N --no-python \\
        lprbench train --distributed --method imlpr --dataset SPEC --out DIR [options as single-process]
Every process builds the same global batch (the sampler and the task's plan are functions of the seed), holds
rows [start, stop) of it (contiguous shards, sizes differing by at most one), and runs the staged backward on
them: stage-1 outputs (descriptors and local features) are all-gathered so each process computes the same
global loss (the TSAP ranking over all B embeddings, Patch-InfoNCE over all scan pairs); the task's mined
targets are computed in parts and gathered; stage 3 back-propagates the process's own rows under DDP's
`no_sync` except for the last chunk, so gradients are all-reduced once per batch. `--batch-size` is the global
batch and `--chunk` the per-process forward size. The result equals single-process training on the same
global batch (tests/training/test_distributed.py checks the gradients with gloo and 2 processes).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.distributed as dist

from lprbench.errors import UsageError

from .staged import Shard


def shard_bounds(total: int, rank: int, world: int) -> tuple[int, int]:
    """Rows [start, stop) of process `rank`: contiguous, sizes floor or ceil of total / world."""
    return rank * total // world, (rank + 1) * total // world


@dataclass
class Context:
    """Where this process stands: its rank among `world` processes and its device. world = 1: no collectives."""

    rank: int = 0
    world: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def main(self) -> bool:
        return self.rank == 0

    def shard(self, total: int) -> Shard:
        if self.world == 1:
            return Shard(0, total, total, 1, None)
        if total < self.world:
            raise UsageError(f"a batch of {total} samples cannot be split over {self.world} processes")
        start, stop = shard_bounds(total, self.rank, self.world)
        sizes = [shard_bounds(total, r, self.world) for r in range(self.world)]
        return Shard(start, stop, total, self.world, lambda t: gather_rows(t, [b - a for a, b in sizes]))

    def gather_objects(self, items: list) -> list:
        """Every process's list, concatenated in rank order."""
        if self.world == 1:
            return list(items)
        parts: list = [None] * self.world
        dist.all_gather_object(parts, list(items))
        return [item for part in parts for item in part]

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def wrap(self, network: torch.nn.Module) -> torch.nn.Module:
        """The module the staged backward runs: DDP across processes, the network itself on one."""
        if self.world == 1:
            return network
        device_ids = [self.device.index] if self.device.type == "cuda" else None
        # find_unused_parameters: the released freezing leaves some parameters without a gradient
        return torch.nn.parallel.DistributedDataParallel(network, device_ids=device_ids,
                                                         find_unused_parameters=True)


def local_context(device: torch.device | str | None = None) -> Context:
    """A single-process context on `device` (default: CUDA when present, else the CPU)."""
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return Context(0, 1, torch.device(device))


def gather_rows(local: torch.Tensor, sizes: list[int]) -> torch.Tensor:
    """Concatenate every process's `local` (sizes[r] rows each, same trailing shape) in rank order.

    all_gather needs equal shapes, so blocks are padded to the largest and trimmed."""
    rows = max(sizes)
    padded = local.new_zeros((rows, *local.shape[1:]))
    padded[:len(local)] = local
    blocks = [torch.empty_like(padded) for _ in sizes]
    dist.all_gather(blocks, padded.contiguous())
    return torch.cat([block[:n] for block, n in zip(blocks, sizes)])


def init_from_environment(device: str = "auto") -> Context:
    """Join the process group torchrun describes (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT).

    CUDA present (and device not cpu): one GPU per local rank and the NCCL backend; else gloo on the CPU."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        raise UsageError("--distributed needs torchrun's environment (RANK, WORLD_SIZE): launch with "
                         "torchrun --standalone --nproc_per_node=N --no-python lprbench train --distributed ...")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    use_cuda = torch.cuda.is_available() and device != "cpu"
    if use_cuda:
        torch.cuda.set_device(local_rank)
        dev = torch.device("cuda", local_rank)
    else:
        dev = torch.device("cpu")
    if not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo", rank=rank, world_size=world)
    return Context(rank, world, dev)


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
