"""benchmarks/mutation_run.py names modules and test selections by path: every one must exist."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_module_and_test_path_in_the_mutation_table_exists() -> None:
    spec = importlib.util.spec_from_file_location("mutation_run", ROOT / "benchmarks" / "mutation_run.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    paths = [*module.MODULES, *(arg.split("::")[0] for args in module.MODULES.values() for arg in args)]
    ours = [p for p in paths if p.startswith(("harpnext/", "pipeline/", "tests/"))]
    assert len(ours) >= len(module.MODULES)
    assert [p for p in ours if not (ROOT / p).exists()] == []
