"""What a labelled output records about its job: the ``harpnext`` metadata record and Parquet's
schema metadata (model, preset, classes, topics, intensity rules, source, damage, bad messages)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from harpnext import __version__
from harpnext.data.labelsets import get_labelset
from pipeline.label.options import LabelOptions
from pipeline.label.uncertainty import ScanUncertainty, uncertainty_json
from pipeline.packets.assembler import ScanAssembler
from pipeline.sources.base import Source

if TYPE_CHECKING:
    from harpnext import Segmenter


def _harpnext_metadata(
    seg: Segmenter,
    weights: Path,
    opts: LabelOptions,
    source: Source,
    topics: dict[str, str],
    rules: dict[str, str],
    salvaged: str | None,
    scans: list[ScanUncertainty] | None = None,
    bad_messages: list[tuple[str, int, str]] | None = None,
) -> dict[str, str]:
    """The ``harpnext`` record: ``topics`` (input -> labelled topic), ``rules`` (the intensity rule
    of each topic), ``salvaged`` (where a --salvage job stopped), ``scans`` (per-scan uncertainty)."""
    ls = get_labelset(seg.preset.labelset)
    return {
        "version": __version__,
        "preset": seg.preset.name,
        "labelset": ls.name,
        "weights": weights.name,
        "weights_sha256": seg.weights_sha256 or "",
        "class_names": json.dumps(list(seg.class_names)),
        "class_colors": json.dumps([list(c) for c in ls.colors]),
        "ignore_index": str(ls.ignore_index),
        "label_field": "label (uint8)",
        "score_field": "score (float32)",
        "topics": json.dumps(topics),
        "intensity": json.dumps(rules),
        "source": Path(opts.input).name,
        "source_container": source.container,
        "source_profile": source.profile,
        "source_library": source.library,
        "salvaged_at": salvaged or "",
        "device": str(getattr(seg, "device", "")),
        "precision": str(getattr(seg, "precision", opts.precision)),
        "row_fill": str(getattr(seg, "row_fill", opts.row_fill)),
        "color_fields": (
            "rgb (PointCloud2) / red, green, blue, alpha (foxglove.PointCloud)" if opts.color else ""
        ),
        "entropy_field": "entropy (float32, 0..1)" if opts.uncertainty else "",
        "low_score_threshold": str(opts.low_score_threshold),
        "uncertainty": uncertainty_json(scans or [], opts.low_score_threshold),
        **_damage_metadata(source),
        **_bad_messages_metadata(bad_messages or []),
        **_source_notes_metadata(source),
    }


def _source_notes_metadata(source: Source) -> dict[str, str]:
    """What the source worked around or changed (a LAS map recentred, with its offset), as JSON."""
    notes = list(getattr(source, "notes", ()))
    return {"source_notes": json.dumps(notes)} if notes else {}


def _damage_metadata(source: Source) -> dict[str, str]:
    """The regions a salvaging reader skipped, as JSON (``salvage_damage``); nothing if none."""
    from pipeline.sources.damage import damage_json

    damage = getattr(source, "damage", None)
    return {"salvage_damage": damage_json(damage)} if damage else {}


def _bad_messages_metadata(bad_messages: list[tuple[str, int, str]]) -> dict[str, str]:
    """The messages --bad-messages skip copied through unlabelled, as JSON; nothing if none."""
    if not bad_messages:
        return {}
    listed = [{"topic": t, "log_time": lt, "reason": r} for t, lt, r in bad_messages]
    return {"bad_messages": json.dumps(listed), "bad_message_count": str(len(bad_messages))}


def sensors_metadata(assembler: ScanAssembler, source: Source) -> dict[str, str]:
    """The packet sensors' descriptions (``sensors``, JSON by topic); nothing if the log has none."""
    sensors = {t: d.as_dict() for t, d in assembler.describe().items()}
    sensors.update(getattr(source, "sensors", {}))
    return {"sensors": json.dumps(sensors)} if sensors else {}


def parquet_metadata(seg: Segmenter, opts: LabelOptions) -> dict[str, str]:
    """The ``harpnext.*`` keys of a Parquet output's schema metadata."""
    return {
        "harpnext.preset": seg.preset.name,
        "harpnext.weights_sha256": seg.weights_sha256 or "",
        "harpnext.version": __version__,
        "harpnext.source": Path(opts.input).name,
        "harpnext.device": str(getattr(seg, "device", "")),
        "harpnext.precision": str(getattr(seg, "precision", opts.precision)),
        "harpnext.row_fill": str(getattr(seg, "row_fill", opts.row_fill)),
        "harpnext.low_score_threshold": str(opts.low_score_threshold),
        **({"harpnext.tta_views": str(opts.tta)} if opts.tta != 1 else {}),
        **({"harpnext.temporal_neighbours": str(opts.temporal)} if opts.temporal else {}),
    }
