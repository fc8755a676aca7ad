"""Fixtures of the baseline tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Run these tests with one intra-op thread, restoring the setting after each test. The networks' small
    convolutions gain nothing from a second thread, and on a shared 2-core machine two spinning OpenMP
    threads per process made a ResNet forward 9 times slower (1.49 s against 0.16 s, measured)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
