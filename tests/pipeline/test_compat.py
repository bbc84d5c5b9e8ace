"""The module paths from before pipeline/ had sub-packages still import, as the moved modules."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from pipeline.compat import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_path_is_the_module_at_its_new_place(old: str) -> None:
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=MOVED[old]):
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])


def test_from_import_of_an_old_path_in_a_fresh_interpreter() -> None:
    code = (
        "from pipeline.colors import color_table; import pipeline.pointcloud.colors as c; "
        "print(color_table is c.color_table)"
    )
    out = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "True"
