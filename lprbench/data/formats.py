"""Binary point record layouts of the published datasets (little-endian, packed, no padding).

The dtypes here are the single definition shared by the adapters (reading) and the simulator (writing).
Tests do not use them: they write fixtures byte by byte with `struct`, from the published layouts.
"""

from __future__ import annotations

import numpy as np

RECORD_DTYPES: dict[str, np.dtype] = {
    # HeLiPR Ouster OS2-128: x, y, z, intensity f32; t u32 (ns offset in the scan); reflectivity, ring, ambient u16
    "helipr-ouster": np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
         ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2")]
    ),
    # HeLiPR Velodyne VLP-16C: x, y, z, intensity f32; ring u16; time f32 (s offset in the scan)
    "helipr-velodyne": np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"), ("time", "<f4")]
    ),
    # MulRan Ouster OS1-64: x, y, z, intensity f32, column-major with no-return points stored as (0, 0, 0)
    "mulran": np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]),
    # NCLT velodyne_sync HDL-32E: x, y, z u16 (metres = raw * 0.005 - 100), intensity u8, laser_id u8
    "nclt": np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("intensity", "u1"), ("laser_id", "u1")]),
}

RECORD_SIZES = {name: dt.itemsize for name, dt in RECORD_DTYPES.items()}
assert RECORD_SIZES == {"helipr-ouster": 26, "helipr-velodyne": 22, "mulran": 16, "nclt": 8}

NCLT_SCALE = 0.005
NCLT_OFFSET = -100.0
