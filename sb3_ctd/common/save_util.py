"""sb3-ctd's model and episode-buffer files: SB3's zip format and pickles, read with clear errors.

:func:`read_saved_data` and :func:`saved_algorithm` read a model zip without building a model, so
that :meth:`CheckedFilesMixin.load` refuses a foreign or corrupt file before SB3 builds anything.
"""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import zipfile
from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv

from sb3_ctd.common.buffers import EpisodeReplayBuffer

SelfLoaded = TypeVar("SelfLoaded", bound="CheckedFilesMixin")
#: The libraries whose models :func:`saved_algorithm` names by their package.
LIBRARIES = {"stable_baselines3": "Stable-Baselines3", "sb3_contrib": "sb3-contrib"}


def read_saved_data(path: str | pathlib.Path) -> dict[str, Any]:
    """The JSON ``data`` of an SB3 model zip, read without building anything. Raises the zip's or
    the JSON's own error (``OSError``, ``zipfile.BadZipFile``, ``KeyError``, ``ValueError``)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    if not isinstance(data, dict):
        raise ValueError("its data is not a JSON object")
    return data


def saved_algorithm(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """What made a model file, as ``a ... model`` reads (read before SB3 builds anything): the
    algorithm class recorded in it; for an SB3 file without one, the algorithm its policy's
    module names (``stable_baselines3.dqn.policies``: ``DQN``), else the library
    (``Stable-Baselines3`` for PPO and A2C, whose policy is common to both), else ``"foreign"``;
    None when ``path`` is not a file path or not a readable zip (SB3's own load then reports it)."""
    if not isinstance(path, str | pathlib.Path):
        return None
    try:
        data = read_saved_data(path)
    except (OSError, zipfile.BadZipFile, KeyError, ValueError):
        return None
    name = data.get("_algorithm")
    if isinstance(name, str):
        return name
    policy = data.get("policy_class")
    if not isinstance(policy, dict):
        return "foreign"
    parts = str(policy.get("__module__", "")).split(".")
    # SB3 and sb3-contrib keep each algorithm's policies in <package>.<algorithm>.policies
    if len(parts) == 3 and parts[2] == "policies" and parts[1] != "common":
        return parts[1].upper()
    return LIBRARIES.get(parts[0], "foreign")


class CheckedFilesMixin(BaseAlgorithm):
    """SB3's ``load`` and the episode buffer's ``save_replay_buffer`` / ``load_replay_buffer``, each
    refusing a file that is not of this model with a ``ValueError`` that names it. The buffer is
    the attribute :attr:`episode_buffer_attribute` names (``replay_buffer`` for the Q-learners)."""

    episode_buffer_attribute: str = "replay_buffer"

    @property
    def _episode_buffer(self) -> EpisodeReplayBuffer:
        return getattr(self, self.episode_buffer_attribute)

    def set_parameters(
        self, load_path_or_dict, exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """SB3's ``set_parameters``; also forgets the buffer's cached target outputs."""
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        self._episode_buffer.clear_cache()

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Pickle the episode buffer (SB3's off-policy convention), e.g. to resume training."""
        save_to_pkl(path, self._episode_buffer, self.verbose)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """SB3's ``load_replay_buffer``; a file that is not an episode buffer of this model
        (truncated, corrupt, another kind of pickle) is a ``ValueError`` naming it."""
        setattr(self, self.episode_buffer_attribute, self._read_replay(path))

    def _read_replay(self, path: str | pathlib.Path | io.BufferedIOBase) -> EpisodeReplayBuffer:
        """An episode buffer read from ``path``, refused unless it has this model's fields."""
        try:
            buffer = load_from_pkl(path, self.verbose)
        except OSError:
            raise  # a missing or unreadable file names itself
        except Exception as error:  # unpickling bytes that are no pickle fails in many ways
            raise ValueError(f"{path}: not a readable replay buffer file ({error!r})") from error
        expected = self._episode_buffer
        if not isinstance(buffer, type(expected)) or buffer.fields != expected.fields:
            raise ValueError(f"{path}: not an episode replay of this model (fields differ)")
        return buffer

    @classmethod
    def load(
        cls: type[SelfLoaded],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs,
    ) -> SelfLoaded:
        """SB3's ``load`` with clear errors for a corrupt file or one of another algorithm."""
        saved = saved_algorithm(path)
        if saved is not None and saved != cls.__name__:
            raise ValueError(f"{path}: a {saved} model, not a {cls.__name__} model")
        try:
            model = super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except (zipfile.BadZipFile, EOFError, KeyError, pickle.UnpicklingError) as error:
            raise ValueError(f"{path}: not a readable sb3-ctd model file ({error})") from error
        except ValueError as error:
            if isinstance(error.__cause__, zipfile.BadZipFile):  # SB3's "wasn't a zip-file": a bad CRC
                raise ValueError(
                    f"{path}: a corrupt model file ({error.__cause__}); save or copy it again"
                ) from error
            raise ValueError(f"{path}: cannot load this model here: {error}") from error
        saved = model.__dict__.get("_algorithm")
        if saved != cls.__name__:
            raise ValueError(f"{path}: a {saved or 'foreign'} model, not a {cls.__name__} model")
        return model
