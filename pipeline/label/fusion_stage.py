"""The offline stage of a label job: ``--tta N`` views and ``--temporal K`` fusion, in place of ``Batches``.

Each scan's class probabilities come from ``AugmentedSegmenter`` (N views in one network call; one
view is the plain pass). With ``--temporal``, each topic's scans go through a ``TemporalFusion``
window; the items (scans and the records between them) wait in log order until every scan among
them is fused, then go to the writer unchanged, so the output runs as far behind the input as the
window reaches ahead and memory holds the window, never the log.

Poses, per topic, decided at its first scan: for a log, the TF chain from the fixed frame to the
cloud's frame (``pipeline.tf.messages.TfPoses``) when it resolves there; for scan folders and
Parquet, the poses the dataset stores (``pipeline.label.dataset_poses``: the scan schema's ``pose``
column, SemanticKITTI's poses.txt + calib.txt) when the first scan has one; else KISS-ICP
registration (``harpnext.fusion.registration``). A scan whose pose lookup fails later passes
through unfused and is counted (``fallbacks``).
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from pipeline.label.batching import Batches
from pipeline.label.options import LabelOptions
from pipeline.label.plan import _Item
from pipeline.label.writing import _Writer
from pipeline.records import MessageRecord

if TYPE_CHECKING:
    from harpnext import Segmenter
    from harpnext.fusion import FusedScan, ScanVotes, TemporalFusion
    from harpnext.fusion.registration import ScanOdometry
    from harpnext.inference.segmenter import Prediction
    from pipeline.label.dataset_poses import DatasetPoses
    from pipeline.sources import Source

#: seconds between scans assumed until a topic's second scan gives its own
DEFAULT_PERIOD_S = 0.1
#: how the notes name a pose source
_NAMES = {"tf": "TF", "dataset": "dataset", "registration": "registered"}


class PoseLookup(Protocol):
    """``(frame_id, stamp_ns, topic) -> 4x4 sensor -> fixed frame, or None``."""

    def __call__(self, frame_id: str, stamp_ns: int, topic: str) -> np.ndarray | None: ...


@dataclass(eq=False)  # hashed by identity: the window's key for the scan
class _Waiting:
    item: _Item
    pred: Prediction | None = None
    done: bool = True


@dataclass
class _TopicWindow:
    """One topic's fusion state: the first scan (held until the second gives the period), the window."""

    source: str  # "tf", "dataset" or "registration"
    odometry: ScanOdometry | None = None
    window: TemporalFusion | None = None
    first: ScanVotes | None = None
    first_stamp: int = 0
    fallbacks: int = 0  # scans whose TF or dataset pose was missing (labelled unfused)
    first_fallback_ns: int = 0


