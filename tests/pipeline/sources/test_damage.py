"""The damage bookkeeping both salvaging readers share."""

from __future__ import annotations

import pickle
from pathlib import Path

from pipeline.errors import CorruptLogError
from pipeline.sources.containers import SALVAGE_HINT
from pipeline.sources.damage import Damage, add_damage, damaged_record


def test_retries_at_the_end_of_a_region_grow_it_and_a_gap_starts_another() -> None:
    damage: list[Damage] = []
    add_damage(damage, 10, 20, "bad chunk")
    add_damage(damage, 20, 35, "still bad")
    add_damage(damage, 50, 60, "bad record")
    assert [(d.start, d.end, d.what) for d in damage] == [(10, 35, "bad chunk"), (50, 60, "bad record")]
    damage[0].add_lost(3)
    damage[0].add_lost(2)
    assert (damage[0].messages_lost, damage[1].messages_lost) == (5, None)


def test_a_damaged_record_says_where_and_keeps_its_bare_reason() -> None:
    err = damaged_record(Path("a.mcap"), "chunk fails its CRC", 120, 4096, 7)
    assert isinstance(err, CorruptLogError)
    assert err.message == "a.mcap: chunk fails its CRC at byte 120 of 4096, after 7 complete messages"
    assert (err.where, err.hint, err.reason) == ("byte 120 of 4096", SALVAGE_HINT, "chunk fails its CRC")
    assert pickle.loads(pickle.dumps(err)).message == err.message
