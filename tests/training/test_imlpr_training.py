"""ImLPR's training task inside the shared trainer, on the ray-cast courtyard (fast) with a tiny backbone."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lprbench.methods.imlpr.training import TrainConfig, build_task, choose_scan_pairs, mining_fov
from lprbench.methods.registry import create_method
from lprbench.training.samples import TrainingSet
from lprbench.training.task import Batch, TrainingTask
from lprbench.training.trainer import TrainerConfig, train
from lprbench.views.range_image import pad_wrap, preset

from training_scene import CourtyardDataset, courtyard_projection

TINY = {"backbone": "tiny", "num_clusters": "16", "cluster_dim": "16", "token_dim": "32", "device": "cpu"}


def test_scan_pairs_nearest_first_each_row_once_per_role():
    positions = np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0], [5.5, 0, 0], [0.2, 0, 0], [30, 0, 0]], float)
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    pos = (d <= 10) & ~np.eye(6, dtype=bool)
    batch = Batch(0, 0, np.arange(6), pos, d > 30, (0, 0, 0))
    pairs = choose_scan_pairs(batch, positions, 216)
    # candidate (a < b) pairs by distance: (0,4) 0.2, (2,3) 0.5, (1,4) 0.8, (0,1) 1, ... (a first-role, b second)
    assert pairs[0].tolist() == [0, 4] and pairs[1].tolist() == [2, 3]
    firsts, seconds = pairs[:, 0].tolist(), pairs[:, 1].tolist()
    assert len(set(firsts)) == len(firsts) and len(set(seconds)) == len(seconds)
    assert all(pos[a, b] and a < b for a, b in pairs)
    dist = d[pairs[:, 0], pairs[:, 1]]
    assert (np.diff(dist) >= 0).all()
    assert len(choose_scan_pairs(batch, positions, 2)) == 2
    assert 5 not in pairs  # no positive


def test_mining_grid_per_preset():
    assert mining_fov(preset("helipr-ouster"), "os2-128") == (11.5, -10.1)  # the released constants
    up, down = mining_fov(preset("mulran"), "os1-64")
    rows = preset("mulran").rows
    last = up + (down - up) * (rows - 1) / rows  # the endpoint-free grid's last row
    assert up == pytest.approx(16.611) and last == pytest.approx(-16.611)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("imlpr-train")
    data = TrainingSet([CourtyardDataset(k=6)])
    method = create_method("imlpr", TINY, weights="random", seed=0)
    task = build_task(method, data, TrainConfig(mining="corrected", cache=str(out / "cache")),
                      torch.device("cpu"), project=courtyard_projection)
    assert isinstance(task, TrainingTask)
    initial = {k: v.clone() for k, v in task.network.state_dict().items()}
    summary = train(task, data, TrainerConfig(epochs=1, batch_size=8, chunk=4, recipe="paper", max_batches=1),
                    out)
    return out, data, task, initial, summary


def test_a_training_step_uses_both_losses_and_moves_the_weights(trained):
    out, data, task, initial, summary = trained
    row = json.loads((out / "log.jsonl").read_text().splitlines()[0])
    assert row["scan_pairs"] >= 2 and row["patch_positives"] > 50 and row["patch_image_pairs"] >= 2
    assert row["loss"] == pytest.approx(row["tsap"] + 2.0 * row["patch_infonce"], rel=1e-5)
    assert row["patch_infonce"] > 0
    changed = [k for k, v in task.network.state_dict().items() if not torch.equal(v, initial[k])]
    assert any(k.startswith("pooling.") for k in changed) and any("multi_conv_adapters" in k for k in changed)
    recorded = json.loads((out / "train_config.json").read_text())
    assert recorded["task"]["training"]["mining"] == "corrected"
    assert recorded["task"]["mining"]["helipr-ouster"]["fov_up_deg"] == 11.5


def test_relative_poses_are_cached_on_disk_and_reused(trained):
    out, data, task, _, _ = trained
    files = list((out / "cache" / "relpose").rglob("*_*.npy"))
    assert len(files) == task.relposes.misses > 0
    # a fresh task on the same data finds them: no new ICP
    method = create_method("imlpr", TINY, weights="random", seed=0)
    again = build_task(method, data, TrainConfig(mining="corrected", cache=str(out / "cache")),
                       torch.device("cpu"), project=courtyard_projection)
    i, j = (int(v) for v in files[0].stem.split("_"))
    assert np.array_equal(again.relposes.get(i, j), np.load(files[0]))
    assert np.allclose(again.relposes.get(j, i), np.linalg.inv(np.load(files[0])))


def test_model_file_is_what_the_method_loads(trained):
    out, data, task, _, _ = trained
    loaded = create_method("imlpr", TINY, weights=str(out / "model.pth"))
    image = pad_wrap(task.images[0], 28)[None]
    task.network.eval()
    with torch.no_grad():
        expected = task.network(torch.from_numpy(np.ascontiguousarray(image.transpose(0, 3, 1, 2)) / 255.0))[1]
    assert np.allclose(loaded.describe_images(image), expected.numpy(), atol=1e-6)
    checkpoint = torch.load(out / "checkpoint_epoch1.pth", weights_only=True)
    assert checkpoint["imlpr_config"]["backbone"] == "tiny"


def test_per_batch_relative_pose_mode_with_released_mining(trained):
    out, data, _, _, _ = trained
    method = create_method("imlpr", TINY, weights="random", seed=0)
    # the same cache folder: the range images are reused; this mode caches no relative pose
    task = build_task(method, data, TrainConfig(relpose="per-batch", patch_scan_pairs=3, cache=str(out / "cache")),
                      torch.device("cpu"), project=courtyard_projection)
    places = data.places()
    idx = np.array([0, 1, 6, 7])  # two places, each seen on both laps
    positives, negatives = places.masks(idx)
    plan = task.prepare(Batch(0, 0, idx, positives, negatives, (1, 2, 3)))
    # nearest first, a row once per role: the two same-place pairs; (0, 1) and (2, 3) would reuse a role
    assert plan.scan_pairs.tolist() == [[0, 2], [1, 3]]
    halves = task.targets(plan, 0, 2) + task.targets(plan, 1, 2)  # parts of a distributed run
    assert sorted(k for k, _ in halves) == [0, 1]
    assert sum(len(v) for _, v in halves) > 0
    assert task.relposes.misses == 0


def test_a_step_on_one_batch_lowers_its_loss(trained):
    """The whole ImLPR objective (TSAP + 2 Patch-InfoNCE through the staged backward) descends: one AdamW step
    on a fixed batch (augmentation and mined patches fixed) lowers that batch's loss and both its terms."""
    from lprbench.training.staged import staged_step

    _, data, task, _, _ = trained
    idx = np.array([0, 6, 3, 9])  # two places 38 m apart (negatives of each other), each seen on both laps
    positives, negatives = data.places().masks(idx)
    assert negatives[0, 2] and positives[0, 1]
    plan = task.prepare(Batch(0, 0, idx, positives, negatives, (7, 0, 0)))
    inputs, targets = task.inputs(plan, 0, len(idx)), task.targets(plan, 0, 1)
    network = task.network.train()
    optimizer = torch.optim.AdamW([p for p in network.parameters() if p.requires_grad], lr=1e-3)

    def loss_fn(outputs):
        return task.loss(outputs, plan, targets, torch.Generator().manual_seed(0))

    losses = []
    for _ in range(2):
        optimizer.zero_grad(set_to_none=True)
        value, terms = staged_step(network, inputs, loss_fn, chunk=4)
        losses.append((value, terms["tsap"], terms["patch_infonce"]))
        optimizer.step()
    (before, tsap0, patch0), (after, tsap1, patch1) = losses
    assert tsap0 > 0.05 and after < before - 0.1 and tsap1 < tsap0 and patch1 < patch0, losses
