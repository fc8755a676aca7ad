"""The data layer: dataset adapters (HeLiPR, MulRan, NCLT, synthetic), sessions, keyframes and submaps.

    from lprbench.data import load_dataset
    ds = load_dataset("helipr:/data/HeLiPR:ouster?sessions=Roundabout01,Roundabout02")
    ds.frames[0].load(0)   # the first keyframe of the first session, a Scan in the frame of poses[0]
"""

from __future__ import annotations

from lprbench.data.dataset import DataParams, Dataset, load_dataset
from lprbench.data.frames import Frames
from lprbench.data.scan_reader import read_scan
from lprbench.data.types import Scan, Session

__all__ = ["DataParams", "Dataset", "Frames", "Scan", "Session", "load_dataset", "read_scan"]
