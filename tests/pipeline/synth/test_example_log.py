"""The simulator is deterministic to the byte: the shipped ``examples/drive.mcap`` is what
``harpnext synth --scans 3 --seed 0`` writes, and a world depends on its seed alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.synth.drive import Drive
from pipeline.synth.mcap_log import write_drive_mcap
from pipeline.synth.world import generate_street

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "drive.mcap"


def test_example_log_is_what_synth_writes(tmp_path):
    out = tmp_path / "drive.mcap"
    assert write_drive_mcap(out, Drive(seed=0, scans=3)) == 3
    assert out.read_bytes() == EXAMPLE.read_bytes()


def test_same_seed_same_world_another_seed_another():
    a, b = generate_street(4, 60.0), generate_street(4, 60.0)
    for p, q in zip(a.primitives, b.primitives, strict=True):
        assert p.kind == q.kind and np.array_equal(p.center, q.center) and np.array_equal(p.label, q.label)
    assert np.array_equal(a.ground.patches, b.ground.patches)
    other = generate_street(5, 60.0)
    assert a.primitive_count != other.primitive_count or not np.array_equal(
        a.primitives[0].center, other.primitives[0].center
    )
