"""The range-image view (RIV) of ImLPR: a 126 x 1022 cylindrical image with three channels in [0, 255] —
reflectivity, range and normal ratio — rasterised as the authors' released generator
(preprocess/generate_riv_images.py) does.

Recipe (`range_image`):
  1. pixel of each point (`pixel_coordinates`): column u = floor(a / 2 pi * (W - 1)) with the azimuth
     a = atan2(y, x) wrapped to [0, 2 pi), so column 0 looks along +x and columns grow counter-clockwise
     (towards +y). The multiplier W - 1 = 1021 makes the angular period 1021 columns: column 1021 stays empty
     (up to float32 rounding of azimuths a hair below 0, which land on 2 pi) and a rotation of the cloud by
     2 pi j / 1021 rolls columns 0..1020 by j. Row v = the ring field ("ring" mode, clipped into
     [0, H0 - 1]) or, in "angle" mode, floor((fov_up - el) / (fov_up + fov_down + 1e-6) * (H0 - 1)) with the
     elevation el clipped (not dropped) to [-fov_down, fov_up] — so only elevations at or below -fov_down
     reach the last row. No point is dropped. Arithmetic in float32, in the released order of operations, so
     pixel assignments match the released code (float64 would move 2 of the 119,682 points of the real
     OS2-128 scan to a neighbouring column).
  2. channels, pooled per pixel: reflectivity (the maximum; the preset's intensity mapping), range
     clip(r, 0, R) / R * 255 (the minimum; pixels no point hits are 0, and so are pixels whose minimum is
     exactly 255, i.e. whose nearest point is at or beyond R) and normal ratio (the maximum;
     lprbench.views.normal_ratio).
  3. vertical resize from the H0 rasterised rows to 126 (OpenCV INTER_AREA for 128 rows, INTER_LINEAR for
     64; lprbench.views.resize). Empty pixels are averaged in as zeros.
Wrap padding for the network (`pad_wrap`) is a separate step: the last 28 columns in front, the first 28
after, 126 x 1078.

Frames and units: points in the sensor frame, metres; the image rows run from the top (highest beam) down.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lprbench.data.types import Scan
from lprbench.errors import UsageError, choices_message
from lprbench.views.normal_ratio import normal_ratio, normal_ratio_raster
from lprbench.views.resize import INTERPOLATIONS, resize_rows

CHANNELS = ("reflectivity", "range", "normal")  # the released order
MODES = ("ring", "angle")
NORMAL_METHODS = ("exact", "approx")
SOURCES = ("released", "lprbench")
WRAP_COLUMNS = 28

log = logging.getLogger("lprbench.views.range_image")


@dataclass(frozen=True)
class RangeImageConfig:
    """Every setting of a range image; `dataclasses.asdict` gives the record written beside results."""

    name: str = "custom"
    source: str = "lprbench"  # "released": the values of the authors' code; "lprbench": lprbench's own choice
    mode: str = "ring"  # "ring": row = ring field; "angle": row from the elevation over the vertical FOV
    raster_rows: int = 128  # H0, rows rasterised before the vertical resize
    rows: int = 126  # rows of the returned image
    resize: str | None = "area"  # OpenCV interpolation for raster_rows -> rows: "area" | "linear"
    width: int = 1022  # W; the azimuth period is W - 1 columns
    fov_up_deg: float = 16.0  # angle mode: elevation of row 0 (degrees)
    fov_down_deg: float = 16.0  # angle mode: magnitude of the lowest elevation (degrees below the horizon)
    flip_rows: bool = False  # row = H0 - 1 - row, for ring fields that count from the lowest beam
    max_range: float = 200.0  # R (m): range channel clip(r, 0, R) / R * 255
    intensity_field: str = "reflectivity"  # per-point field of the reflectivity channel
    intensity_low: float = 0.0
    intensity_high: float | None = None  # None: raw values as they are; else (clip(v, lo, hi) - lo) / (hi - lo) * 255
    intensity_invert: bool = False  # 255 - value, after scaling
    normal_k: int = 15
    normal_max_distance: float = 15.0  # m
    normal_method: str = "exact"  # "exact" | "approx" (lprbench.views.normal_ratio)
    normal_window: tuple[int, int] = (3, 1)  # approx only: (rows, columns) half-sizes of the neighbour window
    channels: tuple[str, ...] = CHANNELS  # any subset, in the order wanted

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "normal_window", tuple(int(n) for n in self.normal_window))
        for kind, value, valid in (("range-image source", self.source, SOURCES), ("range-image mode", self.mode, MODES),
                                   ("normal-ratio method", self.normal_method, NORMAL_METHODS)):
            if value not in valid:
                raise UsageError(choices_message(kind, value, valid))
        if not self.channels:
            raise UsageError("a range image needs at least one channel; valid: " + ", ".join(CHANNELS))
        for c in self.channels:
            if c not in CHANNELS:
                raise UsageError(choices_message("range-image channel", c, CHANNELS))
        if len(set(self.channels)) != len(self.channels):
            raise UsageError(f"range-image channels repeat: {', '.join(self.channels)}")
        if self.raster_rows < 1 or self.rows < 1 or self.width < 2:
            raise UsageError(f"range image needs raster_rows, rows >= 1 and width >= 2 "
                             f"(got {self.raster_rows}, {self.rows}, {self.width})")
        if self.resize is not None and self.resize not in INTERPOLATIONS:
            raise UsageError(choices_message("range-image resize", self.resize, INTERPOLATIONS))
        if self.raster_rows != self.rows and self.resize is None:
            raise UsageError(f"{self.raster_rows} rasterised rows -> {self.rows} rows needs resize "
                             f"{' or '.join(INTERPOLATIONS)}")
        if not self.max_range > 0:
            raise UsageError(f"max_range must be positive, got {self.max_range}")
        if self.mode == "angle" and not self.fov_up_deg + self.fov_down_deg > 0:
            raise UsageError(f"angle mode needs fov_up + fov_down > 0 (got {self.fov_up_deg}, {self.fov_down_deg})")
        if self.intensity_high is not None and not self.intensity_high > self.intensity_low:
            raise UsageError(f"intensity_high ({self.intensity_high}) must exceed intensity_low ({self.intensity_low})")
        if self.normal_k < 1 or not self.normal_max_distance > 0:
            raise UsageError(f"normal ratio needs k >= 1 and max_distance > 0 "
                             f"(got {self.normal_k}, {self.normal_max_distance})")
        rows, cols = self.normal_window
        if self.normal_method == "approx" and not (rows >= 0 and cols >= 0
                                                   and (2 * rows + 1) * (2 * cols + 1) - 1 >= self.normal_k):
            raise UsageError(f"normal_window {self.normal_window} holds fewer than k = {self.normal_k} neighbours")

    @property
    def period(self) -> int:
        """Columns per revolution: W - 1, the released column multiplier."""
        return self.width - 1


def preset(name: str) -> RangeImageConfig:
    """The named preset (lprbench.views.presets), e.g. "helipr-ouster" or "mulran-accumulated"."""
    # Imported here because the preset table itself is built from RangeImageConfig.
    from lprbench.views.presets import preset as _preset

    return _preset(name)


def range_image(scan: Scan, config: RangeImageConfig, *, point_normals: np.ndarray | None = None) -> np.ndarray:
    """The range image of one scan: (rows, width, len(channels)) float32 in [0, 255], unpadded, channels in
    config.channels order (the released order: reflectivity, range, normal).

    point_normals: the exact per-point normal ratio of the scan's finite points (`point_normal_ratio`), when
    already known — it is invariant to rigid motions, so the yaw sweep (lprbench.views.yaw) computes it once
    per scan and passes it for every rotation. Ignored by the approximate method, which depends on the raster."""
    return range_image_and_pixels(scan, config, point_normals=point_normals)[0]


def range_image_and_pixels(scan: Scan, config: RangeImageConfig, *, point_normals: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """`range_image`, and the raster pixel (row * width + column, before the resize) of each of the scan's
    finite points, (N,) int64: where lprbench.views.deferred_normals pools a channel computed elsewhere."""
    scan = finite_points(scan)
    xyz = np.asarray(scan.xyz, dtype=np.float32)
    rows, cols = pixel_coordinates(xyz, _ring_of(scan, config), config)
    pixel = rows * config.width + cols
    layers = []
    for channel in config.channels:
        if channel == "reflectivity":
            layers.append(_pool_max(pixel, intensity_values(scan, config), config))
        elif channel == "range":
            layers.append(_pool_range(pixel, range_values(xyz, config.max_range), config))
        elif config.normal_method == "exact":
            if point_normals is None:
                point_normals = normal_ratio(xyz, config.normal_k, config.normal_max_distance)
            elif len(point_normals) != len(xyz):
                raise ValueError(f"{len(point_normals)} point normal ratios for {len(xyz)} finite points")
            layers.append(_pool_max(pixel, point_normals, config))
        else:
            layers.append(_approximate_normal_layer(xyz, rows, cols, config))
    image = np.stack(layers, axis=-1)
    if config.raster_rows != config.rows:
        image = resize_rows(image, config.rows, config.resize)
    return image, pixel


def pad_wrap(image, columns: int = WRAP_COLUMNS):
    """Cylindrical padding: the last `columns` columns in front, the first `columns` after (axis 1).
    (126, 1022, C) -> (126, 1078, C) for the default 28. A numpy array or a torch tensor (the normal channel
    finished on a device, lprbench.views.deferred_normals), a new one of the same kind."""
    width = image.shape[1]
    if not 0 <= columns <= width:
        raise ValueError(f"cannot wrap {columns} columns of an image {width} columns wide")
    return image[:, np.r_[width - columns:width, 0:width, 0:columns]]


def pixel_coordinates(xyz: np.ndarray, ring: np.ndarray | None, config: RangeImageConfig
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Raster row (0..raster_rows-1) and column (0..width-1) of each point, (N,) int64 each."""
    xyz = np.asarray(xyz, dtype=np.float32)
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    two_pi = np.float32(2 * np.pi)
    azimuth = np.arctan2(y, x)
    azimuth = np.where(azimuth < 0, azimuth + two_pi, azimuth)
    cols = (azimuth / two_pi * np.float32(config.period)).astype(np.int64)  # <= W - 1: azimuth <= 2 pi
    last = config.raster_rows - 1
    if config.mode == "ring":
        rows = np.clip(np.asarray(ring).astype(np.int64), 0, last)
    else:
        up, down = np.float32(config.fov_up_deg), np.float32(config.fov_down_deg)
        elevation = np.degrees(np.arctan2(z, np.sqrt(x ** 2 + y ** 2)))
        elevation = np.clip(elevation, -down, up)
        total = np.float32(config.fov_up_deg + config.fov_down_deg + 1e-6)
        rows = np.clip((up - elevation) / total * np.float32(last), 0, last).astype(np.int64)
    if config.flip_rows:
        rows = last - rows
    return rows, cols


