"""The command-line options more than one command declares, each written once.

``LabelFlags`` holds the options of the labelling job that ``harpnext label`` and ``harpnext
fleet`` both take (see :mod:`pipeline.commands.option_group`); the aliases below it are options
other commands share word for word.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from harpnext.presets import PRESETS
from pipeline.packets.velodyne_settings import TIMINGS

if TYPE_CHECKING:
    from pipeline.label import LabelOptions

WeightsOpt = Annotated[
    Path | None,
    typer.Option(
        "--weights",
        "-w",
        help="harpnext safetensors weights (default: the bundled demo weights, if installed).",
    ),
]
PresetOpt = Annotated[
    str | None, typer.Option("--preset", help="Require weights of this preset: " + ", ".join(PRESETS) + ".")
]
DeviceOpt = Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")]
PrecisionOpt = Annotated[
    str,
    typer.Option(
        "--precision",
        help="auto (fp16 on CUDA, bf16 on CPUs with AMX/AVX-512 BF16, else fp32), fp32, bf16 or fp16.",
    ),
]
BatchSizeOpt = Annotated[
    int | None,
    typer.Option(
        "--batch-size",
        "-b",
        min=1,
        help="Scans per network call (default: 1 on a CPU; on CUDA what the free memory holds, <= 16).",
    ),
]
TopicsOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--topic",
        "-t",
        help="Label only this topic (repeatable). Default: every PointCloud2 / foxglove.PointCloud topic "
        "whose clouds carry no label field.",
    ),
]
LabelledSuffixOpt = Annotated[
    str, typer.Option("--labelled-suffix", help="Suffix of the labelled output topics.")
]
CompressionOpt = Annotated[
    str,
    typer.Option(
        "--compression",
        help="MCAP chunk / Parquet compression: zstd, lz4 or none. The chunks of an MCAP input "
        "that are already in it are copied as they are, not compressed again.",
    ),
]
CompressionLevelOpt = Annotated[
    int | None,
    typer.Option(
        "--compression-level",
        help="zstd -7..22 (default 1, as MCAP's C++ writer; 3 compresses about 2x slower for 2-6 % "
        "fewer bytes; negative levels are faster still), lz4 0..16 (default 0), for the chunks "
        "this job compresses. Parquet: passed to pyarrow (default: its own).",
    ),
]
IntensityScaleOpt = Annotated[
    float | None,
    typer.Option(
        "--intensity-scale",
        help="Multiply raw intensity by this instead of the automatic rule (the raw range read from the "
        "first scan's values: 8-bit, 0..1, a 0..2 reflectance, 0..255 or 0..65535, scaled to the preset's "
        "range; info shows it).",
    ),
]
SalvageOpt = Annotated[
    bool,
    typer.Option(
        "--salvage",
        help="On a truncated/corrupt log, label every complete message before the damage and write a "
        "valid output.",
    ),
]
BadMessagesOpt = Annotated[
    str,
    typer.Option(
        "--bad-messages",
        help="fail (the default of label and fleet alike): stop the log at an undecodable point cloud "
        "(label exits 1; fleet quarantines that log with the reason and goes on); skip: copy it through "
        "unlabelled, go on, and list it (topic, log time, reason) in the summary and the harpnext metadata. "
        "A scan is left unlabelled only when asked; fleet --retry-failed --bad-messages skip relabels just "
        "the quarantined logs.",
    ),
]
SensorMetadataOpt = Annotated[
    Path | None,
    typer.Option(
        "--sensor-metadata",
        help="Ouster sensor metadata JSON, for packet logs without a metadata topic and for pcaps "
        "(default: the log's metadata topic; for a pcap, NAME.json beside it).",
    ),
]
CalibrationOpt = Annotated[
    Path | None,
    typer.Option(
        "--calibration",
        help="Velodyne calibration YAML in the ROS driver's layout (per-laser rotation, vertical "
        "correction, offsets), for packet logs and pcaps (default: velodyne-decoder's for the model).",
    ),
]
SensorModelOpt = Annotated[
    str | None,
    typer.Option(
        "--sensor-model",
        help="Velodyne model of packet logs and pcaps, e.g. VLP16, HDL32E, VLS128 (default: read from "
        "the packets; VLP-16s whose old firmware writes the HDL-32E byte are recognised by their firing "
        "pattern).",
    ),
]
VelodyneTimingOpt = Annotated[
    str,
    typer.Option(
        "--velodyne-timing",
        help=f"VLS-128 azimuths, {' or '.join(TIMINGS)}: firing turns each laser by its firing time "
        "in the sequence (the physical timing, velodyne-decoder's); ros-driver as nebula and "
        "velodyne_pointcloud do, which leave lasers 0-95 unturned (up to 0.12 deg), to compare with a "
        "ROS stack's clouds.",
    ),
]
ColorOpt = Annotated[
    bool,
    typer.Option(
        "--color/--no-color",
        help="Labelled clouds carry each class's colour (PointCloud2: packed float32 rgb; "
        "foxglove.PointCloud: red, green, blue, alpha) so Foxglove shows the classes.",
    ),
]
UncertaintyOpt = Annotated[
    bool,
    typer.Option(
        "--uncertainty", help="Also write each point's softmax entropy (0..1) as an 'entropy' field."
    ),
]
LowScoreOpt = Annotated[
    float,
    typer.Option(
        "--low-score",
        min=0.0,
        max=1.0,
        help="Per scan, the share of points scored below this is recorded (with the mean score).",
    ),
]
CompileOpt = Annotated[
    bool,
    typer.Option(
        "--compile",
        help="Run the network through torch.compile: measured 1.16-1.40x faster per bf16 scan on a "
        "2-core CPU once built (fp32: within the noise), but each new point-count size compiles first "
        "(15-60 s on 2 cores); for long jobs. Needs a C++ compiler (CPU) or Triton (CUDA).",
    ),
]
TtaOpt = Annotated[
    int,
    typer.Option(
        "--tta",
        help="Test-time augmentation: N views of each scan (identity, mirror, mirrors half a column off "
        "the pixel grid, ...) batched as the plain job's scans, their probabilities fused (geometric "
        "mean; score and entropy from them); 1 to 8.",
    ),
]
TemporalOpt = Annotated[
    int,
    typer.Option(
        "--temporal",
        help="Fuse each scan with K scans each way spread over 0.2-2 s (K=4), brought into its frame by "
        "the log's /tf poses (a scan folder's or Parquet's own poses), else by KISS-ICP registration; "
        "movable classes are not smeared; 0 to 8.",
    ),
]
RowFillOpt = Annotated[
    str,
    typer.Option(
        "--row-fill",
        help="Virtual points in the range-image rows a sensor with fewer beams than the weights' leaves "
        "empty (a VLP-16 on nuScenes weights): they fill pixels only and are never written. auto fills "
        "the scans whose beams skip rows, on every scan, off none.",
    ),
]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar, no summary.")]
StorageOptionsOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--storage-options",
        help="Object-store (s3://) filesystem option KEY=VALUE, repeatable, passed to fsspec/s3fs for "
        "every input, output and fleet worker of the run, e.g. key=ID, secret=SECRET, "
        "client_kwargs.endpoint_url=http://127.0.0.1:5000 (a dotted KEY nests; a VALUE is JSON when it "
        "parses, else a string). Over the AWS configuration (environment, profile); never printed.",
    ),
]


@dataclass(frozen=True)
class LabelFlags:
    """The labelling job's options on the command line; the field names are ``LabelOptions``'s."""

    weights: WeightsOpt = None
    preset: PresetOpt = None
    device: DeviceOpt = "auto"
    precision: PrecisionOpt = "auto"
    batch_size: BatchSizeOpt = None
    topics: TopicsOpt = None
    labelled_suffix: LabelledSuffixOpt = "/labelled"
    compression: CompressionOpt = "zstd"
    compression_level: CompressionLevelOpt = None
    intensity_scale: IntensityScaleOpt = None
    salvage: SalvageOpt = False
    bad_messages: BadMessagesOpt = "fail"
    sensor_metadata: SensorMetadataOpt = None
    calibration: CalibrationOpt = None
    sensor_model: SensorModelOpt = None
    velodyne_timing: VelodyneTimingOpt = "firing"
    color: ColorOpt = True
    uncertainty: UncertaintyOpt = False
    low_score_threshold: LowScoreOpt = 0.5
    compile: CompileOpt = False
    tta: TtaOpt = 1
    temporal: TemporalOpt = 0
    row_fill: RowFillOpt = "auto"
    quiet: QuietOpt = False
    storage_options: StorageOptionsOpt = None

    def label_options(self, **fixed: Any) -> LabelOptions:
        """The job's ``LabelOptions``: these flags (every one a ``LabelOptions`` field: a renamed
        field fails here, not silently), then ``fixed`` (input, output, ...) over them."""
        from pipeline.label import LabelOptions
        from pipeline.storage_options import parse_storage_options

        values = {**vars(self), "topics": tuple(self.topics or ())}
        values["storage_options"] = parse_storage_options(self.storage_options)
        return LabelOptions(**(values | fixed))


OverwriteFileOpt = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file.")]
LowScoreThresholdOpt = Annotated[
    float, typer.Option("--low-score", min=0.0, max=1.0, help="Low-score threshold.")
]
