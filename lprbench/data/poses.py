"""Poses: rotations, pose tables on disk, and the association of scans with poses by timestamp.

Conventions: a pose is a 4x4 float64 matrix T mapping points of its own frame into the world
(p_world = R p + t). Quaternions are (x, y, z, w), w last, as HeLiPR writes them. Euler angles follow the NCLT
devkit: R = R_z(yaw) R_y(pitch) R_x(roll), radians unless a name says degrees.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from lprbench.errors import DataError, UsageError, choices_message

log = logging.getLogger("lprbench.data.poses")

ASSOCIATION_METHODS = ("nearest", "interpolate")


# ---------------------------------------------------------------- rotations and poses

def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def euler_to_rotation(roll, pitch, yaw) -> np.ndarray:
    """R = R_z(yaw) R_y(pitch) R_x(roll) for arrays of angles (radians): (..., 3, 3)."""
    angles = np.stack(np.broadcast_arrays(np.asarray(yaw, float), np.asarray(pitch, float),
                                          np.asarray(roll, float)), axis=-1)
    flat = angles.reshape(-1, 3)
    return Rotation.from_euler("ZYX", flat).as_matrix().reshape(angles.shape[:-1] + (3, 3))


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w), normalised here, -> (N, 3, 3)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64).reshape(-1, 4)).as_matrix()


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 4) quaternions (x, y, z, w) with w >= 0."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_quat()
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def make_poses(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack (N, 3, 3) rotations and (N, 3) translations into (N, 4, 4) float64 poses."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    T = np.zeros((len(R), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    T[:, 3, 3] = 1.0
    return T


def pose_from_xyz_rpy(x: float, y: float, z: float, roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """A 4x4 transform from a translation (m) and roll/pitch/yaw (degrees), R = R_z R_y R_x (extrinsics)."""
    R = euler_to_rotation(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    return make_poses(R, [x, y, z])[0]


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of one or many rigid transforms (..., 4, 4)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def extrinsic_option(options: dict[str, str], key: str, default: tuple[float, ...]) -> tuple[float, ...]:
    """An extrinsic given as ``x,y,z,roll,pitch,yaw`` (m, degrees) or ``identity``."""
    raw = options.get(key)
    if raw is None:
        return tuple(default)
    if raw.strip().lower() == "identity":
        return (0.0,) * 6
    parts = raw.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"option {key}={raw!r}: expected six numbers x,y,z,roll,pitch,yaw (m, degrees) "
                         "or 'identity'")
    return values


# ---------------------------------------------------------------- pose tables on disk

def read_table(path: Path, columns: int, *, delimiter: str | None, what: str,
               stamp_unit: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a text table of `columns` numbers per row (delimiter None = whitespace).

    Blank lines and '#' comments are skipped, and so is a first line made only of words (a header).
    Returns the (R, columns) float64 values and the 1-based line number of each row, so that later checks
    can name the line. A malformed row raises DataError naming the file and line. With `stamp_unit` (the
    unit of the first column in seconds, e.g. 1e-9), the first column holds integer timestamps: they are
    read exactly and returned in seconds, converted as the scan file names are (see stamps_to_seconds).
    """
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DataError(path, f"{what} not found") from None
    except OSError as e:
        raise DataError(path, f"cannot read {what}: {e.strerror or e}") from None
    rows: list[str] = []
    lines: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.split("#", 1)[0].strip()
        if not stripped:
            continue
        if not rows and _is_header(stripped, delimiter):
            continue
        rows.append(stripped)
        lines.append(number)
    if not rows:
        raise DataError(path, f"{what} has no rows")
    try:
        values = np.loadtxt(rows, delimiter=delimiter, ndmin=2, dtype=np.float64, comments=None)
    except ValueError:
        values = None
    if values is None or values.shape[1] != columns:
        _raise_first_bad_row(path, rows, lines, columns, delimiter)
    if stamp_unit is not None:
        first = [row.split(delimiter, 1)[0].strip() for row in rows]
        if all(token.isdigit() for token in first):
            values[:, 0] = stamps_to_seconds(np.array(first).astype(np.int64), stamp_unit)
        else:
            values[:, 0] *= stamp_unit
    return values, np.asarray(lines)