def intensity_values(scan: Scan, config: RangeImageConfig) -> np.ndarray:
    """Per-point reflectivity-channel values, (N,) float32, before pooling."""
    if config.intensity_field not in scan.fields:
        raise UsageError(f"range-image preset {config.name!r} reads the per-point field "
                         f"{config.intensity_field!r}, which this scan lacks (it has: "
                         f"{', '.join(scan.fields) or 'no fields'})")
    raw = np.asarray(scan.fields[config.intensity_field], dtype=np.float64)
    if config.intensity_high is None:
        values = raw
    else:
        lo, hi = config.intensity_low, config.intensity_high
        values = (np.clip(raw, lo, hi) - lo) / (hi - lo) * 255.0
    if config.intensity_invert:
        values = 255.0 - values
    return values.astype(np.float32)


def range_values(xyz: np.ndarray, max_range: float) -> np.ndarray:
    """clip(r, 0, R) / R * 255 per point, (N,) float32 (float32 arithmetic, as released)."""
    xyz = np.asarray(xyz, dtype=np.float32)
    r = np.sqrt(xyz[:, 0] ** 2 + xyz[:, 1] ** 2 + xyz[:, 2] ** 2)
    bound = np.float32(max_range)
    return np.clip(r, np.float32(0.0), bound) / bound * np.float32(255.0)


