"""The Arrow schema of one labelled scan, built from ``schemas/scan.schema.json``.

One definition serves the dataset converters, the simulator and the labeller's Parquet sink.
"""

from __future__ import annotations

import json
from functools import lru_cache

import pyarrow as pa

from harpnext.resources import load_json

_SCALARS = {
    "string": pa.string(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "uint8": pa.uint8(),
    "uint16": pa.uint16(),
}


def _arrow_type(spec: str) -> pa.DataType:
    if spec in _SCALARS:
        return _SCALARS[spec]
    if spec.startswith("list<") and spec.endswith(">"):
        return pa.list_(_arrow_type(spec[5:-1]))
    if spec.startswith("fixed_size_list<") and spec.endswith(">"):
        inner, size = spec[len("fixed_size_list<") : -1].rsplit(",", 1)
        return pa.list_(_arrow_type(inner), int(size))
    raise ValueError(f"unknown type in scan schema: {spec}")


@lru_cache(maxsize=1)
def _definition() -> dict:
    return load_json("scan.schema.json")


SCHEMA_VERSION: int = int(_definition()["version"])


def scan_schema(
    labelset: str | None = None,
    class_names: tuple[str, ...] | list[str] | None = None,
    extra_metadata: dict[str, str] | None = None,
) -> pa.Schema:
    """The scan schema, with the label set's name and class names in its metadata.

    The ``label`` field also carries the class names in its own field metadata.
    """
    spec = _definition()
    if labelset is not None and class_names is None:
        from harpnext.data.labelsets import get_labelset

        class_names = get_labelset(labelset).class_names
    fields = []
    for f in spec["fields"]:
        meta = {}
        if f["name"] == "label" and class_names is not None:
            meta = {b"class_names": json.dumps(list(class_names)).encode()}
        fields.append(
            pa.field(f["name"], _arrow_type(f["type"]), nullable=f["nullable"], metadata=meta or None)
        )
    schema_meta = {"harpnext.schema": spec["name"], "harpnext.schema_version": str(spec["version"])}
    if labelset is not None:
        schema_meta["harpnext.labelset"] = labelset
    if class_names is not None:
        schema_meta["harpnext.class_names"] = json.dumps(list(class_names))
    schema_meta.update(extra_metadata or {})
    return pa.schema(fields, metadata=schema_meta)
