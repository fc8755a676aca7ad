"""Slow reference implementations of the range-image view, written from the spec (imlpr-reference.md, "Range
image view") one point at a time, for the tests of lprbench.views. Nothing here imports lprbench.views.

Column and row arithmetic is done in float32 scalars, in the order the spec (the released generator) gives;
everything else in float64 / Python floats.
"""

from __future__ import annotations

import math

import numpy as np

F = np.float32
OUSTER = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
                   ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2")])


def read_ouster(path) -> np.ndarray:
    """The HeLiPR Ouster records of a .bin file (26 bytes each, little-endian, packed)."""
    return np.fromfile(path, dtype=OUSTER)


def pixel_of(x: float, y: float, z: float, ring: int, *, width: int = 1022, rows: int = 128, mode: str = "ring",
             fov_up: float = 16.0, fov_down: float = 16.0, flip: bool = False) -> tuple[int, int]:
    """(row, column) of one point before resizing."""
    x, y, z = F(x), F(y), F(z)
    a = np.arctan2(y, x)
    if a < 0:
        a = a + F(2 * math.pi)
    u = int(a / F(2 * math.pi) * F(width - 1))
    if mode == "ring":
        v = min(max(int(ring), 0), rows - 1)
    else:
        el = np.degrees(np.arctan2(z, np.sqrt(x * x + y * y)))
        el = min(max(el, -F(fov_down)), F(fov_up))
        v = int((F(fov_up) - el) / F(fov_up + fov_down + 1e-6) * F(rows - 1))
        v = min(max(v, 0), rows - 1)
    if flip:
        v = rows - 1 - v
    return v, u


def range_value(x: float, y: float, z: float, max_range: float) -> float:
    x, y, z = F(x), F(y), F(z)
    r = np.sqrt(x * x + y * y + z * z)
    return float(min(max(r, F(0)), F(max_range)) / F(max_range) * F(255))


def normal_ratio_of(points: np.ndarray, i: int, k: int = 15, max_distance: float = 15.0) -> float:
    """Normal ratio of point i on the 0-255 scale: brute-force k-NN (itself excluded), float64 SVD.
    Pass float64 points when calling it many times on a large cloud (no conversion then)."""
    p = np.asarray(points, dtype=np.float64)
    d2 = ((p - p[i]) ** 2).sum(axis=1)
    if len(p) <= k:
        ratio = 0.7
    else:
        candidates = np.argpartition(d2, k)[:k + 1]
        candidates = candidates[candidates != i]
        nearest = candidates[np.argsort(d2[candidates], kind="stable")][:k]
        if math.sqrt(d2[nearest].max()) > max_distance:
            ratio = 0.7
        else:
            nb = p[nearest] - p[nearest].mean(axis=0)
            s = np.linalg.svd(nb, compute_uv=False)
            ratio = s.max() / (s.min() + 1e-5)
    return min(max(255.0 * (math.log1p(ratio) - 0.7) / (13.0 - 0.7), 0.0), 255.0)


def raster(points: np.ndarray, pixels: list[tuple[int, int]], values, rows: int, width: int, pool: str) -> np.ndarray:
    """Pool per-point values into a (rows, width) image: "max" from 0, or "range" (min from 255, then 255 -> 0)."""
    image = np.zeros((rows, width)) if pool == "max" else np.full((rows, width), 255.0)
    for (v, u), value in zip(pixels, values):
        image[v, u] = max(image[v, u], value) if pool == "max" else min(image[v, u], value)
    if pool == "range":
        image[image == 255.0] = 0.0
    return image


def area_rows(image: np.ndarray, rows: int) -> np.ndarray:
    """INTER_AREA semantics: output row i = mean of the input over [i s, (i + 1) s), s = H / rows."""
    h = image.shape[0]
    s = h / rows
    out = np.zeros((rows,) + image.shape[1:])
    for i in range(rows):
        lo, hi = i * s, (i + 1) * s
        for r in range(int(math.floor(lo)), min(h, int(math.ceil(hi)))):
            w = min(hi, r + 1) - max(lo, r)
            if w > 0:
                out[i] += w * image[r]
        out[i] /= s
    return out


def linear_rows(image: np.ndarray, rows: int) -> np.ndarray:
    """INTER_LINEAR semantics: output row i samples y = (i + 0.5) s - 0.5 (clamped to [0, H - 1]), s = H / rows."""
    h = image.shape[0]
    s = h / rows
    out = np.zeros((rows,) + image.shape[1:])
    for i in range(rows):
        y = min(max((i + 0.5) * s - 0.5, 0.0), h - 1.0)
        y0 = int(math.floor(y))
        f = y - y0
        out[i] = (1 - f) * image[y0] + f * image[min(y0 + 1, h - 1)]
    return out
