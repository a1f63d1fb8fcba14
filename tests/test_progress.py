"""Progress bars (stack/progress.py, tqdm): drawn on a terminal, quiet otherwise; training's bar and lines."""

from __future__ import annotations

import io

from stack.progress import bar
from stack.speedmap.cli import ProgressLine
from stack.speedmap.train import TrainProgress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_draws_on_a_terminal_and_nothing_elsewhere():
    tty, pipe = Terminal(), io.StringIO()
    for stream in (tty, pipe):
        with bar(10, "export", "msg", file=stream, mininterval=0) as b:
            b.update(10)
    assert "export" in tty.getvalue() and "10/10" in tty.getvalue()
    assert pipe.getvalue() == ""


def _reports(epochs: int = 2, batches: int = 100):
    for epoch in range(1, epochs + 1):
        for batch in range(50, batches, 50):
            yield TrainProgress(epoch, epochs, batch, batches, 1.0 / epoch, None, 0.1, False)
        yield TrainProgress(epoch, epochs, batches, batches, 1.0 / epoch, 0.9 / epoch, 0.2, True)


def test_training_shows_a_bar_on_a_terminal_and_one_line_per_epoch_elsewhere():
    tty, pipe = Terminal(), io.StringIO()
    for stream in (tty, pipe):
        show = ProgressLine(stream)
        for report in _reports():
            show(report)
    assert pipe.getvalue().splitlines() == [
        "epoch   1/2 train NLL 1.0000  val NLL 0.9000     0.2 s",
        "epoch   2/2 train NLL 0.5000  val NLL 0.4500     0.2 s",
    ]
    text = tty.getvalue()
    assert "train:" in text and "batch" in text and "epoch   2/2 train NLL 0.5000" in text
