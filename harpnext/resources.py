"""Locate the data contracts of ``schemas/`` whether installed or run from a source checkout."""
from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any


def schema_dir() -> Path:
    """Folder holding ``scan.schema.json`` and ``labelsets/`` (installed as ``harpnext.schemas``)."""
    try:
        path = Path(str(resources.files("harpnext.schemas")))
        if (path / "scan.schema.json").is_file():
            return path
    except Exception:  # noqa: BLE001 - editable installs map the folder lazily
        pass
    source = Path(__file__).resolve().parent.parent / "schemas"
    if (source / "scan.schema.json").is_file():
        return source
    raise FileNotFoundError("harpnext schema files not found: reinstall the package")


def load_json(relative: str) -> Any:
    """Read one JSON file of the schema folder."""
    return json.loads((schema_dir() / relative).read_text())
