"""Multi-staged back-propagation gives the parameter gradients of one full-batch backward."""

from __future__ import annotations

import pytest
import torch

from lprbench.training.staged import staged_step

from training_toy import ToyNet, coupled_loss, toy_batch


def grads(model):
    return {n: p.grad.clone() for n, p in model.named_parameters()}


@pytest.mark.parametrize("chunk", [1, 3, 4, 10, 64])
def test_staged_equals_full_batch_backward(chunk):
    torch.manual_seed(0)
    model = ToyNet().double()
    x, pos, neg, pairs = toy_batch()
    loss_fn = lambda outs: coupled_loss(outs, pos, neg, pairs)  # noqa: E731

    model.zero_grad()
    full_loss, _ = loss_fn(model(x))
    full_loss.backward()
    expected = grads(model)

    model.zero_grad()
    value, stats = staged_step(model, x, loss_fn, chunk)
    assert value == pytest.approx(float(full_loss.detach()), abs=1e-12)
    assert set(stats) >= {"tsap", "cross"}
    for name, g in grads(model).items():
        assert torch.allclose(g, expected[name], atol=1e-12, rtol=1e-9), name
    assert any(g.abs().sum() > 0 for g in expected.values())


def test_random_layers_draw_the_same_masks_in_both_passes():
    # with dropout, the reference is the chunked forward with a graph under the same generator stream:
    # stage 3 must replay stage 1's masks, or the gradients would belong to other outputs
    model = ToyNet(dropout=0.5).double().train()
    x, pos, neg, pairs = toy_batch()
    loss_fn = lambda outs: coupled_loss(outs, pos, neg, pairs)  # noqa: E731
    chunk = 4

    torch.manual_seed(123)
    model.zero_grad()
    outs = [model(c) for c in x.split(chunk)]
    reference_loss, _ = loss_fn(tuple(torch.cat(o) for o in zip(*outs)))
    reference_loss.backward()
    expected = grads(model)
    after_reference = torch.rand(1)

    torch.manual_seed(123)
    model.zero_grad()
    value, _ = staged_step(model, x, loss_fn, chunk)
    assert value == pytest.approx(float(reference_loss.detach()), abs=1e-12)
    for name, g in grads(model).items():
        assert torch.allclose(g, expected[name], atol=1e-12), name
    # the caller's generator continues as after one forward pass
    assert torch.equal(torch.rand(1), after_reference)


def test_gradients_accumulate_only_through_outputs_that_get_one():
    model = ToyNet().double()
    x, pos, neg, pairs = toy_batch()

    def descriptor_only(outs):
        return coupled_loss(outs, pos, neg, pairs[:0])[0] * 0 + outs[1].sum(), {}

    model.zero_grad()
    staged_step(model, x, descriptor_only, 3)
    assert model.head.weight.grad is not None and model.head.weight.grad.abs().sum() > 0
