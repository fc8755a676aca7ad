"""The optimiser recipes and the released per-epoch learning-rate schedule."""

from __future__ import annotations

import math

import pytest
import torch

from lprbench.training.trainer import TrainerConfig, lr_factor, make_optimizer, make_scheduler


def released_factor(epoch, warmup=10, epochs=100, floor=0.1):
    # written from the reference: linear warm-up to cos-shaped c(10) (11/10 at epoch 10), then the cosine,
    # floored at 0.1
    c = lambda e: 0.5 * (1 + math.cos(math.pi * e / epochs))  # noqa: E731
    if epoch <= warmup:
        return c(warmup) * (epoch + 1) / warmup
    return max(c(epoch), floor)


def test_released_schedule_values():
    assert lr_factor(10, 100, 10, 0.1) == pytest.approx(1.0730, abs=1e-4)  # "1.074 at epoch 10"
    assert lr_factor(0, 100, 10, 0.1) == pytest.approx(0.09755, abs=1e-5)
    floored = [e for e in range(100) if lr_factor(e, 100, 10, 0.1) == 0.1]
    assert floored[0] == 80 and floored == list(range(80, 100))
    for e in range(100):
        assert lr_factor(e, 100, 10, 0.1) == pytest.approx(released_factor(e))


def run_schedule(config):
    p = torch.nn.Parameter(torch.zeros(1))
    opt = make_optimizer([p], config)
    sched = make_scheduler(opt, config)
    lrs = []
    for _ in range(config.epochs):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return opt, lrs


def test_recipes():
    opt, lrs = run_schedule(TrainerConfig(epochs=100))
    assert isinstance(opt, torch.optim.Adam) and not isinstance(opt, torch.optim.AdamW)
    assert opt.param_groups[0]["weight_decay"] == 0.0
    assert lrs[10] == pytest.approx(5e-5 * 1.0730, rel=1e-4)
    opt, lrs = run_schedule(TrainerConfig(epochs=20, recipe="paper"))
    assert isinstance(opt, torch.optim.AdamW)
    assert lrs[2] == pytest.approx(5e-4 * lr_factor(2, 20, 2, 0.1))  # warm-up = epochs / 10
    assert TrainerConfig(epochs=20, recipe="paper").record()["effective_warmup"] == 2


def test_no_warmup():
    assert lr_factor(0, 10, 0, 0.1) == 1.0
