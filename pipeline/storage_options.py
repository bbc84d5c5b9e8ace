"""``--storage-options KEY=VALUE`` entries parsed into the keyword arguments of an fsspec filesystem.

Each entry is ``KEY=VALUE``; a dotted key builds nested dictionaries
(``client_kwargs.endpoint_url=http://127.0.0.1:5000`` gives ``{"client_kwargs": {"endpoint_url":
...}}``); a value is parsed as JSON when it parses (``true``, ``5``, ``{"a": 1}``), else kept as a
string, and one that starts with ``{`` or ``[`` must be valid JSON. The values may be secrets: no
error message here quotes one, only the entry's position or its key.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from harpnext.errors import InputError

OPTION = "--storage-options"


def parse_storage_options(entries: Sequence[str] | None) -> dict[str, Any] | None:
    """The filesystem keyword arguments of ``entries``; None when there are none."""
    if not entries:
        return None
    options: dict[str, Any] = {}
    for at, entry in enumerate(entries, 1):
        key, sep, text = entry.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(p.strip() for p in parts):
            raise InputError(f"{OPTION} entry {at}: expected KEY=VALUE (a dotted KEY nests)")
        _put(options, [p.strip() for p in parts], _value(key.strip(), text))
    return options


def _value(key: str, text: str) -> Any:
    """``text`` as JSON when it parses, else the string; JSON-looking text must parse."""
    try:
        return json.loads(text)
    except ValueError:
        if text.lstrip().startswith(("{", "[")):
            raise InputError(f"{OPTION} {key}: the value is not valid JSON") from None
        return text


def _put(options: dict[str, Any], parts: list[str], value: Any) -> None:
    """Set ``options[parts[0]][parts[1]]... = value``; a key given twice or as both a value and a
    group of keys is an error."""
    node = options
    for i, part in enumerate(parts[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise InputError(f"{OPTION} {'.'.join(parts[: i + 1])}: given both as a value and as a group")
    if parts[-1] in node:
        raise InputError(f"{OPTION} {'.'.join(parts)}: given twice")
    node[parts[-1]] = value
