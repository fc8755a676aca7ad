"""The range image's normal channel finished on a torch device (here the CPU) against range_image itself."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import torch
from views_reference import read_ouster

import lprbench.views.normal_ratio_torch as normal_ratio_torch
from lprbench.data.types import Scan
from lprbench.views.deferred_normals import defer_normals, defer_normals_yawed
from lprbench.views.range_image import preset, range_image
from lprbench.views.resize import resize_matrix
from lprbench.views.yaw import yawed_range_images


@pytest.fixture(scope="module")
def part(real_scan_path) -> Scan:
    """An eighth of the real scan (15k points, its rings), with the fields every preset reads."""
    rec = read_ouster(real_scan_path)[::8]
    return Scan(np.stack([rec["x"], rec["y"], rec["z"]], 1),
                {"reflectivity": rec["reflectivity"].astype(np.float32), "intensity": rec["intensity"],
                 "ring": rec["ring"]}, format="helipr-ouster")


@pytest.mark.parametrize("rows_in, method", [(128, "area"), (64, "linear"), (16, "linear")])
def test_resize_matrix_is_opencv_resize(rows_in, method):
    rng = np.random.default_rng(rows_in)
    image = rng.uniform(0, 255, (rows_in, 300)).astype(np.float32)
    image[rng.uniform(size=image.shape) < 0.3] = 0  # empty pixels
    interpolation = {"area": cv2.INTER_AREA, "linear": cv2.INTER_LINEAR}[method]
    want = cv2.resize(image, (300, 126), interpolation=interpolation)
    matrix = resize_matrix(rows_in, 126, method)
    assert matrix.shape == (126, rows_in) and matrix.dtype == np.float32
    np.testing.assert_allclose(matrix @ image, want, rtol=0, atol=1e-4)
    np.testing.assert_allclose((torch.from_numpy(matrix) @ torch.from_numpy(image)).numpy(), want, rtol=0, atol=1e-4)


@pytest.mark.parametrize("name", ["helipr-ouster", "mulran", "helipr-livox"])  # area, linear, no resize
def test_deferred_channel_equals_range_image(part, name):
    config = preset(name)
    scan = part if name != "mulran" else Scan(part.xyz, {**part.fields, "ring": part.fields["ring"] // 2},
                                              format="mulran")
    want = range_image(scan, config)
    image, layer = defer_normals(scan, config)
    normal = config.channels.index("normal")
    others = [i for i in range(len(config.channels)) if i != normal]
    np.testing.assert_array_equal(image[..., others], want[..., others])  # final as the workers send them
    assert (image[..., normal] == 0).all()
    got = layer.on("cpu")
    assert got.dtype == torch.float32 and tuple(got.shape) == want.shape[:2]
    np.testing.assert_allclose(got.numpy(), want[..., normal], rtol=0, atol=1e-3)


def test_yaw_angles_share_one_normal_ratio(part, monkeypatch):
    config = preset("helipr-ouster")
    calls = []
    original = normal_ratio_torch.singular_value_ratio_torch
    monkeypatch.setattr(normal_ratio_torch, "singular_value_ratio_torch",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    angles = [7.3, 123.45, -58.1]
    deferred = defer_normals_yawed(part, config, angles)
    # as a loader worker sends them: one pickle of the job's list keeps the sharing, without computed values
    deferred = pickle.loads(pickle.dumps(deferred))
    assert all(layer.normals is deferred[0][1].normals for _, layer in deferred)
    normal = config.channels.index("normal")
    for (image, layer), want in zip(deferred, yawed_range_images(part, config, angles)):
        np.testing.assert_array_equal(image[..., :normal], want[..., :normal])
        np.testing.assert_allclose(layer.on("cpu").numpy(), want[..., normal], rtol=0, atol=1e-3)
    assert len(calls) == 1


def test_refuses_a_config_without_an_exact_normal_channel(part):
    with pytest.raises(ValueError, match="no exact normal-ratio channel"):
        defer_normals(part, preset("helipr-ouster").__class__(channels=("range",)))
