"""Which logs a run labels: those without a record that still holds for the same weights and settings.

A record holds when it is of the log as it is now (path, size, identity) and of the same weights
sha256 and output settings. A done record is kept while its output exists; a failed or quarantined
one is kept unless ``--retry-failed``; ``--force`` keeps none.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from pipeline.fleet.kinds import output_rel
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.manifest import DONE, FAILED, QUARANTINED, Standing
from pipeline.fleet.storage import Store
from pipeline.label import LabelOptions


@dataclass(frozen=True)
class ResumeKey:
    """What a record must have been labelled with to be kept: the weights and the output settings."""

    weights_sha256: str
    settings_hash: str


def output_settings(template: LabelOptions, fmt: str) -> dict[str, Any]:
    """The settings that change an output's bytes (the resume key, with the weights sha256)."""
    return {
        "format": fmt,
        "preset": template.preset,
        "precision": template.precision,
        "topics": sorted(template.topics),
        "labelled_suffix": template.labelled_suffix,
        "compression": template.compression,
        # only when set, so fleets labelled before the option existed still resume
        **({"compression_level": level} if (level := template.compression_level) is not None else {}),
        "intensity_scale": template.intensity_scale,
        "salvage": template.salvage,
        "bad_messages": template.bad_messages,
        "sensor_metadata": str(template.sensor_metadata) if template.sensor_metadata else None,
        # only when set, so fleets labelled before the options existed still resume
        **({"calibration": str(template.calibration)} if template.calibration else {}),
        **({"sensor_model": template.sensor_model} if template.sensor_model else {}),
        **({"velodyne_timing": timing} if (timing := template.velodyne_timing) != "firing" else {}),
        **({"tta": template.tta} if template.tta != 1 else {}),
        **({"temporal": template.temporal} if template.temporal else {}),
        **({"row_fill": template.row_fill} if template.row_fill != "auto" else {}),
        "color": template.color,
        "uncertainty": template.uncertainty,
        "low_score_threshold": template.low_score_threshold,
    }


@dataclass(frozen=True)
class ResumeRules:
    """How a run treats the records of earlier runs (``--force``, ``--retry-failed``)."""

    key: ResumeKey
    fmt: str
    force: bool = False
    retry_failed: bool = False


@dataclass
class Plan:
    """What a run labels (the logs, in discovery order) and how many earlier records it keeps, by status."""

    todo: list[LogInput]
    kept: dict[str, int]


def plan(
    logs: Iterable[LogInput], previous: Mapping[str, Standing], rules: ResumeRules, store: Store
) -> Plan:
    """The logs to label and the count of kept records by status (the kept records stay in the manifest)."""
    kept: dict[str, int] = {}
    todo: list[LogInput] = []
    outputs = OutputKeys(store)
    for log in logs:
        rec = previous.get(log.rel)
        if rec is not None and _keeps(rec, log, rules, outputs):
            kept[rec.status] = kept.get(rec.status, 0) + 1
        else:
            todo.append(log)
    return Plan(todo, kept)


class OutputKeys:
    """Which outputs exist under OUT: a stat each locally, one listing of OUT on an object store.

    A listing, not a request per log: 10,000 done logs are one paged listing, not 10,000 HEADs.
    The keys listed are held while planning (a set of short strings: a few MB for 10,000 logs).
    """

    def __init__(self, store: Store) -> None:
        self.store = store
        self.keys: set[str] | None = None

    def __contains__(self, key: object) -> bool:
        if not self.store.remote:
            return isinstance(key, str) and self.store.exists(key)
        if self.keys is None:
            self.keys = set(self.store.list(""))
        return key in self.keys


def _keeps(rec: Standing, log: LogInput, rules: ResumeRules, outputs: OutputKeys) -> bool:
    """True when ``rec`` still stands for ``log``, so this run does not label it again."""
    if rules.force or not rec.matches(log, rules.key.weights_sha256, rules.key.settings_hash):
        return False
    if rec.status == DONE and output_rel(log.rel, rules.fmt) in outputs:
        return True
    return rec.status in (FAILED, QUARANTINED) and not rules.retry_failed
