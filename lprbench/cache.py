"""Descriptor sets on disk: the cache, the shards of a distributed extraction, and the input of `lprbench score`.

One format serves all three. A descriptor set is a directory holding
  descriptors.npy  (N, D) float32, one row per sample, read memory-mapped;
  meta.csv         one row per descriptor row, same order: session,timestamp_s,x,y,z[,heading][,scan_id]
                   (timestamps in seconds, positions in metres in the session's world frame, heading = the
                   sample's yaw in that frame, radians);
  schema.json      dim, dtype, count, key, method fingerprint, dataset hash and spec, sessions (name, place,
                   pose_frame, sensor, row range), code version; optional for `score`'s input, where every
                   session of meta.csv is taken to be one place.
A set is complete when schema.json exists: it is written last, and every file is written then renamed.

Cache entries live under `<root>/<method>/<dataset name>/<key[:16]>/`, root `./.lprbench-cache` unless the
environment variable LPRBENCH_CACHE or an explicit root says otherwise. The key is the sha256 of the canonical
JSON of {method fingerprint (name, config, weights hash), preprocessing (e.g. the yaw sweep's rotation),
dataset manifest hash, lprbench version, format version}: a rerun with the same inputs reuses the entry, any
change makes a new one. While an entry is being extracted its rows go to `chunks/` one atomic file per chunk,
so an interrupted extraction resumes where it stopped. Shard i of n of a distributed extraction is a set of its
own (a contiguous row range, recorded in its schema) that `merge_shards` joins into the entry.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from lprbench import __version__
from lprbench.atomic import atomic_path, write_json, write_npy, write_text
from lprbench.errors import DataError, UsageError

FORMAT = "lprbench-descriptors"
FORMAT_VERSION = 1
DEFAULT_ROOT = ".lprbench-cache"
ENV_ROOT = "LPRBENCH_CACHE"
REQUIRED_COLUMNS = ("session", "timestamp_s", "x", "y", "z")
OPTIONAL_COLUMNS = ("heading", "scan_id")
_CHUNK = re.compile(r"^(\d+)_(\d+)_(\d+)\.npy$")
_CHECK_ROWS = 4096  # rows per block when scanning a memory-mapped set for NaN


def cache_root(root: str | os.PathLike | None = None) -> Path:
    """The cache root: `root` if given, else $LPRBENCH_CACHE, else ./.lprbench-cache."""
    return Path(root if root is not None else os.environ.get(ENV_ROOT, DEFAULT_ROOT))


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_jsonable)


def cache_key(fingerprint: dict, preprocessing: dict, dataset_hash: str) -> tuple[str, dict]:
    """(sha256 hex, the keyed payload) of one extraction."""
    payload = {
        "format": FORMAT_VERSION,
        "code_version": __version__,
        "method": fingerprint,
        "preprocessing": preprocessing,
        "dataset": dataset_hash,
    }
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest(), payload


@dataclass
class Meta:
    """The columns of meta.csv, one entry per descriptor row."""

    session: np.ndarray  # (N,) str
    timestamp_s: np.ndarray  # (N,) float64 seconds
    xyz: np.ndarray  # (N, 3) float64 metres
    heading: np.ndarray | None = None  # (N,) float64 radians
    scan_id: np.ndarray | None = None  # (N,) str

    def __len__(self) -> int:
        return len(self.session)

    def take(self, rows: slice) -> "Meta":
        return Meta(self.session[rows], self.timestamp_s[rows], self.xyz[rows],
                    None if self.heading is None else self.heading[rows],
                    None if self.scan_id is None else self.scan_id[rows])

    def to_csv(self) -> str:
        columns = list(REQUIRED_COLUMNS) + [c for c in OPTIONAL_COLUMNS if getattr(self, c) is not None]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        # repr() of a float is the shortest string that reads back to the same double: score == run exactly
        for i in range(len(self)):
            row = [self.session[i], repr(float(self.timestamp_s[i])), *(repr(float(v)) for v in self.xyz[i])]
            if self.heading is not None:
                row.append(repr(float(self.heading[i])))
            if self.scan_id is not None:
                row.append(self.scan_id[i])
            w.writerow(row)
        return buf.getvalue()

    @staticmethod
    def concat(parts: list["Meta"]) -> "Meta":
        def cat(name):
            values = [getattr(p, name) for p in parts]
            return None if any(v is None for v in values) else np.concatenate(values)

        return Meta(np.concatenate([p.session for p in parts]), np.concatenate([p.timestamp_s for p in parts]),
                    np.concatenate([p.xyz for p in parts]).reshape(-1, 3), cat("heading"), cat("scan_id"))


@dataclass(frozen=True)
class SessionRows:
    """One session of a descriptor set: where its rows are and what the metrics need of them."""

    name: str
    place: str
    pose_frame: str
    rows: slice | np.ndarray  # into the set's descriptors, in time order
    timestamps: np.ndarray  # (K,) float64 s
    positions: np.ndarray  # (K, 3) float64 m
    ids: list[str] | None


@dataclass
class DescriptorSet:
    path: Path
    descriptors: np.ndarray  # (N, D) float32, memory-mapped
    meta: Meta
    schema: dict | None

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def dim(self) -> int:
        return int(self.descriptors.shape[1])

    def sessions(self) -> list[SessionRows]:
        """Sessions in order of first appearance. Place and pose frame come from schema.json; without one every
        session is place "" in frame "" (score's rule: all sessions of a meta.csv are one place)."""
        info = {s["name"]: s for s in (self.schema or {}).get("sessions", [])}
        names = list(dict.fromkeys(self.meta.session.tolist()))
        out = []
        for name in names:
            idx = np.flatnonzero(self.meta.session == name)
            rows: slice | np.ndarray = slice(int(idx[0]), int(idx[-1]) + 1) if idx[-1] - idx[0] + 1 == len(idx) \
                else idx
            s = info.get(name, {})
            out.append(SessionRows(
                name, str(s.get("place", "")), str(s.get("pose_frame", "")), rows,
                self.meta.timestamp_s[rows], self.meta.xyz[rows],
                None if self.meta.scan_id is None else self.meta.scan_id[rows].tolist()))
        return out


def write_set(path: str | os.PathLike, descriptors: np.ndarray | Iterable[np.ndarray], meta: Meta,
              schema: dict) -> "DescriptorSet":
    """Write a complete set: descriptors.npy and meta.csv, then schema.json (the completion mark).
    `descriptors` may be one array or an iterable of row blocks (written straight into the memory map)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    blocks = [descriptors] if isinstance(descriptors, np.ndarray) else descriptors
    n, dim = int(schema["count"]), int(schema["dim"])
    with atomic_path(path / "descriptors.npy", suffix=".npy") as tmp:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n, dim))
        row = 0
        for block in blocks:
            out[row:row + len(block)] = block
            row += len(block)
        if row != n:
            raise ValueError(f"write_set: {row} rows written, schema says {n}")
        out.flush()
        del out
    write_text(path / "meta.csv", meta.to_csv())
    write_json(path / "schema.json", schema)
    return open_set(path)


def open_set(path: str | os.PathLike, *, check_finite: bool = False) -> DescriptorSet:
    """Read a descriptor set, validating it. Every problem is a DataError naming the file (and line)."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(path, "not a directory (expected descriptors.npy and meta.csv inside)")
    npy = path / "descriptors.npy"
    if not npy.is_file():
        raise DataError(npy, "missing")
    try:
        descriptors = np.load(npy, mmap_mode="r", allow_pickle=False)
    except Exception as e:
        raise DataError(npy, f"not a readable .npy array ({e})") from None
    if descriptors.ndim != 2:
        raise DataError(npy, f"expected an (N, D) array, got shape {descriptors.shape}")
    if not np.issubdtype(descriptors.dtype, np.floating):
        raise DataError(npy, f"expected float32 descriptors, got dtype {descriptors.dtype}")
    if descriptors.dtype != np.float32:
        descriptors = np.asarray(descriptors, dtype=np.float32)
    if len(descriptors) == 0 or descriptors.shape[1] == 0:
        raise DataError(npy, f"empty descriptor array, shape {descriptors.shape}")
    schema = _read_schema(path / "schema.json", descriptors)
    meta = read_meta(path / "meta.csv")
    if len(meta) != len(descriptors):
        raise DataError(path / "meta.csv", f"has {len(meta)} data rows but descriptors.npy has "
                                           f"{len(descriptors)} rows; they must match one to one, same order")
    if check_finite:
        check_descriptors(descriptors, npy)
    return DescriptorSet(path, descriptors, meta, schema)


def check_descriptors(descriptors: np.ndarray, where: str | os.PathLike) -> None:
    """DataError naming `where` and the first row holding NaN or inf; read in blocks (memory maps stay lazy)."""
    for start in range(0, len(descriptors), _CHECK_ROWS):
        block = np.asarray(descriptors[start:start + _CHECK_ROWS])
        bad = ~np.isfinite(block).all(axis=1)
        if bad.any():
            row = start + int(np.argmax(bad))
            count = int(bad.sum())
            raise DataError(where, f"row {row} holds NaN or infinite values ({count} bad rows in rows "
                                   f"{start}..{start + len(block) - 1})")


def _read_schema(path: Path, descriptors: np.ndarray) -> dict | None:
    if not path.exists():
        return None
    try:
        schema = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DataError(path, f"not valid JSON ({e})") from None
    if not isinstance(schema, dict):
        raise DataError(path, "expected a JSON object")
    n, dim = descriptors.shape
    if "dim" in schema and int(schema["dim"]) != dim:
        raise DataError(path, f"dim {schema['dim']} does not match descriptors.npy, whose rows have {dim} values")
    if "count" in schema and int(schema["count"]) != n:
        raise DataError(path, f"count {schema['count']} does not match descriptors.npy, which has {n} rows")
    return schema


def read_meta(path: Path) -> Meta:
    """Parse meta.csv; a missing column, malformed number or out-of-order timestamp names the line."""
    if not path.is_file():
        raise DataError(path, "missing")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise DataError(path, "empty file; expected a header " + ",".join(REQUIRED_COLUMNS) + "[,heading]")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DataError(path, f"header lacks column(s) {', '.join(missing)}; expected "
                              f"{','.join(REQUIRED_COLUMNS)}[,heading][,scan_id]", line=1)
    col = {name: header.index(name) for name in header}
    body = rows[1:]
    session, values = [], np.empty((len(body), 5))
    for i, row in enumerate(body):
        line = i + 2
        if len(row) != len(header):
            raise DataError(path, f"{len(row)} fields, the header has {len(header)}", line=line)
        name = row[col["session"]].strip()
        if not name:
            raise DataError(path, "empty session name", line=line)
        session.append(name)
        for j, c in enumerate(("timestamp_s", "x", "y", "z", "heading")):
            if c not in col:
                continue
            try:
                v = float(row[col[c]])
            except ValueError:
                raise DataError(path, f"{c} {row[col[c]]!r} is not a number", line=line) from None
            if not np.isfinite(v):
                raise DataError(path, f"{c} is {v}", line=line)
            values[i, j] = v
    session_arr = np.array(session, dtype=object)
    timestamps = values[:, 0].tolist()
    last: dict[str, float] = {}
    for i, name in enumerate(session):
        if name in last and not timestamps[i] > last[name]:
            raise DataError(path, f"timestamp_s {timestamps[i]!r} of session {name!r} is not after its previous "
                                  f"row ({last[name]!r}); rows of a session must be in time order", line=i + 2)
        last[name] = timestamps[i]
    return Meta(session_arr, values[:, 0].copy(), values[:, 1:4].copy(),
                values[:, 4].copy() if "heading" in col else None,
                np.array([r[col["scan_id"]] for r in body], dtype=object) if "scan_id" in col else None)


class Entry:
    """A descriptor set being built from chunks, for rows [start, stop) of an extraction plan (all of it for a
    cache entry, one contiguous range for a shard)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.chunks = self.path / "chunks"

    def complete(self) -> bool:
        return (self.path / "schema.json").is_file()

    def open(self) -> DescriptorSet:
        return open_set(self.path)

    def chunk_path(self, session: int, start: int, stop: int) -> Path:
        return self.chunks / f"{session:04d}_{start:07d}_{stop:07d}.npy"

    def has_chunk(self, session: int, start: int, stop: int, dim: int | None = None) -> bool:
        p = self.chunk_path(session, start, stop)
        if not p.is_file():
            return False
        try:
            shape = np.load(p, mmap_mode="r").shape
        except Exception:  # a chunk that cannot be read is redone, never trusted
            return False
        return shape[0] == stop - start and (dim is None or shape[1] == dim)

    def write_chunk(self, session: int, start: int, stop: int, descriptors: np.ndarray) -> None:
        write_npy(self.chunk_path(session, start, stop), np.ascontiguousarray(descriptors, dtype=np.float32))

    def chunk_dim(self) -> int | None:
        for p in sorted(self.chunks.glob("*.npy")) if self.chunks.is_dir() else ():
            if _CHUNK.match(p.name):
                try:
                    return int(np.load(p, mmap_mode="r").shape[1])
                except Exception:
                    continue
        return None

    def assemble(self, plan: list[tuple[int, int, int]], meta: Meta, schema: dict) -> DescriptorSet:
        """Join the chunks of `plan` (session, start, stop) into the set, then drop the chunks."""
        blocks = (np.load(self.chunk_path(*c), mmap_mode="r") for c in plan)
        result = write_set(self.path, blocks, meta, schema)
        shutil.rmtree(self.chunks, ignore_errors=True)
        return result


class Cache:
    """Where cache entries live. `Cache(None)` uses $LPRBENCH_CACHE or ./.lprbench-cache."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = cache_root(root)

    def entry(self, method: str, dataset: str, key: str) -> Entry:
        return Entry(self.root / _safe(method) / _safe(dataset) / key[:16])

    def shard(self, method: str, dataset: str, key: str, index: int, count: int) -> Entry:
        return Entry(self.entry(method, dataset, key).path / "shards" / f"{index}-of-{count}")


def merge_shards(shards: list[str | os.PathLike], out: str | os.PathLike) -> DescriptorSet:
    """Join the shard sets of one distributed extraction into a complete set at `out` (e.g. the cache entry).
    The shards must share key and dim and cover rows 0..total-1 exactly once."""
    sets = [open_set(p) for p in shards]
    for s in sets:
        if not s.schema or "shard" not in s.schema:
            raise DataError(s.path / "schema.json", "not a shard (no 'shard' record)")
    first = sets[0].schema
    for s in sets[1:]:
        for field in ("key", "dim", "total"):
            if s.schema.get(field) != first.get(field):
                raise UsageError(f"shards differ in {field}: {sets[0].path} has {first.get(field)!r}, {s.path} "
                                 f"has {s.schema.get(field)!r}")
    sets.sort(key=lambda s: s.schema["shard"]["rows"][0])
    expected = 0
    for s in sets:
        start, stop = s.schema["shard"]["rows"]
        if start != expected:
            raise UsageError(f"shards do not cover rows {expected}..{start - 1} of {first['total']} "
                             f"(next shard: {s.path})")
        expected = stop
    if expected != first["total"]:
        raise UsageError(f"shards cover rows 0..{expected - 1} of {first['total']}; shards are missing")
    schema = {k: v for k, v in first.items() if k != "shard"}
    schema["count"] = first["total"]
    schema["sessions"] = merge_sessions([s.schema["sessions"] for s in sets])
    return write_set(out, (s.descriptors for s in sets), Meta.concat([s.meta for s in sets]), schema)


def merge_sessions(parts: list[list[dict]]) -> list[dict]:
    """Session records of consecutive row ranges, a session split across ranges joined into one."""
    out: list[dict] = []
    for part in parts:
        for s in part:
            if out and out[-1]["name"] == s["name"]:
                out[-1] = dict(out[-1], rows=[out[-1]["rows"][0], s["rows"][1]])
            else:
                out.append(dict(s))
    return out


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]", "_", name) or "_"


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (Path,)):
        return str(obj)
    if isinstance(obj, (tuple, set)):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
