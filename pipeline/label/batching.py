"""Scans gathered into batches of ``batch_size`` for one network call each, then handed to the writer.

The records between the scans travel in the batch, so that the writer keeps the log's order; a
record with no scan waiting before it is written through at once.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from pipeline.label.plan import _Item
from pipeline.label.writing import _Writer

if TYPE_CHECKING:
    from harpnext import Segmenter
    from harpnext.inference.segmenter import Prediction


class Batches:
    """Collects items until ``batch_size`` scans wait, labels them in one ``predict``, submits them."""

    def __init__(
        self, seg: Segmenter, writer: _Writer, batch_size: int, uncertainty: bool, timings: dict[str, float]
    ):
        self.seg, self.writer, self.batch_size = seg, writer, batch_size
        self.uncertainty = uncertainty  # predict per-point entropy too
        self.timings = timings  # adds the seconds in predict to timings["predict"]
        self.pending: list[_Item] = []
        self.scans = 0  # items in pending with points

    def add(self, item: _Item) -> None:
        """Queue ``item``; label the batch once it holds ``batch_size`` scans."""
        if item.points is None and self.scans == 0:
            self.writer.submit([(item, None)])  # nothing waits on the network: write it through
            return
        self.pending.append(item)
        if item.points is not None:
            self.scans += 1
            if self.scans >= self.batch_size:
                self.flush()

    def flush(self) -> None:
        """Label the scans waiting (if any) and submit every pending item with its result."""
        scans = [it for it in self.pending if it.points is not None]
        t0 = time.perf_counter()
        preds = self._predict([it.points for it in scans if it.points is not None]) if scans else []
        self.timings["predict"] += time.perf_counter() - t0
        by_id = {id(it): p for it, p in zip(scans, preds, strict=False)}
        self.writer.submit([(it, by_id.get(id(it))) for it in self.pending])
        self.pending.clear()
        self.scans = 0

    def _predict(self, batch: list[np.ndarray]) -> list[Prediction]:
        if self.uncertainty:
            return self.seg.predict(batch, uncertainty=True)
        return self.seg.predict(batch)
