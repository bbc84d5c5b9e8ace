"""Locate the data contracts of ``schemas/``.

``harpnext/schemas`` is a link to the top-level ``schemas/`` folder, so the same files serve a source
checkout, an editable install and a wheel (which stores copies as package data).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def schema_dir() -> Path:
    """Folder holding ``scan.schema.json`` and ``labelsets/``."""
    here = Path(__file__).resolve().parent
    for path in (here / "schemas", here.parent / "schemas"):
        if (path / "scan.schema.json").is_file():
            return path
    raise FileNotFoundError("harpnext schema files not found: reinstall the package")


def load_json(relative: str) -> Any:
    """Read one JSON file of the schema folder."""
    return json.loads((schema_dir() / relative).read_text())