@dataclass
class OfflineStage:
    """``Batches``' interface (``add``, ``flush``) for the views and the temporal window."""

    seg: Segmenter
    writer: _Writer
    views: int
    neighbours: int  # K each way; 0: no temporal fusion
    poses: PoseLookup | None
    uncertainty: bool
    timings: dict[str, float]
    note: Callable[[str], None]
    batch_size: int = 1  # the plain job's: the views per network call follow from it
    dataset: DatasetPoses | None = None  # a scan folder's or Parquet input's stored poses, before TF
    topics: dict[str, _TopicWindow] = field(default_factory=dict)
    _queue: deque[_Waiting] = field(default_factory=deque)

    def __post_init__(self) -> None:
        from harpnext.inference.tta import AugmentedSegmenter, views_per_forward

        chunk = views_per_forward(self.seg, self.batch_size)
        self.augmented = AugmentedSegmenter(self.seg, self.views, chunk=chunk)

    def add(self, item: _Item) -> None:
        """Label or queue ``item``; hand the writer every item whose scans are all fused."""
        if item.points is None:
            self._queue.append(_Waiting(item))
        else:
            t0 = time.perf_counter()
            probs, valid = self.augmented.probabilities(item.points)
            waiting = _Waiting(item, done=False)
            self._queue.append(waiting)
            if self.neighbours:
                self._push(waiting, probs, valid)
            else:
                self._fused(waiting, probs, valid)
            self.timings["predict"] += time.perf_counter() - t0
        self._release()

    def flush(self) -> None:
        """At the end of the log: fuse what waits with the scans there are, write everything."""
        for topic, state in self.topics.items():
            self._drain(state, final=True)
            if state.fallbacks:
                self.note(
                    f"warning: {topic}: {state.fallbacks} scan(s) had no {_NAMES[state.source]} pose at "
                    "their stamp "
                    f"(first at {state.first_fallback_ns} ns); --temporal labelled them unfused"
                )
        self._release()

    @property
    def pose_sources(self) -> dict[str, str]:
        """Where each topic's poses came from ("tf", "dataset" or "registration")."""
        return {topic: state.source for topic, state in self.topics.items()}

    def _fused(self, waiting: _Waiting, probs: torch.Tensor, valid: torch.Tensor) -> None:
        from harpnext.inference.segmenter import prediction_from_probabilities

        waiting.pred = prediction_from_probabilities(probs, valid, uncertainty=self.uncertainty)
        waiting.done = True

    def _push(self, waiting: _Waiting, probs: torch.Tensor, valid: torch.Tensor) -> None:
        from harpnext.fusion import ScanVotes

        cloud, record = waiting.item.cloud, waiting.item.record
        assert cloud is not None and waiting.item.points is not None and isinstance(record, MessageRecord)
        name = record.channel.topic
        state = self.topics.get(name) or self._new_topic(waiting.item)
        xyz = torch.as_tensor(waiting.item.points[:, :3]).to(probs.device)
        votes = ScanVotes(waiting, xyz, probs, valid, self._pose(state, waiting.item))
        if state.window is None:
            if state.first is None:  # the period is known at the second scan
                state.first, state.first_stamp = votes, cloud.stamp_ns
                return
            period = (cloud.stamp_ns - state.first_stamp) / 1e9
            state.window = self._window(period if period > 0 else DEFAULT_PERIOD_S)
            self._emit(state.window.push(state.first))
            state.first = None
        self._emit(state.window.push(votes))

    def _new_topic(self, item: _Item) -> _TopicWindow:
        assert item.cloud is not None and isinstance(item.record, MessageRecord)
        topic, kind = item.record.channel.topic, "dataset" if self.dataset is not None else "tf"
        if self._lookup(item) is not None:
            state = _TopicWindow(kind)
        else:
            from harpnext.fusion.registration import ScanOdometry

            state = _TopicWindow("registration", ScanOdometry())
            self.note(
                f"{topic}: no {_NAMES[kind]} pose for frame {item.cloud.frame_id!r}; "
                "--temporal registers its scans (KISS-ICP)"
            )
        self.topics[topic] = state
        return state

    def _lookup(self, item: _Item) -> np.ndarray | None:
        """The scan's pose from the dataset (by topic and index) or from TF (by frame and stamp)."""
        cloud, record = item.cloud, item.record
        assert cloud is not None and isinstance(record, MessageRecord)
        if self.dataset is not None:
            return self.dataset(record.channel.topic, record.sequence)
        return self.poses(cloud.frame_id, cloud.stamp_ns, record.channel.topic) if self.poses else None

    def _pose(self, state: _TopicWindow, item: _Item) -> np.ndarray | None:
        assert item.cloud is not None and item.points is not None
        if state.odometry is not None:
            return state.odometry.pose(item.points[:, :3])
        pose = self._lookup(item)
        if pose is None:
            state.fallbacks += 1
            state.first_fallback_ns = state.first_fallback_ns or item.cloud.stamp_ns
        return pose

    def _window(self, period_s: float) -> TemporalFusion:
        from harpnext.fusion import TemporalFusion, flat_mask, movable_mask, neighbour_offsets

        labelset, device = self.seg.preset.labelset, self.seg.device
        offsets = neighbour_offsets(self.neighbours, period_s)
        return TemporalFusion(offsets, movable_mask(labelset, device), flat=flat_mask(labelset, device))

    def _drain(self, state: _TopicWindow, *, final: bool) -> None:
        if state.window is None and state.first is not None:
            state.window = self._window(DEFAULT_PERIOD_S)
            self._emit(state.window.push(state.first))
            state.first = None
        if final and state.window is not None:
            self._emit(state.window.finish())

    def _emit(self, fused: list[FusedScan]) -> None:
        for out in fused:
            waiting = out.key
            assert isinstance(waiting, _Waiting)
            self._fused(waiting, out.probs, out.valid)

    def _release(self) -> None:
        ready = []
        while self._queue and self._queue[0].done:
            w = self._queue.popleft()
            ready.append((w.item, w.pred))
        if ready:
            self.writer.submit(ready)


def label_stage(
    opts: LabelOptions,
    seg: Segmenter,
    writer: _Writer,
    batch_size: int,
    timings: dict[str, float],
    source: Source,
    note: Callable[[str], None],
    *,
    views: int = 1,
    neighbours: int = 0,
) -> Batches | OfflineStage:
    """``Batches`` for a plain job; the ``OfflineStage`` for ``views`` > 1 (``--tta``) or
    ``neighbours`` > 0 (``--temporal``).

    Both counts are checked here, before the first scan is read; with ``--temporal`` a log's TF is
    read first (one extra pass, ``pipeline.tf.messages.tf_poses_for``), a scan folder's or
    Parquet input's stored poses are looked up per scan (``DatasetPoses``).
    """
    if views == 1 and neighbours == 0:
        return Batches(seg, writer, batch_size, opts.uncertainty, timings)
    from harpnext.fusion import neighbour_offsets
    from harpnext.inference.tta import default_views
    from pipeline.tf.messages import tf_poses_for

    default_views(views, seg.preset.width)  # InputError for N out of range
    if neighbours:
        neighbour_offsets(neighbours, DEFAULT_PERIOD_S)  # InputError for K out of range
    from pipeline.label.dataset_poses import DatasetPoses
    from pipeline.sources.scan_meta import ScanMetaSource

    poses = tf_poses_for(source, opts.input, opts.salvage, note) if neighbours else None
    dataset = DatasetPoses(source) if neighbours and isinstance(source, ScanMetaSource) else None
    return OfflineStage(
        seg, writer, views, neighbours, poses, opts.uncertainty, timings, note, batch_size, dataset
    )


def offline_metadata(stage: Batches | OfflineStage) -> dict[str, str]:
    """The ``harpnext`` record's keys for the offline settings; none for a plain job."""
    if not isinstance(stage, OfflineStage):
        return {}
    windows = {t: s.window for t, s in stage.topics.items() if s.window is not None}
    return {
        "tta_views": str(stage.views),
        "temporal_neighbours": str(stage.neighbours),
        "temporal_offsets": json.dumps({t: list(w.offsets) for t, w in windows.items()}),
        "pose_source": json.dumps(stage.pose_sources),
        "pose_fallbacks": json.dumps({t: s.fallbacks for t, s in stage.topics.items() if s.fallbacks}),
    }
