"""Generalisation protocol (ImLPR paper): the intra-session protocol over several datasets, without retraining
(MulRan DCC single scans; NCLT and HeLiPR Roundabout-V accumulated into submaps; each dataset's own spec says
how). Each pair carries its `dataset`; the summary holds each dataset's average.
"""

from __future__ import annotations

from lprbench.metrics import average
from lprbench.protocols.base import Outcome, Protocol
from lprbench.protocols.intra import IntraConfig, intra_pairs


class Generalization(Protocol):
    name = "generalization"
    Config = IntraConfig  # the intra-session windows, applied to every dataset
    multi_dataset = True

    def evaluate(self, source, *, convention: str, search=None, progress: bool = False) -> Outcome:
        pairs, per_dataset = [], {}
        for dataset in source.datasets():
            got = intra_pairs(dataset, self.config, convention=convention, search=search,
                              tags={"dataset": dataset.name}, progress=progress)
            per_dataset[dataset.name] = average([p.metrics for p in got])
            pairs += got
        return Outcome(pairs, {"datasets": per_dataset})