def _pool_max(pixel: np.ndarray, values: np.ndarray, config: RangeImageConfig) -> np.ndarray:
    image = np.zeros(config.raster_rows * config.width, np.float32)
    np.maximum.at(image, pixel, values)
    return image.reshape(config.raster_rows, config.width)


def _pool_range(pixel: np.ndarray, values: np.ndarray, config: RangeImageConfig) -> np.ndarray:
    # The released marker of "no point" is 255, so a nearest point at or beyond R reads as empty too.
    image = np.full(config.raster_rows * config.width, 255.0, np.float32)
    np.minimum.at(image, pixel, values)
    image[image == np.float32(255.0)] = 0.0
    return image.reshape(config.raster_rows, config.width)


def point_normal_ratio(scan: Scan, config: RangeImageConfig) -> np.ndarray | None:
    """The exact per-point normal ratio of the scan's finite points, as `range_image` pools it (None when the
    config has no normal channel or uses the approximate method)."""
    if "normal" not in config.channels or config.normal_method != "exact":
        return None
    xyz = np.asarray(finite_points(scan).xyz, dtype=np.float32)
    return normal_ratio(xyz, config.normal_k, config.normal_max_distance)


def _approximate_normal_layer(xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                              config: RangeImageConfig) -> np.ndarray:
    # Over one azimuth period (column W - 1 only ever holds float32 strays, left out).
    period = config.period
    inside = cols < period
    layer = np.zeros((config.raster_rows, config.width), np.float32)
    layer[:, :period] = normal_ratio_raster(xyz[inside], rows[inside], cols[inside], (config.raster_rows, period),
                                            config.normal_k, config.normal_max_distance, config.normal_window)
    return layer


def _ring_of(scan: Scan, config: RangeImageConfig) -> np.ndarray | None:
    if config.mode != "ring":
        return None
    if "ring" not in scan.fields:
        raise UsageError(f"range-image preset {config.name!r} takes rows from the ring field, which this scan "
                         "lacks; use an angle-mode preset (e.g. the -accumulated one)")
    return np.asarray(scan.fields["ring"])


def finite_points(scan: Scan) -> Scan:
    """The scan without points whose coordinates are not finite (they have no pixel); the dataset readers drop
    them already, with a warning naming the file."""
    finite = np.isfinite(scan.xyz).all(axis=1)
    if finite.all():
        return scan
    log.warning("range image: ignored %d point(s) with a NaN or inf coordinate", int((~finite).sum()))
    return scan.select(finite)
