"""Where geometric re-rankers read local features: LocalFeatureSource maps a session's rows to its scans,
computes each scan once while held, batches by the method's batch size and evicts the least recently used."""

from __future__ import annotations

import numpy as np
import pytest
from engine_worlds import ToyL2, small_dataset

from lprbench import pipeline
from lprbench.cache import Cache
from lprbench.errors import UsageError
from lprbench.local_features import LocalFeatureSource
from lprbench.methods.base import LocalFeatures
from lprbench.rerank import create_reranker


class ToyLocal(ToyL2):
    """Local features that name their scan: one patch whose point is (timestamp, 0, 0)."""

    def __init__(self, config=None):
        super().__init__(config)
        self.batches = []

    def local_features(self, scans):
        self.batches.append(len(scans))
        return [LocalFeatures(np.ones((1, 2), np.float32), np.array([[s.timestamp, 0, 0]], np.float32),
                              np.zeros(1, np.int64)) for s in scans]


def test_rows_map_to_their_session_scans_computed_once_and_evicted_lru():
    dataset = small_dataset(sessions=2, samples=10)
    method = ToyLocal()
    source = LocalFeatureSource(method, dataset, capacity=6)
    second = source.rows(slice(10, 20))  # session s1's rows in the set
    got = second(np.array([3, 0, 3]))
    assert [f.points[0, 0] for f in got] == [dataset.frames[1].timestamps[k] for k in (3, 0, 3)]
    assert source.computed == 2 and method.batches == [2]  # row 3 asked twice, described once
    first = source.rows(np.arange(10))
    first(np.arange(6))  # 6 more rows: batches of batch_size 4, then 2; the 2 rows of s1 are evicted
    assert method.batches == [2, 4, 2] and source.computed == 8
    second(np.array([3]))
    assert source.computed == 9  # evicted, so described again
    assert source.record()["capacity_scans"] == 6


def test_patch_reranking_is_refused_where_no_local_features_exist(tmp_path):
    """Before any extraction: a method without local features, `score` (no scans)."""
    patches = create_reranker("imlpr_patches")
    with pytest.raises(UsageError, match="toy does not give"):
        pipeline.run(ToyL2(), "inter", small_dataset(sessions=2, samples=4), out=tmp_path / "r",
                     cache=Cache(tmp_path / "cache"), progress=False, echo=lambda _: None, rerank=patches)
    with pytest.raises(UsageError, match="only with `lprbench run`"):
        pipeline.score(tmp_path / "nothing", "inter", out=tmp_path / "r", rerank=patches, echo=lambda _: None)
    assert not (tmp_path / "r").exists()


def test_a_method_gives_local_features_exactly_when_it_implements_them():
    assert ToyLocal().has_local_features and not ToyL2().has_local_features
    with pytest.raises(UsageError, match="gives no per-scan local features"):
        ToyL2().local_features([])
