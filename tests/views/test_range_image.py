"""The range-image view against the slow per-point reference (views_reference.py), on synthetic scans built
here and on the real OS2-128 scan."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from views_reference import (area_rows, linear_rows, normal_ratio_of, pixel_of, range_value, raster,
                             read_ouster)

from lprbench.data.types import Scan
from lprbench.errors import UsageError
from lprbench.views.range_image import (RangeImageConfig, pad_wrap, pixel_coordinates, preset, range_image)

README_EMPTY_FRACTION = 0.063  # shared/data/real/README.md: "6.3 % empty pixels in the range channel"


def synthetic_scan(seed: int = 0, rings: int = 128) -> Scan:
    """A small scan with the cases that matter: a wall, a ground patch and a pole (noisy, so that k-NN has no
    ties between different points),
    several points per pixel (exact duplicates and ties in value among them), points beyond R = 200 m, points a
    hair below azimuth 0 (float32 lands them in column 1021), points on the -x axis, rings beyond the raster."""
    rng = np.random.default_rng(seed)
    parts = []
    # wall at x = 8 m facing the sensor
    y, z = np.meshgrid(np.linspace(-3, 3, 25), np.linspace(-1, 2, 12))
    parts.append(np.stack([8 + rng.normal(0, 0.01, y.size), y.ravel(), z.ravel()], 1))
    # ground patch
    x, y = np.meshgrid(np.linspace(-6, -2, 20), np.linspace(2, 6, 20))
    parts.append(np.stack([x.ravel(), y.ravel(), -1.8 + rng.normal(0, 0.01, x.size)], 1))
    # pole
    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    zz = np.linspace(-1.5, 3, 20)
    parts.append(np.stack([3 + 0.1 * np.cos(t)[:, None] + 0 * zz, -4 + 0.1 * np.sin(t)[:, None] + 0 * zz,
                           zz + 0 * t[:, None]], -1).reshape(-1, 3) + rng.normal(0, 0.003, (160, 3)))
    # far points (some beyond R), a few per pixel
    parts.append(np.array([[150.0, 1.0, 0.5], [210.0, 1.4, 0.7], [250.0, -30.0, 1.0], [199.99, 0.0, 0.0]]))
    # azimuth a hair below 0, on the -x axis, on +x exactly
    parts.append(np.array([[10.0, -1e-7, 0.2], [-5.0, 0.0, 0.1], [5.0, 0.0, -0.1], [5.0, -0.0, 0.3]]))
    xyz = np.concatenate(parts).astype(np.float32)
    # exact duplicates (same pixel, same values) and a second point in the same pixel with another value
    xyz = np.concatenate([xyz, xyz[:10], xyz[10:15] * np.float32(1.001)])
    n = len(xyz)
    ring = rng.integers(0, rings, n)
    ring[-5:] = ring[10:15]
    ring[:3] = [rings + 5, rings - 1, 0]  # beyond the raster: clipped into the last row
    reflectivity = rng.integers(0, 256, n).astype(np.uint16)
    reflectivity[-15:-5] = reflectivity[:10]
    intensity = rng.uniform(0, 6000, n).astype(np.float32)
    return Scan(xyz, {"reflectivity": reflectivity, "ring": ring.astype(np.uint16), "intensity": intensity},
                format="helipr-ouster")


def reference_image(scan: Scan, config: RangeImageConfig, normals: np.ndarray | None = None) -> np.ndarray:
    """The whole range image from the per-point reference (rows resized with the hand-written semantics)."""
    pixels = [pixel_of(*p, r, width=config.width, rows=config.raster_rows, mode=config.mode,
                       fov_up=config.fov_up_deg, fov_down=config.fov_down_deg, flip=config.flip_rows)
              for p, r in zip(scan.xyz.tolist(), scan.fields["ring"].tolist())]
    raw = scan.fields[config.intensity_field].astype(np.float64)
    if config.intensity_high is not None:
        raw = (np.clip(raw, config.intensity_low, config.intensity_high) - config.intensity_low) / \
              (config.intensity_high - config.intensity_low) * 255.0
    if config.intensity_invert:
        raw = 255.0 - raw
    if normals is None:
        normals = [normal_ratio_of(scan.xyz, i, config.normal_k, config.normal_max_distance)
                   for i in range(len(scan))]
    layers = {"reflectivity": raster(scan.xyz, pixels, np.float32(raw).tolist(), config.raster_rows,
                                     config.width, "max"),
              "range": raster(scan.xyz, pixels, [range_value(*p, config.max_range) for p in scan.xyz.tolist()],
                              config.raster_rows, config.width, "range"),
              "normal": raster(scan.xyz, pixels, normals, config.raster_rows, config.width, "max")}
    image = np.stack([layers[c] for c in config.channels], -1)
    if config.raster_rows != config.rows:
        image = (area_rows if config.resize == "area" else linear_rows)(image, config.rows)
    return image


def unresized(config: RangeImageConfig) -> RangeImageConfig:
    return dataclasses.replace(config, rows=config.raster_rows)


def test_pixel_assignment_matches_reference_on_synthetic_scan():
    scan = synthetic_scan()
    for config in (preset("helipr-ouster"), preset("helipr-ouster-accumulated"),
                   dataclasses.replace(preset("helipr-velodyne"), raster_rows=128)):
        rows, cols = pixel_coordinates(scan.xyz, scan.fields["ring"], config)
        expected = [pixel_of(*p, r, rows=config.raster_rows, mode=config.mode, fov_up=config.fov_up_deg,
                             fov_down=config.fov_down_deg, flip=config.flip_rows)
                    for p, r in zip(scan.xyz.tolist(), scan.fields["ring"].tolist())]
        assert list(zip(rows.tolist(), cols.tolist())) == expected
    # the float32 corner case: an azimuth a hair below 0 wraps onto 2 pi and lands in column 1021
    assert cols.max() == 1021


def test_synthetic_scan_equals_reference_all_channels():
    scan = synthetic_scan()
    config = preset("helipr-ouster")
    normals = [normal_ratio_of(scan.xyz, i) for i in range(len(scan))]
    raw = reference_image(scan, unresized(config), normals)
    got_raw = range_image(scan, unresized(config))
    np.testing.assert_array_equal(got_raw[..., :2], raw[..., :2])  # reflectivity and range: bit for bit
    assert np.abs(got_raw[..., 2] - raw[..., 2]).max() < 1e-3
    # a pixel whose nearest point is at or beyond R = 200 m reads as empty in the range channel only
    rows, cols = pixel_coordinates(scan.xyz, scan.fields["ring"], config)
    beyond = np.flatnonzero(np.linalg.norm(scan.xyz, axis=1) >= 200)
    alone = [i for i in beyond if ((rows == rows[i]) & (cols == cols[i])).sum() == 1]
    assert alone and all(got_raw[rows[i], cols[i], 1] == 0 for i in alone)
    assert all(got_raw[rows[i], cols[i], 0] == scan.fields["reflectivity"][i] for i in alone)
    full = range_image(scan, config)
    assert full.shape == (126, 1022, 3) and full.dtype == np.float32
    np.testing.assert_allclose(full, reference_image(scan, config, normals), atol=1e-3)
    # an accumulated-submap preset: angle mode, rasterised at 126 rows directly, intensity clipped to 255
    config = preset("helipr-velodyne-accumulated")
    accumulated = dataclasses.replace(scan, accumulated=True)
    got = range_image(accumulated, config)
    np.testing.assert_array_equal(got[..., :2], reference_image(accumulated, config, normals)[..., :2])
    assert got.shape == (126, 1022, 3) and got[..., 0].max() == 255


def test_angle_mode_clips_elevation_into_border_rows():
    xyz = np.array([[10, 0, 10], [10, 0, -10], [10, 0, 0], [10, 0, 10 * math.tan(math.radians(-16))]], np.float32)
    config = RangeImageConfig(mode="angle", fov_up_deg=16.0, fov_down_deg=16.0, raster_rows=128, rows=128)
    rows, _ = pixel_coordinates(xyz, None, config)
    # 45 deg up -> row 0; 45 deg down -> row 127 (clipped, not dropped); horizon -> middle; -16 deg -> last row
    assert rows.tolist()[:3] == [0, 127, 63]
    assert rows[3] in (126, 127)


def test_mulran_and_nclt_intensity_mappings():
    n = 64 * 4
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    ring = (np.arange(n) % 64).astype(np.uint16)
    intensity = np.linspace(0, 9000, n).astype(np.float32)
    scan = Scan(xyz, {"intensity": intensity, "ring": ring}, format="mulran")
    config = dataclasses.replace(preset("mulran"), channels=("reflectivity",))
    got = range_image(scan, unresized(config))
    want = reference_image(scan, unresized(config), normals=[0.0] * n)
    np.testing.assert_array_equal(got, want)
    assert got.max() == 255.0  # min(intensity, 4096) / 4096 * 255
    image = range_image(scan, config)
    assert image.shape == (126, 1022, 1)
    np.testing.assert_allclose(image, linear_rows(want, 126), atol=1e-3)

    nclt = dataclasses.replace(preset("nclt"), channels=("reflectivity",), rows=32)
    scan = Scan(xyz[:3], {"intensity": np.array([0, 100, 255], np.float32), "ring": np.array([0, 1, 2], np.uint16)},
                format="nclt")
    values = sorted(v for v in range_image(scan, nclt).ravel().tolist() if v)
    assert values == [155.0, 255.0]  # inverted: 255 - i; the i = 255 point reads 0, like an empty pixel


def test_channel_subsets_are_slices_of_the_full_image():
    scan = synthetic_scan(2)
    full = range_image(scan, preset("helipr-ouster"))
    for channels in (("reflectivity",), ("range",), ("normal",), ("range", "reflectivity"),
                     ("reflectivity", "range")):
        part = range_image(scan, dataclasses.replace(preset("helipr-ouster"), channels=channels))
        order = [("reflectivity", "range", "normal").index(c) for c in channels]
        np.testing.assert_array_equal(part, full[..., order])


def test_pad_wrap():
    image = np.arange(126 * 1022 * 2, dtype=np.float32).reshape(126, 1022, 2)
    padded = pad_wrap(image, 28)
    assert padded.shape == (126, 1078, 2)
    np.testing.assert_array_equal(padded[:, :28], image[:, -28:])
    np.testing.assert_array_equal(padded[:, 28:1050], image)
    np.testing.assert_array_equal(padded[:, 1050:], image[:, :28])


def test_config_errors_are_usage_errors():
    for bad in (dict(mode="elevation"), dict(channels=("depth",)), dict(channels=()), dict(channels=("range", "range")),
                dict(resize="cubic"), dict(resize=None), dict(max_range=0.0), dict(normal_method="fast"),
                dict(normal_method="approx", normal_window=(1, 1))):
        with pytest.raises(UsageError):
            RangeImageConfig(**bad)
    with pytest.raises(UsageError, match="ring"):
        range_image(Scan(np.zeros((3, 3), np.float32) + 1, {"reflectivity": np.ones(3)}), preset("helipr-ouster"))
    with pytest.raises(UsageError, match="intensity"):
        range_image(Scan(np.ones((3, 3), np.float32), {"ring": np.ones(3)}), preset("mulran"))


def test_empty_scan_gives_zero_image():
    scan = Scan(np.zeros((0, 3), np.float32), {"reflectivity": np.zeros(0), "ring": np.zeros(0)})
    image = range_image(scan, preset("helipr-ouster"))
    assert image.shape == (126, 1022, 3) and not image.any()


# -- the real OS2-128 scan ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real(real_scan_path):
    rec = read_ouster(real_scan_path)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], 1)
    scan = Scan(xyz, {"reflectivity": rec["reflectivity"], "ring": rec["ring"], "intensity": rec["intensity"]},
                format="helipr-ouster", sensor="os2-128")
    return scan, range_image(scan, unresized(preset("helipr-ouster")))


def test_real_scan_pixels_reflectivity_and_range_equal_reference(real):
    scan, raw = real
    config = preset("helipr-ouster")
    pixels = [pixel_of(*p, r) for p, r in zip(scan.xyz.tolist(), scan.fields["ring"].tolist())]
    rows, cols = pixel_coordinates(scan.xyz, scan.fields["ring"], config)
    assert list(zip(rows.tolist(), cols.tolist())) == pixels
    reflectivity = raster(scan.xyz, pixels, scan.fields["reflectivity"].astype(float).tolist(), 128, 1022, "max")
    ranges = raster(scan.xyz, pixels, [range_value(*p, 200.0) for p in scan.xyz.tolist()], 128, 1022, "range")
    np.testing.assert_array_equal(raw[..., 0], reflectivity)
    np.testing.assert_array_equal(raw[..., 1], ranges)
    # float64 azimuths would move only a handful of points to a neighbouring column
    a = np.mod(np.arctan2(scan.xyz[:, 1].astype(np.float64), scan.xyz[:, 0].astype(np.float64)), 2 * np.pi)
    moved = (np.floor(a / (2 * np.pi) * 1021).astype(int) != cols).sum()
    assert moved <= 5


def test_real_scan_normal_ratio_matches_reference_on_sampled_pixels(real):
    scan, raw = real
    rows, cols = pixel_coordinates(scan.xyz, scan.fields["ring"], preset("helipr-ouster"))
    pixel = rows * 1022 + cols
    occupied = np.unique(pixel)
    sample = np.random.default_rng(0).choice(occupied, 1000, replace=False)
    members = {p: [] for p in sample.tolist()}
    for i in np.flatnonzero(np.isin(pixel, sample)).tolist():
        members[int(pixel[i])].append(i)
    points = scan.xyz.astype(np.float64)
    want = np.array([max(normal_ratio_of(points, i) for i in members[p]) for p in sample.tolist()])
    got = raw[..., 2].ravel()[sample]
    assert (np.abs(got - want) <= 0.01).mean() >= 0.999


def test_real_scan_empty_fraction_matches_readme(real):
    scan, _ = real
    image = range_image(scan, preset("helipr-ouster"))
    assert image.shape == (126, 1022, 3)
    empty = (image[..., 1] == 0).mean()
    assert abs(empty - README_EMPTY_FRACTION) < 0.001, empty
    assert not image[:, 1021].any()  # column 1021 is outside the 1021-column azimuth period


def _rotated(xyz: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return (xyz.astype(np.float64) @ rot.T).astype(np.float32)


def test_rotation_by_a_1021th_turn_rolls_columns(real):
    scan, _ = real
    # Float32 rounding of the rotated coordinates can move a point lying within 1e-4 column of a column
    # boundary (about 25 of 119,682): those are set aside, so that the statement is exact for the rest.
    a = np.mod(np.arctan2(scan.xyz[:, 1].astype(np.float64), scan.xyz[:, 0].astype(np.float64)), 2 * np.pi)
    frac = a / (2 * np.pi) * 1021 % 1
    scan = scan.select(np.minimum(frac, 1 - frac) > 1e-4)
    config = unresized(preset("helipr-ouster"))
    base = range_image(scan, config)
    rows, cols = pixel_coordinates(scan.xyz, scan.fields["ring"], config)
    for j in (1, 37, 510, 1020):
        turned = dataclasses.replace(scan, xyz=_rotated(scan.xyz, 2 * np.pi * j / 1021))
        r2, c2 = pixel_coordinates(turned.xyz, turned.fields["ring"], config)
        np.testing.assert_array_equal(r2, rows)
        np.testing.assert_array_equal(c2, (cols + j) % 1021)
        image = range_image(turned, config)
        rolled = np.roll(base[:, :1021], j, axis=1)
        np.testing.assert_array_equal(image[:, :1021, 0], rolled[..., 0])
        np.testing.assert_allclose(image[:, :1021, 1], rolled[..., 1], atol=1e-4)  # r from rotated floats
        assert (np.abs(image[:, :1021, 2] - rolled[..., 2]) <= 0.01).mean() >= 0.999
        assert not image[:, 1021].any()


def test_rotation_by_a_1022th_turn_does_not_roll(real):
    scan, _ = real
    config = dataclasses.replace(unresized(preset("helipr-ouster")), channels=("reflectivity", "range"))
    base = range_image(scan, config)
    for j in (100, 511):
        image = range_image(dataclasses.replace(scan, xyz=_rotated(scan.xyz, 2 * np.pi * j / 1022)), config)
        best = min((image[:, :1021] != np.roll(base[:, :1021], s, axis=1)).any(-1).mean()
                   for s in range(j - 3, j + 4))
        assert best > 0.05  # measured: 33 % of pixels at j = 100, 58 % at j = 511


@pytest.mark.slow
def test_real_scan_full_normal_ratio_against_released_structure(real):
    """Every pixel against a per-point SVD loop over neighbours from scikit-learn's k-d tree (the released
    generator's k-NN), not scipy's."""
    from sklearn.neighbors import NearestNeighbors

    scan, raw = real
    p = scan.xyz.astype(np.float64)
    _, idx = NearestNeighbors(n_neighbors=16, algorithm="kd_tree").fit(p).kneighbors(p)
    values = []
    for i in range(len(p)):
        nb = p[idx[i, 1:]]
        if np.sqrt(((nb - p[i]) ** 2).sum(1)).max() > 15.0:
            ratio = 0.7
        else:
            s = np.linalg.svd(nb - nb.mean(0), compute_uv=False)
            ratio = s.max() / (s.min() + 1e-5)
        values.append(min(max(255.0 * (math.log1p(ratio) - 0.7) / 12.3, 0.0), 255.0))
    pixels = [pixel_of(*q, r) for q, r in zip(scan.xyz.tolist(), scan.fields["ring"].tolist())]
    want = raster(scan.xyz, pixels, values, 128, 1022, "max")
    assert (np.abs(raw[..., 2] - want) <= 0.01).mean() >= 0.999