def stamps_to_seconds(stamps: np.ndarray, unit: float) -> np.ndarray:
    """Integer timestamps (ns, us) -> float64 seconds, whole seconds and the fraction apart so that the
    conversion rounds once (epoch seconds in float64 resolve about 0.2 us)."""
    per_second = round(1.0 / unit)
    stamps = np.asarray(stamps, dtype=np.int64)
    return (stamps // per_second).astype(np.float64) + (stamps % per_second) / per_second


def _is_header(line: str, delimiter: str | None) -> bool:
    tokens = [t.strip() for t in line.split(delimiter)]
    return all(not _is_number(t) for t in tokens)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _raise_first_bad_row(path: Path, rows: list[str], lines: list[int], columns: int, delimiter: str | None):
    """The slow path, taken only for a file the fast parser refused: find and name the first bad line."""
    sep = "comma-separated" if delimiter == "," else "space-separated"
    for row, line in zip(rows, lines):
        tokens = [t.strip() for t in row.split(delimiter)]
        if len(tokens) != columns:
            raise DataError(path, f"expected {columns} {sep} numbers, found {len(tokens)}: {row[:80]!r}", line=line)
        try:
            np.loadtxt([row], delimiter=delimiter, dtype=np.float64, comments=None)
        except ValueError:
            bad = next((t for t in tokens if not _is_number(t)), row[:80])
            raise DataError(path, f"not a number: {bad!r}", line=line) from None
    raise DataError(path, f"cannot be read as rows of {columns} {sep} numbers")


def check_time_order(path: Path, times: np.ndarray, lines: np.ndarray) -> None:
    """Pose rows must be strictly increasing in time; the first row that is not names its line."""
    bad = np.flatnonzero(~(np.diff(times) > 0))
    if len(bad):
        i = bad[0] + 1
        raise DataError(path, f"timestamp {times[i]:.6f} s is not after the previous row's {times[i - 1]:.6f} s "
                              "(rows must be in increasing time order)", line=int(lines[i]))


def drop_nonfinite_rows(path: Path, values: np.ndarray, lines: np.ndarray, what: str):
    """Rows holding NaN or inf are skipped with one warning naming the file, count and first line."""
    ok = np.isfinite(values).all(axis=1)
    if not ok.all():
        first = int(lines[np.flatnonzero(~ok)[0]])
        log.warning("%s: skipped %d %s row(s) with NaN or inf values (first at line %d)",
                    path, int((~ok).sum()), what, first)
    return values[ok], lines[ok]


# ---------------------------------------------------------------- association by timestamp

@dataclass(frozen=True)
class Association:
    """How scans get poses: the nearest pose in time, or linear + slerp interpolation between the two poses
    around the scan. Either way a scan whose nearest pose is more than `tolerance` seconds away is dropped."""

    method: str = "nearest"
    tolerance: float = 0.1  # seconds

    @classmethod
    def from_options(cls, options: dict[str, str], default_method: str) -> "Association":
        method = options.get("association", default_method)
        if method not in ASSOCIATION_METHODS:
            raise UsageError("option association: " + choices_message("method", method, ASSOCIATION_METHODS))
        raw = options.get("tolerance", "0.1")
        try:
            tolerance = float(raw)
        except ValueError:
            tolerance = -1.0
        if not (0 <= tolerance < math.inf):
            raise UsageError(f"option tolerance={raw!r}: expected seconds >= 0")
        return cls(method, tolerance)


ASSOCIATION_OPTIONS = {
    "association": "nearest | interpolate: the nearest pose in time, or linear + slerp interpolation",
    "tolerance": "seconds: scans whose nearest pose is farther in time are dropped (and counted), default 0.1",
}


def associate(scan_times: np.ndarray, pose_times: np.ndarray, poses: np.ndarray,
              association: Association) -> tuple[np.ndarray, np.ndarray]:
    """Poses for scans by timestamp.

    scan_times (S,) and pose_times (P,) are seconds, pose_times strictly increasing; poses (P, 4, 4).
    Returns (kept, scan_poses): the indices of the scans that got a pose and their (K, 4, 4) poses. Scans
    whose nearest pose lies more than `association.tolerance` s away are left out; interpolation never
    extrapolates (outside the pose span the end pose is used, within the tolerance).
    """
    scan_times = np.asarray(scan_times, dtype=np.float64)
    pose_times = np.asarray(pose_times, dtype=np.float64)
    hi = np.clip(np.searchsorted(pose_times, scan_times, side="left"), 0, len(pose_times) - 1)
    lo = np.clip(hi - 1, 0, len(pose_times) - 1)
    d_lo = np.abs(scan_times - pose_times[lo])
    d_hi = np.abs(pose_times[hi] - scan_times)
    nearest = np.where(d_lo <= d_hi, lo, hi)
    kept = np.flatnonzero(np.minimum(d_lo, d_hi) <= association.tolerance)
    if association.method == "nearest":
        return kept, poses[nearest[kept]].copy()
    t = scan_times[kept]
    lo, hi = lo[kept], hi[kept]
    span = pose_times[hi] - pose_times[lo]
    # outside the pose span lo == hi (or the scan lies beyond hi): weight 0 or 1 picks the end pose
    w = np.clip(np.divide(t - pose_times[lo], span, out=np.zeros_like(t), where=span > 0), 0.0, 1.0)
    return kept, interpolate_poses(poses[lo], poses[hi], w)


def interpolate_poses(T0: np.ndarray, T1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per pair: translation linear, rotation slerp, weight w in [0, 1] (0 -> T0)."""
    R0 = Rotation.from_matrix(T0[:, :3, :3])
    R1 = Rotation.from_matrix(T1[:, :3, :3])
    rotvec = (R0.inv() * R1).as_rotvec()
    R = (R0 * Rotation.from_rotvec(rotvec * w[:, None])).as_matrix()
    t = T0[:, :3, 3] * (1.0 - w[:, None]) + T1[:, :3, 3] * w[:, None]
    return make_poses(R, t)
