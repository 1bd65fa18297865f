"""A run's logs: the status lines of ``progress.log`` and SB3's logger (``progress.csv``, ``tb/``,
stdout), continuing the files of a resumed run instead of starting them again."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TextIO

from stable_baselines3.common.logger import (
    CSVOutputFormat,
    HumanOutputFormat,
    Logger,
    TensorBoardOutputFormat,
)


class StatusLog:
    """Status lines to ``path`` (appended: a resumed run continues its log) and to ``stream``."""

    def __init__(self, path: Path, stream: TextIO | None):
        self.file = path.open("a")
        self.stream = stream

    def write(self, line: str, echo: bool = True) -> None:
        for target in (self.file, self.stream if echo else None):
            if target is not None:
                print(line, file=target, flush=True)

    def __enter__(self) -> StatusLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.file.close()


class ContinuingCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, continuing the file of an interrupted run instead of truncating it."""

    def __init__(self, filename: str):
        path = Path(filename)
        previous = path.read_text() if path.exists() else ""
        super().__init__(filename)
        if previous:
            self.file.write(previous)
            self.file.flush()
            self.keys = previous.split("\n", 1)[0].split(",")


def make_logger(out: Path, verbose: int) -> Logger:
    """SB3's logger of the run in ``out``: ``progress.csv`` and ``tb/``, and stdout when verbose."""
    formats = [
        ContinuingCSVOutputFormat(str(out / "progress.csv")),
        TensorBoardOutputFormat(str(out / "tb")),
    ]
    if verbose:
        formats.append(HumanOutputFormat(sys.stdout))
    return Logger(folder=str(out), output_formats=formats)
