"""Checkpoints that are whole or absent: the episode checkpoint callback, its manifest, atomic
JSON writes and the signals a write waits for."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_ctd.common.callbacks import EpisodeCallback

if TYPE_CHECKING:
    from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm


#: Beside a run's checkpoint folder ``checkpoint``: ``checkpoint.new``, a checkpoint being
#: written, and ``checkpoint.old``, the one it replaces, for as long as the swap takes.
NEW_SUFFIX, OLD_SUFFIX = ".new", ".old"


class EpisodeCheckpointCallback(EpisodeCallback):
    """Saves a resumable checkpoint every ``checkpoint_freq`` finished episodes into the folder
    ``save_path``: ``model.zip``, ``replay.pkl`` (``save_replay_buffer``; every file the model
    writes there) and ``state.json`` (episodes, timesteps, wall time and the SHA-256 of each other
    file, written last: the checkpoint's manifest).

    A checkpoint is whole or absent: it is written into a fresh ``save_path.new``, then swapped in
    with two renames (``save_path`` to ``save_path.old``, ``save_path.new`` to ``save_path``) and
    the old one removed. A save that fails (a full disk) removes its ``.new`` and leaves
    ``save_path`` as it was; a kill between the renames leaves two whole checkpoints beside each
    other, which :func:`~sb3_ctd.run_directory.find_checkpoint` tells apart by their manifests.

    Episodes still running at a checkpoint are not in it: a resumed run starts them afresh.
    """

    model: RecurrentMultiAgentAlgorithm  # an sb3-ctd algorithm: it saves its episode replay

    def __init__(self, save_path: str | os.PathLike, checkpoint_freq: int, verbose: int = 0):
        super().__init__(checkpoint_freq, verbose)
        self.save_path = Path(save_path)

    def _on_episodes(self) -> bool:
        self.save()
        return True

    def save(self) -> None:
        """Write the checkpoint of the model as it is now (also called on an interrupt or a crash,
        and at the end of training, so that a larger budget continues from it). Ctrl-C and
        SIGTERM wait for it to end (:func:`deferred_signals`)."""
        staging = self.save_path.with_name(self.save_path.name + NEW_SUFFIX)
        previous = self.save_path.with_name(self.save_path.name + OLD_SUFFIX)
        with deferred_signals():
            shutil.rmtree(staging, ignore_errors=True)  # a save cut short earlier
            try:
                staging.mkdir(parents=True)
                self.model.save(staging / "model.zip")
                self.model.save_replay_buffer(staging / "replay.pkl")
                state = {
                    "episodes": self.n_episodes,
                    "timesteps": self.num_timesteps,
                    "wall_time_s": round(self.wall_time, 3),
                    "files": file_digests(staging),
                }
                (staging / "state.json").write_text(json.dumps(state, indent=1))
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)  # give a full disk its space back
                raise
            shutil.rmtree(previous, ignore_errors=True)  # left by a save killed while removing it
            if self.save_path.exists():
                os.replace(self.save_path, previous)
            os.replace(staging, self.save_path)
            shutil.rmtree(previous, ignore_errors=True)
        if self.verbose >= 1:
            print(f"Checkpoint at {self.n_episodes} episodes in {self.save_path}")


@contextmanager
def deferred_signals() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block ends, then act as they would have (Ctrl-C raises
    its ``KeyboardInterrupt`` there, a default SIGTERM ends the process): an interrupt cannot land
    inside a file being written (torch then fails with its own error instead). Python handles
    signals in the main thread only: elsewhere the block runs as it is, and so do signals ignored
    or handled outside Python."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    deferred = {sig: handler for sig, handler in previous.items() if handler not in (signal.SIG_IGN, None)}
    for sig in deferred:
        signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in deferred.items():
            signal.signal(sig, handler)
    if caught:
        signal.raise_signal(caught[0])


def file_digests(folder: Path) -> dict[str, str]:
    """The SHA-256 (hex) of every file in ``folder``, by name: a checkpoint's manifest."""
    digests = {}
    for path in sorted(folder.iterdir()):
        digest = hashlib.sha256()
        with path.open("rb") as file:
            for block in iter(lambda: file.read(1 << 20), b""):
                digest.update(block)
        digests[path.name] = digest.hexdigest()
    return digests



def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` as JSON whole or not at all: into ``tmp-NAME`` beside it, then
    renamed over it; a failed write (a full disk) removes ``tmp-NAME`` and leaves ``path`` as it
    was."""
    tmp = path.with_name(f"tmp-{path.name}")
    try:
        tmp.write_text(json.dumps(data, indent=1, default=str))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
