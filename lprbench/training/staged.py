"""Multi-staged back-propagation: the gradient of a loss over one large batch, computed in memory of one chunk.

A listwise loss (Truncated Smooth-AP over 2048 samples) needs the whole batch's outputs at once, but the network
only fits a chunk (64) with its graph. So (Revaud et al. 2019, used by MinkLoc3Dv2 and ImLPR):
  1. every chunk is run without a graph; its outputs (descriptors, local features, ...) are kept;
  2. the loss is computed on the whole batch's outputs (detached leaves) and differentiated with respect to them;
  3. every chunk is run again with a graph and back-propagated with its rows of those output gradients.
Parameter gradients then equal one full-batch backward exactly (up to float summation order), because the
loss depends on the parameters only through the outputs. Each chunk's random state is restored for its second
run, so random layers (dropout, drop-path) draw the same masks twice. Layers that update running statistics in
the forward pass (batch norm) see each chunk twice; ImLPR has none.

Across processes (`Shard`, built by lprbench.training.distributed) each process holds rows [start, stop) of the
global batch: stage 1's outputs are all-gathered so that every process computes the same global loss, and
stage 3 back-propagates only its own rows, with gradient synchronisation deferred (DDP `no_sync`) to the last
chunk — one all-reduce per batch. DDP averages gradients over processes, so the output gradients are scaled by
the number of processes: the synchronised gradient is then the single-process one of the global batch.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Callable, Sequence

import torch

Outputs = tuple[torch.Tensor, ...]
LossFn = Callable[[Outputs], tuple[torch.Tensor, dict]]


@dataclass(frozen=True)
class Shard:
    """Rows [start, stop) of a global batch of `total` rows, held by one of `world` processes.

    `gather(local)` returns the global tensor (rows in global order) from every process's local rows."""

    start: int = 0
    stop: int | None = None
    total: int | None = None
    world: int = 1
    gather: Callable[[torch.Tensor], torch.Tensor] | None = None


def staged_step(model: torch.nn.Module, inputs: torch.Tensor, loss_fn: LossFn, chunk: int,
                shard: Shard | None = None) -> tuple[float, dict]:
    """Accumulate into `.grad` the parameter gradients of loss_fn(outputs of the global batch); return the loss
    value and loss_fn's statistics. `inputs` are this process's rows (all rows when single-process); the caller
    zeroes gradients before and steps the optimiser after. `model(x)` returns a tensor or a tuple of tensors
    whose first dimension is the batch."""
    shard = shard or Shard()
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    pieces = inputs.split(chunk)
    states = []
    stage1: list[Outputs] = []
    with torch.no_grad():
        for x in pieces:
            states.append(_rng_state(x.device))
            stage1.append(_as_tuple(model(x)))
    after = _rng_state(inputs.device)
    local = tuple(torch.cat([o[i] for o in stage1]) for i in range(len(stage1[0])))
    del stage1
    full = tuple(shard.gather(t) for t in local) if shard.gather is not None else local

    leaves = tuple(t.detach().requires_grad_(True) for t in full)
    with torch.enable_grad():
        loss, stats = loss_fn(leaves)
        grads = torch.autograd.grad(loss, leaves, allow_unused=True)
    del leaves, full, local
    stop = shard.stop if shard.stop is not None else len(inputs)
    grads = tuple(None if g is None else g[shard.start:stop] * shard.world for g in grads)

    sync_last = getattr(model, "no_sync", None)
    row = 0
    for n, (x, state) in enumerate(zip(pieces, states)):
        _set_rng_state(x.device, state)
        last = n == len(pieces) - 1
        context = sync_last() if (sync_last is not None and not last) else contextlib.nullcontext()
        with context, torch.enable_grad():
            outs = _as_tuple(model(x))
            pairs = [(o, g[row:row + len(x)]) for o, g in zip(outs, grads) if g is not None and o.requires_grad]
            if pairs:
                torch.autograd.backward([o for o, _ in pairs], [g for _, g in pairs])
            elif last and sync_last is not None:
                raise RuntimeError("the loss gives no gradient to this process's outputs: DDP cannot synchronise")
        row += len(x)
    _set_rng_state(inputs.device, after)
    return float(loss.detach()), stats


def _as_tuple(out) -> Outputs:
    if isinstance(out, torch.Tensor):
        return (out,)
    if isinstance(out, Sequence):
        return tuple(out)
    raise TypeError(f"the model must return a tensor or a tuple of tensors, got {type(out).__name__}")


def _rng_state(device: torch.device):
    cuda = torch.cuda.get_rng_state(device) if device.type == "cuda" else None
    return torch.get_rng_state(), cuda


def _set_rng_state(device: torch.device, state) -> None:
    cpu, cuda = state
    torch.set_rng_state(cpu)
    if cuda is not None:
        torch.cuda.set_rng_state(cuda, device)
