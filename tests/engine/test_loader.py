"""Overlapped extraction (lprbench.loader): worker processes give the serial descriptors, errors in workers reach
the user as themselves, and the yaw sweep's angles are extracted in one pass with one cache entry per angle."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
import pytest
from engine_worlds import ToyL2, small_dataset

from lprbench.cache import Cache, cache_key
from lprbench.errors import DataError
from lprbench.extract import extract, extract_rotations
from lprbench.loader import Stages
from lprbench.methods.registry import create_method
from lprbench.views.yaw import rotate_scan


@pytest.fixture(scope="module")
def dataset():
    return small_dataset(sessions=2, samples=7)


def overlap_transformer():
    # angle-mode preset: the engine's scans carry no ring field
    return create_method("overlaptransformer", {"preset": "helipr-ouster-accumulated", "batch_size": "3",
                                                "weights": "random"})


def test_workers_give_the_serial_descriptors(dataset, tmp_path):
    method = overlap_transformer()
    serial_stages, worker_stages = Stages(), Stages()
    serial = extract(method, dataset, cache=Cache(tmp_path / "a"), chunk_rows=5, progress=False, workers=0,
                     stages=serial_stages)
    # one worker: a process start costs seconds here; what two would change is only the order of completion
    overlapped = extract(method, dataset, cache=Cache(tmp_path / "b"), chunk_rows=5, progress=False, workers=1,
                         stages=worker_stages)
    np.testing.assert_array_equal(np.asarray(serial.descriptors), np.asarray(overlapped.descriptors))
    for stages in (serial_stages, worker_stages):
        assert stages.counts["load"] == stages.counts["project"] == 14
        assert stages.counts["network"] == 14 and stages.seconds["project"] > 0


@pytest.mark.parametrize("make", [overlap_transformer, lambda: create_method("scancontext")])
def test_prepare_then_finish_equals_describe_on_the_same_batches(dataset, tmp_path, make):
    method = make()
    serial = extract(method, dataset, cache=Cache(tmp_path), chunk_rows=5, progress=False, workers=0)
    frames = dataset.frames[0]
    for rows in (range(0, 3), range(3, 5), range(5, 7)):  # batches of 3 within chunks of 5
        batch = [frames.load(k) for k in rows]
        np.testing.assert_array_equal(method.describe(batch), np.asarray(serial.descriptors[rows.start:rows.stop]))


class BrokenFrames:
    """Frames whose third sample is a bad file."""

    def __init__(self, frames):
        self.inner = frames

    def __getattr__(self, name):
        if name == "inner":  # while unpickling in a worker
            raise AttributeError(name)
        return getattr(self.inner, name)

    def __len__(self):
        return len(self.inner)

    def load(self, k):
        if k == 2:
            raise DataError("/data/s0/0002.bin", "size 1234 B is not a whole number of 26-byte records",
                            offset=1222)
        return self.inner.load(k)


def test_an_expected_error_in_a_worker_is_raised_as_itself(dataset, tmp_path):
    broken = small_dataset(sessions=1, samples=5)
    broken.frames = [BrokenFrames(broken.frames[0])]
    with pytest.raises(DataError, match=r"0002\.bin, byte offset 1222: size 1234 B") as caught:
        extract(ToyL2(), broken, cache=Cache(tmp_path), progress=False, workers=1)
    assert caught.value.path == "/data/s0/0002.bin"


class CountingToy(ToyL2):
    """ToyL2 that counts prepare_yawed calls and the angles asked for (in-process only: workers=0)."""

    def __init__(self, config=None):
        super().__init__(config)
        self.yawed = []

    def prepare_yawed(self, scan, angles_deg):
        self.yawed.append(tuple(angles_deg))
        return super().prepare_yawed(scan, angles_deg)


def test_rotations_are_extracted_in_one_pass_one_entry_per_angle(dataset, tmp_path):
    cache = Cache(tmp_path)
    first = CountingToy()
    sets = extract_rotations(first, dataset, [30.0, 200.0], cache=cache, progress=False)
    assert first.yawed == [(30.0, 200.0)] * 14  # each scan loaded and prepared once, at both angles
    for angle, result in sets.items():
        assert result.schema["preprocessing"] == {"rotation_deg": angle}
        assert result.schema["key"] == cache_key(first.fingerprint(), {"rotation_deg": angle}, dataset.hash)[0]
        alone = extract(ToyL2(), dataset, cache=Cache(tmp_path / f"alone{angle:g}"), rotation_deg=angle,
                        progress=False)
        np.testing.assert_array_equal(np.asarray(result.descriptors), np.asarray(alone.descriptors))
        # the rotation is the sweep's: the scans turned by rotate_scan, then described
        scans = [rotate_scan(dataset.frames[1].load(k), angle) for k in range(7)]
        np.testing.assert_array_equal(ToyL2().describe(scans), np.asarray(result.descriptors[7:]))
    again = CountingToy()
    extract_rotations(again, dataset, [30.0, 200.0, 75.0], cache=cache, progress=False)
    assert again.yawed == [(75.0,)] * 14  # the cached angles are reused, only the new one is extracted


def test_run_records_the_stage_times_in_config_and_log(tmp_path):
    import json

    from lprbench import pipeline
    from lprbench.protocols.registry import create_protocol

    protocol = create_protocol("yaw_sweep", {"angles_deg": "0,45,90"})
    dataset = small_dataset(sessions=2, samples=30)
    folder = pipeline.run(ToyL2(), protocol, dataset, out=tmp_path / "out", cache=Cache(tmp_path / "c"),
                          progress=False, echo=lambda *_: None, workers=0)
    stages = json.loads((folder / "config.json").read_text())["stages"]
    assert stages["workers"] == 0
    assert stages["load"]["count"] == 60 * 2  # unrotated, then both angles in one pass
    assert stages["network"]["count"] == 60 * 3
    assert stages["search"]["count"] >= 6 and stages["scoring"]["count"] == 6  # 2 ordered pairs x 3 angles
    assert all(stages[s]["seconds"] >= 0 for s in ("load", "project", "network", "search", "scoring"))
    log = (folder / "run.log").read_text()
    assert "stage times (0 loader workers): load" in log and "scoring" in log


def test_rotations_in_workers_give_the_serial_descriptors(dataset, tmp_path):
    # range images of several angles cross from the worker as one shared-memory tensor (loader._Shared)
    method = overlap_transformer()
    serial = extract_rotations(method, dataset, [30.0, 200.0], cache=Cache(tmp_path / "a"), progress=False,
                               workers=0)
    overlapped = extract_rotations(method, dataset, [30.0, 200.0], cache=Cache(tmp_path / "b"), progress=False,
                                   workers=1)
    for angle in (30.0, 200.0):
        np.testing.assert_array_equal(np.asarray(serial[angle].descriptors),
                                      np.asarray(overlapped[angle].descriptors))


def test_worker_results_cross_as_one_tensor_only_when_they_can(monkeypatch):
    import torch.utils.data

    from lprbench import loader

    images = [np.random.default_rng(i).normal(size=(4, 6, 3)).astype(np.float32) for i in range(3)]
    assert loader._shared(images) is images  # in the main process nothing crosses a pipe
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: type("Info", (), {"num_workers": 2})())
    packed = loader._shared(images)
    assert isinstance(packed, loader._Shared)
    back = packed.arrays()
    assert len(back) == 3 and all(b.dtype == np.float32 and b.shape == (4, 6, 3) for b in back)
    for b, a in zip(back, images):
        np.testing.assert_array_equal(b, a)
    for unchanged in ([images[0], images[0][:2]], [images[0], "a scan"], [np.array(["text"])], []):
        assert loader._shared(unchanged) is unchanged  # shapes differ, not arrays, no torch dtype, nothing
    monkeypatch.setattr(loader, "_room_in_shared_memory", lambda nbytes: False)
    assert loader._shared(images) is images  # /dev/shm too small: pickled as before


@dataclasses.dataclass
class Points:
    xyz: np.ndarray
    loader_arrays: ClassVar[tuple] = ("xyz",)


@dataclasses.dataclass
class Image:
    image: np.ndarray
    pixel: np.ndarray
    points: Points
    label: str
    loader_arrays: ClassVar[tuple] = ("image", "pixel", "points")


def test_objects_naming_their_arrays_cross_in_one_byte_tensor(monkeypatch):
    """Prepared objects with `loader_arrays` (ImLPR's images with the normal channel left to the device) cross
    as one shared-memory byte tensor: their arrays come back bit for bit in dtype and shape, and an object two
    of them share (the yaw sweep's points) comes back as one object, sent once."""
    import pickle
    from multiprocessing.reduction import ForkingPickler

    import torch.utils.data

    from lprbench import loader

    rng = np.random.default_rng(0)
    points = Points(rng.normal(size=(101, 3)).astype(np.float32))
    items = [Image(rng.normal(size=(4, 6, 3)).astype(np.float32), np.arange(101, dtype=np.int32) * (a + 1),
                   points, f"angle {a}") for a in range(3)]
    assert loader._shared(items) is items  # in the main process nothing crosses a pipe
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: type("Info", (), {"num_workers": 2})())
    packed = loader._shared(items)
    assert isinstance(packed, loader._Packed) and packed.buffer.dtype == torch.uint8
    assert packed.buffer.numel() < 3 * (4 * 6 * 3 * 4 + 101 * 4) + 101 * 3 * 4 + 16 * 7  # the points once
    back = pickle.loads(ForkingPickler.dumps(packed)).unpacked()  # as the worker's queue sends it
    assert back[0].points is back[1].points is back[2].points
    for b, a in zip(back, items):
        assert b.label == a.label and (b.image.dtype, b.pixel.dtype) == (np.float32, np.int32)
        np.testing.assert_array_equal(b.image, a.image)
        np.testing.assert_array_equal(b.pixel, a.pixel)
        np.testing.assert_array_equal(b.points.xyz, points.xyz)
    assert isinstance(items[0].image, np.ndarray) and items[0].points is points  # the worker's own untouched
    assert loader._shared([items[0], "a scan"])[1] == "a scan"  # not every item names its arrays: pickled
    monkeypatch.setattr(loader, "_room_in_shared_memory", lambda nbytes: False)
    assert loader._shared(items) is items  # /dev/shm too small: pickled as before


def test_device_normals_in_workers_give_the_serial_descriptors(dataset, tmp_path):
    """ImLPR with normals=device, the yaw sweep's angles prepared in a worker and sent packed: the descriptors
    of workers=0."""
    method = create_method("imlpr", {"preset": "helipr-ouster-accumulated", "channels": "range,normal",
                                     "normals": "device", "weights": "random",
                                     "backbone": "tiny", "num_clusters": "8", "cluster_dim": "16",
                                     "token_dim": "32", "batch_size": "3"})
    small = small_dataset(sessions=1, samples=4)
    serial = extract_rotations(method, small, [30.0, 200.0], cache=Cache(tmp_path / "a"), progress=False, workers=0)
    overlapped = extract_rotations(method, small, [30.0, 200.0], cache=Cache(tmp_path / "b"), progress=False,
                                   workers=1)
    for angle in (30.0, 200.0):
        np.testing.assert_array_equal(np.asarray(serial[angle].descriptors), np.asarray(overlapped[angle].descriptors))
