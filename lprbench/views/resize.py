"""Vertical resizing of range images, with OpenCV's own interpolation so that lprbench's images equal those of
the released code (cv2.resize on float32 images).

Semantics (checked against hand-written references in tests/views/test_resize.py):
  - "area" (cv2.INTER_AREA), used for 128 -> 126 rows: output row i is the mean of the input over the interval
    [i * s, (i + 1) * s) of input rows, s = H_in / H_out, each input row weighted by its overlap; empty pixels
    count as zeros.
  - "linear" (cv2.INTER_LINEAR), used for 64 -> 126 rows: output row i samples the input at
    y = (i + 0.5) * s - 0.5, clamped to [0, H_in - 1], linearly between the two nearest rows.
The width is unchanged, so columns are resized independently: resizing before or after the wrap padding gives
the same image (the released evaluation pads MulRan's 64-row images first, then resizes).
"""

from __future__ import annotations

import cv2
import numpy as np

INTERPOLATIONS = {"area": cv2.INTER_AREA, "linear": cv2.INTER_LINEAR}


def resize_rows(image: np.ndarray, rows: int, method: str) -> np.ndarray:
    """(H, W) or (H, W, C) image -> (rows, W[, C]) float32 with OpenCV's `method` ("area" | "linear")."""
    if method not in INTERPOLATIONS:
        raise ValueError(f"unknown interpolation {method!r}; valid: {', '.join(INTERPOLATIONS)}")
    image = np.ascontiguousarray(image, dtype=np.float32)
    width = image.shape[1]
    out = cv2.resize(image, (width, int(rows)), interpolation=INTERPOLATIONS[method])
    if image.ndim == 3 and out.ndim == 2:  # OpenCV drops a single channel axis
        out = out[:, :, None]
    return out


def resize_matrix(rows_in: int, rows: int, method: str) -> np.ndarray:
    """The resize of `resize_rows` as the linear map it is on each column: (rows, rows_in) float32 with
    resize_matrix(...) @ image == resize_rows(image, rows, method) up to float32 rounding (the columns of the
    identity, resized). For resizing on a torch device (lprbench.views.deferred_normals)."""
    return resize_rows(np.eye(rows_in, dtype=np.float32), rows, method)
