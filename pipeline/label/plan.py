"""The topic plan: per channel, whether its clouds are labelled and how their intensity is scaled.

Intensity scaling (``intensity_scale=None``, the default rule, per topic, decided on its first scan):
the field is looked up as intensity, i, reflectivity, remission, reflectance (any case, or with
CloudCompare's ``scalar_`` prefix); its raw full scale is read from the first scan's values by
``pipeline.pointcloud.intensity.source_range`` (8-bit field 0..255; within 0..1; a float within 0..2
as a 0..1 reflectance; within 0..255; within 0..65535), and values are scaled from it to the preset's
training range (nuScenes 0..255, SemanticKITTI 0..1). When no rule fits, or the values are ≈ 0 on
the scale found, one warning per topic says so. An explicit ``intensity_scale`` multiplies raw values
instead. A cloud without an intensity field gets 0 and one warning per topic. ``rules`` says per
topic which rule was applied (the output metadata's ``intensity``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import LogError
from pipeline.packets import is_packet_schema
from pipeline.pointcloud import (
    Cloud,
    CloudDecodeError,
    Codec,
    codec_for,
    find_intensity,
    is_pointcloud_schema,
    xyz_intensity,
)
from pipeline.pointcloud.codec import intensity_names_text
from pipeline.pointcloud.intensity import SourceRange, source_range
from pipeline.sinks import LabelledScan
from pipeline.sources import ChannelInfo, MessageRecord, Record

if TYPE_CHECKING:
    from harpnext.presets import Preset


@dataclass
class _Topic:
    """One channel's decisions: its codec, whether it is labelled, its intensity field and scale."""

    codec: Codec | None
    selected: bool
    decided: bool = False
    intensity: str | None = None
    scale: float = 1.0
    frames: int = 0


@dataclass
class _Item:
    """One record of the log on its way to the sink; ``points`` set when the network labels it."""

    record: Record
    topic: _Topic | None = None
    cloud: Cloud | None = None
    points: np.ndarray | None = None  # (N,4) float32 x, y, z, intensity in the preset's scale
    frame_index: int = 0
    position: float | None = None  # fraction of the log read when this record was read
    copy: bool = True  # False for the clouds assembled from packets: labelled, not copied

    def labelled(
        self,
        labels: np.ndarray,
        scores: np.ndarray,
        entropy: np.ndarray | None,
        mean_score: float,
        low_score_share: float,
    ) -> LabelledScan:
        """This scan with the network's result, for :meth:`pipeline.sinks.Sink.add_scan`."""
        rec, topic, cloud, points = self.record, self.topic, self.cloud, self.points
        assert isinstance(rec, MessageRecord) and cloud is not None and points is not None  # a scan
        assert topic is not None and topic.codec is not None
        return LabelledScan(
            rec,
            cloud,
            topic.codec,
            points,
            labels,
            scores,
            self.frame_index,
            entropy,
            mean_score,
            low_score_share,
        )


def _auto_range(cloud: Cloud, name: str) -> SourceRange:
    """The raw range of intensity field ``name`` in ``cloud`` (the topic's first scan)."""
    return source_range(cloud.column(name))


def _rule_text(name: str, found: SourceRange, scale: float, intensity_max: float) -> str:
    """``rules``' entry: ``"intensity 0..1 x 255 -> 0..255"``, the reason added where the range does
    not say it by itself (``"reflectance 0..1 (0..1.9: a reflectance, ...) x 255 -> 0..255"``)."""
    why = "" if found.plain else f" ({found.reason})"
    return f"{name} 0..{found.full_scale:g}{why} x {scale:g} -> 0..{intensity_max:g}"


