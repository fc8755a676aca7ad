"""Reading one scan file of a named format, outside any session (e.g. `lprbench project FILE.bin`)."""

from __future__ import annotations

from pathlib import Path

from lprbench.data.types import FORMATS, Scan
from lprbench.errors import DataError, UsageError, choices_message


def read_scan(path: str | Path, fmt: str, timestamp: float = 0.0) -> Scan:
    """The scan in `path`, decoded as `fmt` (one of FORMATS), in the sensor frame (NCLT turned z-up)."""
    if fmt not in FORMATS:
        raise UsageError(choices_message("format", fmt, FORMATS))
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "scan file not found")
    if fmt.startswith("helipr-"):
        from lprbench.data.helipr import read_scan as read
        return read(path, fmt, timestamp)
    if fmt == "mulran":
        from lprbench.data.mulran import read_scan as read
    else:
        from lprbench.data.nclt import read_scan as read
    return read(path, timestamp)
