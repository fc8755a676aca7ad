"""The statistics `lprbench info` reports about a dataset, and the size check of its scan files.

Keys of `dataset_info` (the JSON of `lprbench info --json`):
  spec, name, hash            the spec as given, the dataset's short name, its manifest hash
  params                      the effective DataParams (keyframe spacing, submaps, ...)
  sessions                    one entry per session:
    name, place, sensor, format, pose_frame, source
    scans                     scans with a pose (after association)
    dropped_scans             scans dropped because no pose lay within the association tolerance
    keyframes                 place-recognition samples (keyframes; submaps when accumulated)
    accumulated               true when the samples are submaps
    duration_s                time from the first to the last scan, seconds
    length_m                  trajectory length over all scans, metres
    fields                    per-point field names of its scans
    revisits_intra            keyframes with another keyframe of the same session within revisit_radius_m
                              taken more than revisit_gap_s earlier
    revisits_inter            keyframes with a keyframe of another session of the same place (and pose
                              frame) within revisit_radius_m
  revisits_inter              the sum of the sessions' revisits_inter
  revisit_radius_m, revisit_gap_s   10 and 60 unless asked otherwise
  files_checked               scan files whose size was checked (every .bin found, also those without pose)
  bad_files                   [{"file", "problem"}] files that cannot be read as whole records
  empty_files                 files of 0 bytes (read as empty scans, with a warning)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from tabulate import tabulate

from lprbench.data.dataset import Dataset
from lprbench.data.frames import Frames
from lprbench.data.scanfile import EMPTY, FileSession

REVISIT_RADIUS_M = 10.0
REVISIT_GAP_S = 60.0


def dataset_info(ds: Dataset, *, radius: float = REVISIT_RADIUS_M, gap: float = REVISIT_GAP_S) -> dict:
    inter = revisits_inter(ds.frames, radius)
    sessions = [session_info(f, radius, gap) | {"revisits_inter": n} for f, n in zip(ds.frames, inter)]
    checked, bad, empty = check_scan_files(ds)
    return {
        "spec": ds.spec,
        "name": ds.name,
        "hash": ds.hash,
        "params": ds.manifest["params"],
        "sessions": sessions,
        "revisits_inter": int(sum(inter)),
        "revisit_radius_m": radius,
        "revisit_gap_s": gap,
        "files_checked": checked,
        "bad_files": bad,
        "empty_files": empty,
    }


def session_info(frames: Frames, radius: float, gap: float) -> dict:
    s = frames.session
    positions = np.asarray(s.positions)
    return {
        "name": s.name,
        "place": s.place,
        "sensor": s.sensor,
        "format": s.format,
        "pose_frame": s.pose_frame,
        "source": s.source,
        "scans": len(s),
        "dropped_scans": int(s.dropped_scans),
        "keyframes": len(frames),
        "accumulated": frames.accumulated,
        "duration_s": round(float(s.timestamps[-1] - s.timestamps[0]), 6),
        "length_m": round(float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()), 6),
        "fields": list(s.fields),
        "revisits_intra": revisits_intra(frames.positions, frames.timestamps, radius, gap),
    }


def revisits_intra(positions: np.ndarray, timestamps: np.ndarray, radius: float, gap: float) -> int:
    """Samples with another sample within `radius` m taken more than `gap` s earlier."""
    if len(positions) < 2:
        return 0
    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    if not len(pairs):
        return 0
    dt = timestamps[pairs[:, 1]] - timestamps[pairs[:, 0]]
    later = np.where(dt > 0, pairs[:, 1], pairs[:, 0])
    return int(len(np.unique(later[np.abs(dt) > gap])))


def revisits_inter(frames: list[Frames], radius: float) -> list[int]:
    """Per session: samples with a sample of another session of its place within `radius` m. Sessions whose
    pose frames differ are not compared (their coordinates mean different places)."""
    counts = []
    for i, f in enumerate(frames):
        others = [g.positions for j, g in enumerate(frames)
                  if j != i and g.place == f.place and g.pose_frame == f.pose_frame and len(g)]
        if not others or not len(f):
            counts.append(0)
            continue
        distance, _ = cKDTree(np.concatenate(others)).query(f.positions, k=1, distance_upper_bound=radius)
        counts.append(int(np.isfinite(distance).sum()))
    return counts


def check_scan_files(ds: Dataset) -> tuple[int, list[dict], list[str]]:
    """Size check of every scan file of the file-based sessions, without reading them."""
    checked, bad, empty = 0, [], []
    for s in ds.sessions:
        if not isinstance(s, FileSession):
            continue
        checked += len(s.listed_files)
        for path, problem in s.check_files():
            if problem == EMPTY:
                empty.append(path)
            else:
                bad.append({"file": path, "problem": problem})
    return checked, bad, empty


def format_info(info: dict) -> str:
    """The human-readable report of `lprbench info`."""
    header = ["session", "sensor", "scans", "dropped", "keyframes", "duration", "length", "revisits intra",
              "revisits inter", "fields"]
    rows = [[s["name"], s["sensor"], s["scans"], s["dropped_scans"],
             f"{s['keyframes']}{' submaps' if s['accumulated'] else ''}", f"{s['duration_s']:.1f} s",
             f"{s['length_m']:.1f} m", s["revisits_intra"], s["revisits_inter"], ",".join(s["fields"])]
            for s in info["sessions"]]
    p = info["params"]
    lines = [
        f"{info['name']}  ({info['spec']})",
        f"manifest hash {info['hash']}",
        f"keyframes every {p['keyframe_distance']:g} m; "
        + (f"submaps of {p['submap_window']:g} s in the {p['submap_reference']} frame, stationary below "
           f"{p['stationary_threshold']:g} m skipped" + (f", voxel {p['voxel_size']:g} m" if p["voxel_size"] else "")
           if p["accumulate"] else "single scans"),
        "",
        tabulate(rows, headers=header, tablefmt="simple"),
        "",
        f"revisits between sessions (keyframes within {info['revisit_radius_m']:g} m of another session's): "
        f"{info['revisits_inter']}",
        f"scan files checked: {info['files_checked']}, bad: {len(info['bad_files'])}, "
        f"empty: {len(info['empty_files'])}",
    ]
    lines += [f"  bad file {b['file']}: {b['problem']}" for b in info["bad_files"]]
    lines += [f"  empty file {e}" for e in info["empty_files"]]
    return "\n".join(lines)
