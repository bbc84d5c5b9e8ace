"""The commands' one progress display: plain lines without a terminal, silent when quiet but for warnings."""

from pipeline.progress import ProgressBar


def test_plain_lines_without_a_bar(capsys):
    with ProgressBar("work", 3, show=False) as bar:
        assert not bar.active
        bar.advance()
        bar.update(2, info="x")
        bar.print("a line")
        bar.warn("careful")
    err = capsys.readouterr().err
    assert err == "a line\nwarning: careful\n"


def test_quiet_keeps_only_warnings(capsys):
    bar = ProgressBar("work", 3, quiet=True)
    assert not bar.active
    bar.print("hidden")
    bar.warn("shown")
    bar.close()
    bar.close()  # idempotent
    assert capsys.readouterr().err == "warning: shown\n"


def test_forced_bar_starts_tasks_and_closes(capsys):
    bar = ProgressBar("epoch 1/2", 4, show=True, extra=("{task.fields[info]}",), fields={"info": ""})
    assert bar.active
    bar.advance(info="loss 1.0")
    bar.start("epoch 2/2", 4)
    bar.print("epoch 1/2: done")
    bar.close()
    assert not bar.active
    assert "epoch 1/2: done" in capsys.readouterr().err
