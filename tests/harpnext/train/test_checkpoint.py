"""The training checkpoint: RNG states survive a round trip, and loading never unpickles objects."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from harpnext.errors import InputError
from harpnext.model.network import HARPNeXt
from harpnext.train.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from tests.helpers.training import TINY_PRESET


def draws() -> tuple:
    return (torch.rand(3).tolist(), np.random.rand(3).tolist(), np.random.randn(), random.random())


def test_rng_state_round_trip_through_a_weights_only_checkpoint(tmp_path: Path) -> None:
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    np.random.randn()  # leaves a cached gaussian in numpy's legacy state
    model = HARPNeXt(TINY_PRESET)
    save_checkpoint({"model": model.state_dict(), "rng": rng_state()}, tmp_path / "c.pt")
    expected = draws()
    assert draws() != expected  # the generators moved on
    state = load_checkpoint(tmp_path / "c.pt", HARPNeXt(TINY_PRESET), torch.device("cpu"))
    assert state["rng"]["numpy"]["keys"].dtype == torch.int64
    set_rng_state(state["rng"])
    assert draws() == expected


class Payload:
    """An arbitrary object: a weights_only load must refuse it rather than run its reduction."""

    def __reduce__(self):
        return (print, ("unpickled!",))


def test_a_checkpoint_holding_objects_is_refused(tmp_path: Path, capsys) -> None:
    model = HARPNeXt(TINY_PRESET)
    torch.save({"model": model.state_dict(), "extra": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(InputError, match="cannot resume"):
        load_checkpoint(tmp_path / "evil.pt", model, torch.device("cpu"))
    assert "unpickled!" not in capsys.readouterr().out
    # a checkpoint of an older harpnext pickled numpy's RNG state (an ndarray): refused the same way
    torch.save({"model": model.state_dict(), "rng": {"numpy": np.random.get_state()}}, tmp_path / "old.pt")
    with pytest.raises(InputError, match="cannot resume"):
        load_checkpoint(tmp_path / "old.pt", model, torch.device("cpu"))