class TopicPlan:
    """Decides per channel whether and how to label it; runs on the decode thread."""

    def __init__(
        self,
        topics: tuple[str, ...],
        intensity_max: float,
        intensity_scale: float | None,
        suffix: str,
        note: Callable[[str], None],
        preset: Preset | None = None,
    ):
        self.preset = preset  # when given: warn once per topic if the sensor does not fit it
        self.named = set(topics)
        self.intensity_max = intensity_max
        self.intensity_scale = intensity_scale
        self.suffix = suffix
        self.note = note
        self.by_channel: dict[int, _Topic] = {}
        self.seen_topics: dict[str, str] = {}
        self.rules: dict[str, str] = {}
        self.skip_bad = False  # --bad-messages skip
        self.bad: list[tuple[str, int, str]] = []

    def _topic(self, rec: MessageRecord) -> _Topic:
        """The channel's decisions, made on its first message."""
        t = self.by_channel.get(rec.channel.id)
        if t is None:
            ch = rec.channel
            self.seen_topics[ch.topic] = ch.schema_name
            codec = self._codec(ch)
            selected = codec is not None and (ch.topic in self.named if self.named else True)
            t = _Topic(codec, selected)
            self.by_channel[ch.id] = t
        return t

    def _codec(self, ch: ChannelInfo) -> Codec | None:
        """The channel's point-cloud codec; None for other messages, refused on a topic named to label."""
        codec = None
        if ch.schema is not None and is_pointcloud_schema(ch.schema.name):
            codec = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
        if ch.topic in self.named and codec is None and not is_packet_schema(ch.schema_name):
            raise LogError(
                f"topic {ch.topic} carries {ch.schema_name or 'schemaless'} "
                f"({ch.message_encoding}) messages, not a supported point cloud "
                "(sensor_msgs/PointCloud2 in ros1/cdr, foxglove.PointCloud in protobuf/json)"
            )
        return codec

    def _decide(self, topic: str, t: _Topic, cloud: Cloud) -> None:
        """On a topic's first scan: skip an already labelled topic, else pick its intensity rule."""
        t.decided = True
        names = cloud.field_names
        if not self.named and ("label" in names or topic.endswith(self.suffix)):
            t.selected = False
            self.note(
                f"skipping {topic}: its clouds already carry a label field (name it with --topic to label it)"
            )
            return
        if self.preset is not None:
            from pipeline.info.preset_advice import cloud_fit_warning

            warning = cloud_fit_warning(cloud, self.preset)
            if warning:
                self.note(f"warning: {topic}: {warning}")
        t.intensity = find_intensity(names)
        if t.intensity is None:
            t.scale = 0.0
            self.rules[topic] = "none (0)"
            self.note(
                f"warning: {topic} has no intensity field (looked for {intensity_names_text()}); "
                "labelling with intensity 0"
            )
        elif self.intensity_scale is not None:
            t.scale = float(self.intensity_scale)
            self.rules[topic] = f"{t.intensity} x {t.scale:g} (--intensity-scale)"
        else:
            found = _auto_range(cloud, t.intensity)
            t.scale = self.intensity_max / found.full_scale
            self.rules[topic] = _rule_text(t.intensity, found, t.scale, self.intensity_max)
            if not found.fits:
                self.note(f"warning: {topic}: intensity field {t.intensity!r}: {found.warning()}")

    def _decode(self, rec: MessageRecord, t: _Topic) -> Cloud | None:
        """The record's cloud; None for an undecodable one under --bad-messages skip (listed in ``bad``)."""
        topic = rec.channel.topic
        assert t.codec is not None  # a selected topic has one
        try:
            cloud = t.codec.decode(rec.data)
            if t.decided and t.intensity is not None and t.intensity not in cloud.field_names:
                raise CloudDecodeError(f"no {t.intensity!r} field, unlike the topic's first scan")
        except LogError as exc:
            if self.skip_bad:
                self.bad.append((topic, rec.log_time, " ".join(str(exc).split())))
                return None
            raise LogError(
                f"cannot decode the {rec.channel.schema_name} message on {topic} at log time "
                f"{rec.log_time}: {exc}",
                hint="pass --bad-messages skip to copy such messages through unlabelled and go on",
            ) from exc
        return cloud

    def prepare(self, rec: Record) -> _Item:
        """``rec`` as an item: decoded and scaled when its topic is labelled, else to be copied."""
        if not isinstance(rec, MessageRecord):
            return _Item(rec)
        t = self._topic(rec)
        if not t.selected:
            return _Item(rec)
        cloud = self._decode(rec, t)
        if cloud is None:
            return _Item(rec)  # copied through unlabelled
        if not t.decided:
            self._decide(rec.channel.topic, t, cloud)
            if not t.selected:
                return _Item(rec)
        points = xyz_intensity(cloud, t.intensity, t.scale)
        item = _Item(rec, t, cloud, points, t.frames)
        t.frames += 1
        return item
