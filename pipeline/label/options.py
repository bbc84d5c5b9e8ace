"""What a label job is asked to do (:class:`LabelOptions`) and what it did (:class:`LabelSummary`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.packets.velodyne_settings import VelodyneSettings

if TYPE_CHECKING:
    from pipeline.label.uncertainty import ScanUncertainty
    from pipeline.sources.damage import Damage

#: the undecodable messages the summary text lists by name; the rest are counted
LISTED_BAD_MESSAGES = 20


@dataclass
class LabelOptions:
    """Everything ``harpnext label`` accepts (see ``pipeline/commands/label.py``)."""

    input: Path | str  # a URL string: an MCAP on an object store, read in place (the fleet)
    output: Path | str  # a URL string: an object-store key, written in a multipart upload
    weights: Path | None = None
    preset: str | None = None
    device: str = "auto"
    precision: str = "auto"  # fp16 on CUDA, bf16 on CPUs with bf16 units, else fp32
    batch_size: int | None = None  # None: harpnext.inference.batch_size.auto_batch_size
    topics: tuple[str, ...] = ()
    labelled_suffix: str = "/labelled"
    compression: str = "zstd"
    compression_level: int | None = None  # None: the compression's default (pipeline/sinks/mcap_writer.py)
    intensity_scale: float | None = None
    salvage: bool = False
    bad_messages: str = "fail"  # "skip": copy an undecodable scan through unlabelled, list it, go on
    overwrite: bool = False
    quiet: bool = False
    progress: bool | None = None  # None: when stderr is a terminal and not quiet
    queue_size: int = 0  # decode queue when the I/O runs on threads (CUDA); 0: 4 x batch_size records
    review_scans: int = 0  # keep the N scans with the lowest mean score in LabelSummary.review
    color: bool = True  # labelled clouds carry class colours (rgb / red, green, blue, alpha)
    uncertainty: bool = False  # labelled clouds / rows carry per-point entropy
    low_score_threshold: float = 0.5  # per-scan share of points below this score (pipeline/uncertainty.py)
    sensor_metadata: Path | None = None  # Ouster metadata JSON for packet logs and pcaps
    calibration: Path | None = None  # Velodyne calibration YAML (the ROS driver's layout)
    sensor_model: str | None = None  # Velodyne model; None: read from the packets
    velodyne_timing: str = "firing"  # VLS-128 azimuths: "firing" or "ros-driver" (packets/velodyne_timing)
    format: str | None = None  # output format; None: by suffix (see pipeline.sinks.base.FORMATS)
    fields: str | None = None  # column layout of headerless scan files ("x,y,z,intensity,...")
    compile: bool = False  # the network through torch.compile (harpnext.inference.compiled)
    tta: int = 1  # views of each scan, probabilities averaged (harpnext.inference.tta); 1: one pass
    temporal: int = 0  # neighbour scans each way fused with each scan (harpnext.fusion); 0: none
    row_fill: str = "auto"  # virtual points in a sparse sensor's empty rows (harpnext.model.row_fill)
    overlap: bool | None = None  # decode and write on threads of their own; None: off the CPU (io_on_threads)
    # fsspec keyword arguments of every object-store URL (pipeline.object_store.storage_options);
    # may hold secrets: out of the repr, the fleet's resume key and report
    storage_options: dict[str, Any] | None = field(default=None, repr=False)

    def velodyne(self) -> VelodyneSettings | None:
        """The Velodyne decoder settings these options name; None: the decoder's defaults."""
        if self.calibration is None and self.sensor_model is None and self.velodyne_timing == "firing":
            return None
        return VelodyneSettings(
            model=self.sensor_model, calibration=self.calibration, timing=self.velodyne_timing
        )


