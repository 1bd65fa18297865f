"""Settings for every test process; the helpers the test files share are in ``helpers.py``.

- one torch thread per test process: the learners' small LSTMs only contend for 2 cores otherwise;
- hypothesis keeps no example database (it would write ``.hypothesis/`` into the repository);
- the asserts of ``helpers.py`` are rewritten like those of the test files;
- SB3's logger makes its default folder (a ``SB3-<date>`` folder per ``learn()`` without a log
  folder) in pytest's temporary directory, which pytest prunes, not in the system's.
"""

import os

import pytest
import torch
from hypothesis import settings

pytest.register_assert_rewrite("helpers")
torch.set_num_threads(1)
settings.register_profile("sb3_ctd", database=None)
settings.load_profile("sb3_ctd")


@pytest.fixture(autouse=True, scope="session")
def _sb3_log_folder(tmp_path_factory: pytest.TempPathFactory) -> None:
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))


# ---------------------------------------------------------------------------- tiny training runs
# Fixtures of the command line, training layer and experiment-backend tests (test_cli.py,
# test_training.py, test_ray.py): helpers as fixtures, so that no test module imports another.
import csv  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402


@pytest.fixture
def tiny_settings() -> Callable[..., object]:
    """``make(out, **overrides)``: the ``TrainSettings`` of a 12-episode IQL run on SPBMaze (2
    envs, an evaluation of 2 episodes every 6, a progress line every 6, learning from step 40)."""
    from sb3_ctd.settings import TrainSettings

    def make(out: Path, **overrides) -> TrainSettings:
        settings = {
            "algo": "iql",
            "env_id": "SPBMaze-v0",
            "seed": 0,
            "out": out,
            "episodes": 12,
            "hyperparams": {"learning_starts": 40, "batch_size": 4},
            "n_envs": 2,
            "eval_freq": 6,
            "eval_episodes": 2,
            "checkpoint_freq": 100,
            "progress_freq": 6,
            **overrides,
        }
        return TrainSettings(**settings)

    return make


@pytest.fixture
def eval_numbers() -> Callable[[Path], list[dict[str, str]]]:
    """``read(out)``: a run's ``eval.csv`` without its wall-clock column (the only one two runs of
    the same settings differ in)."""

    def read(out: Path) -> list[dict[str, str]]:
        with (out / "eval.csv").open() as file:
            return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(file)]

    return read


@pytest.fixture
def one_line_error(capsys) -> Callable[[], str]:
    """``read()``: what the command printed on stderr, checked to be one ``sb3-ctd: error:`` line
    without a traceback."""

    def read() -> str:
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("sb3-ctd: error: "), err
        assert "Traceback" not in err
        return err

    return read
