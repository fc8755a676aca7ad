"""The range image with its exact normal-ratio channel computed on a torch device (a GPU), apart from the rest.

Extraction projects scans in CPU worker processes (lprbench.loader) and runs the network on the device in the
main process. The exact normal ratio's k-NN is most of a projection's CPU time, so a model can leave that one
channel to the device:
  worker: `defer_normals(scan, config)` -> (image, NormalLayer): the range image with every channel final
          but the normal ratio, which is zero, and what that channel needs — the scan's finite float32 points
          and the raster pixel each lands in (`range_image_and_pixels`, the same pixels `range_image` pools).
  device: `NormalLayer.on(device)` -> the channel, (rows, width) float32: the per-point normal ratio
          (lprbench.views.normal_ratio_torch, equal to the NumPy path up to k-NN ties), max-pooled per pixel
          from 0 as `range_image` pools it, and resized to the output rows by the resize's own matrix
          (`resize_matrix`: OpenCV's INTER_AREA / INTER_LINEAR weights, equal to cv2.resize up to float32
          rounding).
The yaw sweep (`defer_normals_yawed`): the per-point ratio depends only on each point's k-NN set, which a
rotation keeps (lprbench.views.yaw), so every angle's NormalLayer shares one `PointNormals` of the unrotated
points, computed on the device once — for the first angle that asks — and reused by the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Sequence

import numpy as np

from lprbench.data.types import Scan
from lprbench.views.range_image import RangeImageConfig, finite_points, range_image_and_pixels
from lprbench.views.resize import resize_matrix


@dataclass
class PointNormals:
    """The exact normal ratio (0-255) of a scan's points (N, 3) float32, computed on a device on first use and
    kept there for later uses (not pickled: a worker sends the points, the main process computes)."""

    xyz: np.ndarray
    k: int
    max_distance: float
    _values: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    loader_arrays: ClassVar[tuple[str, ...]] = ("xyz",)  # what crosses from a loader worker in shared memory

    def on(self, device):
        """(N,) float32 tensor on `device`."""
        import torch

        from lprbench.views.normal_ratio_torch import log_scale_torch, singular_value_ratio_torch

        key = str(device)
        if key not in self._values:
            points = torch.tensor(self.xyz, device=device)  # a copy: the array may be read-only
            self._values[key] = log_scale_torch(singular_value_ratio_torch(points, self.k, self.max_distance))
        return self._values[key]

    def __getstate__(self):
        return {**self.__dict__, "_values": {}}


@dataclass
class NormalLayer:
    """What one range image's normal channel needs: its points' normal ratios, the raster pixel of each
    (row * width + column, (N,) int32: half the bytes a worker sends) and the raster's geometry."""

    normals: PointNormals
    pixel: np.ndarray
    raster_rows: int
    width: int
    rows: int
    resize: str | None
    loader_arrays: ClassVar[tuple[str, ...]] = ("pixel", "normals")

    def on(self, device):
        """The channel, (rows, width) float32 tensor on `device`."""
        import torch

        values = self.normals.on(device)
        pixel = torch.tensor(self.pixel, device=device).long()
        layer = torch.zeros(self.raster_rows * self.width, dtype=torch.float32, device=device)
        layer = layer.scatter_reduce_(0, pixel, values, reduce="amax").view(self.raster_rows, self.width)
        if self.raster_rows != self.rows:
            layer = _resize_matrix_on(self.raster_rows, self.rows, self.resize, device) @ layer
        return layer


def defer_normals(scan: Scan, config: RangeImageConfig) -> tuple[np.ndarray, NormalLayer]:
    """range_image(scan, config) with its (exact) normal channel left at zero, and that channel's NormalLayer."""
    scan = finite_points(scan)
    return _deferred(scan, config, _point_normals(scan, config))


def defer_normals_yawed(scan: Scan, config: RangeImageConfig, angles_deg: Sequence[float]
                        ) -> list[tuple[np.ndarray, NormalLayer]]:
    """defer_normals(rotate_scan(scan, a), config) for every angle a, the normal ratios shared (one k-NN)."""
    from lprbench.views.yaw import rotate_scan

    scan = finite_points(scan)
    normals = _point_normals(scan, config)
    return [_deferred(rotate_scan(scan, a), config, normals) for a in angles_deg]


def _point_normals(scan: Scan, config: RangeImageConfig) -> PointNormals:
    if "normal" not in config.channels or config.normal_method != "exact":
        raise ValueError(f"range-image config {config.name!r} has no exact normal-ratio channel to defer")
    return PointNormals(np.ascontiguousarray(scan.xyz, dtype=np.float32), config.normal_k, config.normal_max_distance)


def _deferred(scan: Scan, config: RangeImageConfig, normals: PointNormals) -> tuple[np.ndarray, NormalLayer]:
    image, pixel = range_image_and_pixels(scan, config, point_normals=np.zeros(len(scan.xyz), np.float32))
    return image, NormalLayer(normals, pixel.astype(np.int32), config.raster_rows, config.width, config.rows,
                              config.resize)


_MATRICES: dict[tuple, Any] = {}


def _resize_matrix_on(rows_in: int, rows: int, method: str, device):
    key = (rows_in, rows, method, str(device))
    if key not in _MATRICES:
        import torch

        _MATRICES[key] = torch.from_numpy(resize_matrix(rows_in, rows, method)).to(device)
    return _MATRICES[key]
