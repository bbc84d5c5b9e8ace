"""The training loop reports through its reporter and never prints; its errors name no CLI option."""

import json

import pytest
import torch

from harpnext.errors import InputError, RunExistsError
from harpnext.train.checkpoint import CHECKPOINT
from harpnext.train.loop import TrainConfig, check_resume, epoch_summary, train
from tests.helpers.training import TINY_PRESET, write_street_dataset


class Recorder:
    def __init__(self):
        self.calls = []

    def note(self, message):
        self.calls.append(("note", message))

    def epoch_started(self, epoch, epochs, batches):
        self.calls.append(("start", epoch, epochs, batches))

    def iteration(self, epoch, index, batches, loss, lr):
        self.calls.append(("iter", epoch, index, batches))

    def epoch_finished(self, record, epochs):
        self.calls.append(("end", record["epoch"], epochs))


def test_one_epoch_reports_and_prints_nothing(tmp_path, capsys):
    torch.set_num_threads(2)
    ds = write_street_dataset(tmp_path / "ds", train=2, val=0, seed=1)
    cfg = TrainConfig(
        dataset=str(ds),
        output=str(tmp_path / "run"),
        preset=TINY_PRESET,
        epochs=1,
        batch_size=1,
        workers=0,
        no_augment=True,
        max_points=3000,  # speed: the test is about the reports, not the learning
        val_split="missing",  # not 'val': the loop notes that best = last
    )
    rec = Recorder()
    result = train(cfg, reporter=rec)
    assert result.epochs_done == 1 and result.steps == 2
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["note", "start", "iter", "iter", "end"]
    assert "no split 'missing'" in rec.calls[0][1] and "--" not in rec.calls[0][1]
    assert rec.calls[1] == ("start", 1, 1, 2) and rec.calls[-1] == ("end", 1, 1)
    assert epoch_summary(result.history[0], 1).startswith("epoch 1/1: loss ")
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    with pytest.raises(RunExistsError) as info:
        train(cfg, reporter=rec)
    assert "already holds a run" in str(info.value) and "--" not in str(info.value)


def test_resume_checks_name_no_cli_option(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    saved = TrainConfig(dataset="d", output=str(run), batch_size=2)
    (run / "config.json").write_text(json.dumps(saved.to_dict()))
    (run / CHECKPOINT).write_bytes(b"")
    rec = Recorder()
    with pytest.raises(InputError) as info:
        check_resume(TrainConfig(dataset="d", output=str(run), batch_size=4, epochs=3), run, True, rec)
    assert info.value.message == "cannot resume: batch_size differs from the run's (2)"
    assert info.value.hint == "resume with the same settings"
    assert [c[0] for c in rec.calls] == ["note"] and "--" not in rec.calls[0][1]
    check_resume(TrainConfig(dataset="d", output=str(run), batch_size=2), run, True, rec)  # same: fine
