"""The training loop: files, log, checkpoints, and a resume that continues exactly like the uninterrupted run."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from lprbench.errors import UsageError
from lprbench.training.samples import TrainingSet
from lprbench.training.task import TrainingTask
from lprbench.training.trainer import TrainerConfig, train

from training_toy import ToyDataset, ToyTask

CONFIG = dict(batch_size=8, chunk=3, recipe="paper", lr=1e-2, max_batches=3, seed=5)


def run(out, epochs, resume=False, dropout=0.3, fail_at=None, **overrides):
    data = TrainingSet([ToyDataset()])
    task = ToyTask(data, dropout, fail_at)
    assert isinstance(task, TrainingTask)
    summary = train(task, data, TrainerConfig(epochs=epochs, **{**CONFIG, **overrides}), out, resume=resume)
    return task, summary


def log_rows(out):
    return [{k: v for k, v in json.loads(line).items() if k != "seconds"}
            for line in (out / "log.jsonl").read_text().splitlines()]


def test_resume_continues_identically(tmp_path):
    straight, s1 = run(tmp_path / "a", 3)
    with pytest.raises(KeyboardInterrupt):  # interrupted in the middle of the third epoch
        run(tmp_path / "b", 3, fail_at=(2, 2))
    assert not (tmp_path / "b" / "checkpoint_epoch3.pth").exists()
    resumed, s2 = run(tmp_path / "b", 3, resume=True)
    assert s2["start_epoch"] == 2 and len(s2["epochs"]) == 1
    for (name, a), b in zip(straight.network.state_dict().items(), resumed.network.state_dict().values()):
        assert torch.equal(a, b), name
    assert log_rows(tmp_path / "a") == log_rows(tmp_path / "b")
    epochs = list(csv.DictReader((tmp_path / "b" / "epochs.csv").read_text().splitlines()))
    assert [int(r["epoch"]) for r in epochs] == [1, 2, 3]


def test_files_and_log(tmp_path):
    out = tmp_path / "run"
    task, summary = run(out, 2)
    for name in ("train_config.json", "log.jsonl", "epochs.csv", "checkpoint_epoch1.pth", "checkpoint_epoch2.pth",
                 "last.pth", "model.pth"):
        assert (out / name).is_file(), name
    rows = log_rows(out)
    assert len(rows) == 6 and {"loss", "tsap", "cross", "lr", "epoch", "step"} <= set(rows[0])
    assert rows[0]["loss"] == pytest.approx(rows[0]["tsap"] + 2 * rows[0]["cross"], rel=1e-6)
    model = torch.load(out / "model.pth", weights_only=True)
    assert model["toy_config"] == {"dropout": 0.3} and model["training"]["epoch"] == 2
    for k, v in task.network.state_dict().items():
        assert torch.equal(model["state_dict"][k], v)
    ckpt = torch.load(out / "checkpoint_epoch1.pth", weights_only=True)
    assert {"state_dict", "optimizer", "scheduler", "epoch", "config", "toy_config"} <= set(ckpt)
    recorded = json.loads((out / "train_config.json").read_text())
    assert recorded["trainer"]["recipe"] == "paper" and recorded["data"]["samples"] == 48
    assert recorded["task"] == {"toy": 1}
    # the parameters moved, and the optimiser stepped once per batch
    assert ckpt["optimizer"]["state"][0]["step"] == 3


def test_refuses_to_overwrite_and_to_resume_with_other_settings(tmp_path):
    run(tmp_path, 1)
    with pytest.raises(UsageError, match="--resume"):
        run(tmp_path, 1)
    with pytest.raises(UsageError, match="trainer.lr"):
        run(tmp_path, 2, resume=True, lr=3e-2)
    with pytest.raises(UsageError, match="no .*last.pth"):
        run(tmp_path / "empty", 1, resume=True)
