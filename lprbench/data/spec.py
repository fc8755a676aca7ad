"""Dataset specs and the adapter registry.

A spec names a dataset adapter, where its data lies and options: ``NAME:LOCATION[?key=value&key=value...]``,
e.g. ``helipr:/data/HeLiPR/Roundabout01:ouster``, ``nclt:/data/NCLT?sessions=2012-01-08,2012-01-15`` or
``synth:town?sessions=3&sensor=os2-128&seed=0``. The adapter module ``lprbench.data.<NAME>`` exposes
``open_sessions(location, options) -> list[Session]`` and ``OPTIONS`` (the option names it accepts); it is
imported only when a spec names it, so an adapter's dependencies never burden the others.

Options that shape the place-recognition samples rather than the reading (keyframe spacing, submaps) are
generic: ``load_dataset`` handles them for every adapter (GENERIC_OPTIONS).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

from lprbench.data.folders import identify
from lprbench.errors import UsageError, choices_message

# dataset name -> adapter module, imported lazily
DATASETS: dict[str, str] = {
    "helipr": "lprbench.data.helipr",
    "mulran": "lprbench.data.mulran",
    "nclt": "lprbench.data.nclt",
    "synth": "lprbench.data.synth",
}

# Options every dataset accepts; load_dataset maps them onto DataParams.
GENERIC_OPTIONS: dict[str, str] = {
    "keyframe": "keyframe spacing D in metres (3-D distance to the last kept scan), default 3",
    "window": "submap window W in seconds: a submap accumulates the scans of [t - W, t], default 5",
    "reference": "frame a submap is expressed in: keyframe | first | middle | last, default keyframe",
    "stationary": "scans that moved less than this (m) since the last scan taken into a submap are skipped, "
    "default 0.1",
    "voxel": "voxel size (m) for downsampling submaps, 0 = off (default)",
    "accumulate": "on | off | auto: submaps or single scans; auto = submaps for the sparse sensors "
    "(HeLiPR Velodyne, NCLT), as the ImLPR paper",
}


@dataclass(frozen=True)
class Spec:
    """A parsed dataset spec."""

    text: str  # the spec as given
    dataset: str  # registry name
    location: str  # adapter-specific: a folder (with a sensor suffix for helipr) or a synthetic world name
    options: dict[str, str] = field(default_factory=dict)


def parse_spec(text: str) -> Spec:
    """Split ``NAME:LOCATION[?key=value&...]``; the dataset name must be registered."""
    if not isinstance(text, str) or not text.strip():
        raise UsageError("empty dataset spec; expected NAME:LOCATION[?key=value&...], e.g. "
                         "'helipr:/data/HeLiPR/Roundabout01:ouster'")
    body, _, query = text.strip().partition("?")
    name, sep, location = body.partition(":")
    if not sep or name not in DATASETS:
        hint = ""
        if not sep or "/" in name or name.startswith("."):
            hint = (" (a spec starts with the dataset name, e.g. 'helipr:/data/HeLiPR/Roundabout01:ouster', "
                    "'mulran:/data/MulRan/DCC01', 'nclt:/data/NCLT/2012-01-08', 'synth:town?sessions=3')")
            folder = next((Path(p) for p in (body, body.rpartition(":")[0]) if p and Path(p).is_dir()), None)
            found = identify(folder) if folder is not None else None
            if found:
                hint += f"; {body}: {found}"
        raise UsageError(choices_message("dataset", name if sep else text, DATASETS) + hint)
    if not location:
        raise UsageError(f"dataset spec {text!r} has no location after '{name}:'")
    return Spec(text, name, location, _parse_options(text, query))


def _parse_options(text: str, query: str) -> dict[str, str]:
    options: dict[str, str] = {}
    if not query:
        return options
    for item in query.split("&"):
        if not item:
            continue
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key:
            raise UsageError(f"dataset spec {text!r}: option {item!r} is not key=value")
        if key in options:
            raise UsageError(f"dataset spec {text!r}: option {key!r} given twice")
        options[key] = value
    return options


def get_adapter(name: str) -> ModuleType:
    """The adapter module of a registered dataset, imported on first use."""
    if name not in DATASETS:
        raise UsageError(choices_message("dataset", name, DATASETS))
    return importlib.import_module(DATASETS[name])


def check_options(spec: Spec, adapter_options) -> None:
    """Unknown options are a usage error that lists every valid one."""
    valid = set(GENERIC_OPTIONS) | set(adapter_options)
    for key in spec.options:
        if key not in valid:
            raise UsageError(f"dataset spec {spec.text!r}: " + choices_message(f"{spec.dataset} option", key, valid))


def float_option(options: dict[str, str], key: str, default: float, *, minimum: float = 0.0) -> float:
    """A numeric option, at least `minimum`; a malformed value is a usage error naming the option."""
    if key not in options:
        return default
    raw = options[key]
    try:
        value = float(raw)
    except ValueError:
        raise UsageError(f"option {key}={raw!r}: not a number") from None
    if not value >= minimum or value == float("inf"):
        raise UsageError(f"option {key}={raw!r}: must be a finite number >= {minimum:g}")
    return value


def choice_option(options: dict[str, str], key: str, default: str, valid) -> str:
    value = options.get(key, default)
    if value not in valid:
        raise UsageError(f"option {key}: " + choices_message("value", value, valid))
    return value


def list_option(options: dict[str, str], key: str) -> list[str] | None:
    """A comma-separated list (e.g. sessions=Roundabout01,Roundabout02); None when absent."""
    if key not in options:
        return None
    items = [s.strip() for s in options[key].split(",") if s.strip()]
    if not items:
        raise UsageError(f"option {key}= is empty; give a comma-separated list")
    if len(set(items)) != len(items):
        raise UsageError(f"option {key}={options[key]!r} names a session twice")
    return items