@dataclass
class LabelSummary:
    """What a job did; ``timings``: seconds reading and decoding, in ``Segmenter.predict``, and
    encoding and writing (on CUDA the first and last run on threads of their own, beside it)."""

    output: Path
    scans: int = 0
    points: int = 0
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    class_counts: np.ndarray = field(default_factory=lambda: np.zeros(256, dtype=np.int64))
    class_names: tuple[str, ...] = ()
    wall_s: float = 0.0
    timings: dict[str, float] = field(
        default_factory=lambda: {"read_decode": 0.0, "predict": 0.0, "encode_write": 0.0}
    )
    salvaged_at: str | None = None
    salvage_reason: str = ""  # why --salvage stopped reading (the corrupt log's message, no path)
    damage: list[Damage] = field(default_factory=list)  # regions --salvage skipped
    bad_messages: list[tuple[str, int, str]] = field(default_factory=list)  # (topic, log_time, reason)
    weights: str = ""
    weights_sha256: str | None = None
    # the lowest-scoring scans, (mean score, topic, log time ns), when LabelOptions.review_scans > 0
    review: list[tuple[float, str, int]] = field(default_factory=list)
    scan_uncertainty: list[ScanUncertainty] = field(default_factory=list)  # one per scan, in log order

    @property
    def scans_per_s(self) -> float:
        return self.scans / self.wall_s if self.wall_s > 0 else 0.0

    def class_shares(self) -> dict[str, float]:
        total = max(int(self.class_counts.sum()), 1)
        out = {name: self.class_counts[i] / total for i, name in enumerate(self.class_names)}
        out["ignored"] = self.class_counts[255] / total
        return out

    def format(self) -> str:
        """The text the CLI prints at the end of a job: scans, topics, classes, what was skipped."""
        lines = [
            f"labelled {self.scans} scans ({self.points:,} points) on {len(self.topics)} topic(s) in "
            f"{self.wall_s:.2f} s ({self.scans_per_s:.2f} scans/s) -> {self.output}"
        ]
        for topic, n in self.topics.items():
            lines.append(f"  {topic}: {n} scans")
        shares = sorted(self.class_shares().items(), key=lambda kv: -kv[1])
        lines.append("  classes: " + ", ".join(f"{k} {v:.1%}" for k, v in shares if v > 0))
        return "\n".join(lines + self._bad_message_lines() + self._salvage_lines())

    def _bad_message_lines(self) -> list[str]:
        """The undecodable messages copied through unlabelled (--bad-messages skip), the first listed."""
        if not self.bad_messages:
            return []
        listed = self.bad_messages[:LISTED_BAD_MESSAGES]
        lines = [f"  skipped {len(self.bad_messages)} undecodable message(s), copied through unlabelled:"]
        lines.extend(f"    {topic} at log time {t}: {why}" for topic, t, why in listed)
        if len(self.bad_messages) > LISTED_BAD_MESSAGES:
            more = len(self.bad_messages) - LISTED_BAD_MESSAGES
            lines.append(f"    ... and {more} more (all in the harpnext metadata)")
        return lines

    def _salvage_lines(self) -> list[str]:
        """What --salvage recovered and lost, as one line (nothing when the log was whole)."""
        line = self.salvage_line()
        return [f"  {line}"] if line else []

    def salvage_line(self) -> str | None:
        """``salvaged: N scans labelled, what was lost; why: ...``: the one account of a damaged log
        (the summary's line, and the error when nothing before the damage could be labelled)."""
        if self.damage:
            from pipeline.sources.damage import damage_total

            n_bytes, n_msgs = damage_total(self.damage)
            lost = "an unknown number of" if n_msgs is None else str(n_msgs)
            regions = "; ".join(f"bytes {d.start}-{d.end}: {d.what}" for d in self.damage[:3])
            more = f"; and {len(self.damage) - 3} more" if len(self.damage) > 3 else ""
            return (
                f"salvaged: {self.scans} scans labelled; scans lost: not known ({n_bytes} bytes and {lost} "
                f"messages of any topic skipped); why: {len(self.damage)} damaged region(s): {regions}{more}"
            )
        if self.salvaged_at:
            why = self.salvage_reason or f"the input breaks at {self.salvaged_at}"
            return (
                f"salvaged: {self.scans} scans labelled; scans lost: those from {self.salvaged_at} on; "
                f"why: {why}"
            )
        return None
