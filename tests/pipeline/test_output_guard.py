"""The one output-path guard: an existing output is replaced only with ``--overwrite``."""

import pytest

from pipeline.errors import OutputExistsError
from pipeline.output_guard import check_overwrite


def test_existing_output_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "out.mcap"
    check_overwrite(out, overwrite=False)  # missing: fine
    out.write_bytes(b"x")
    with pytest.raises(OutputExistsError, match=r"out\.mcap exists; pass --overwrite to replace it"):
        check_overwrite(out, overwrite=False)
    check_overwrite(out, overwrite=True)
    check_overwrite(tmp_path, overwrite=True)  # a folder too, when replacing is asked for
