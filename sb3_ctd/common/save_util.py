"""Reading sb3-ctd model files without building a model: the JSON data of an SB3 zip and the
algorithm class it was saved from, so that a load can refuse a foreign or corrupt file with a
clear error before SB3 builds anything."""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from typing import Any


def read_saved_data(path: str | pathlib.Path) -> dict[str, Any]:
    """The JSON ``data`` of an SB3 model zip, read without building anything. Raises the zip's or
    the JSON's own error (``OSError``, ``zipfile.BadZipFile``, ``KeyError``, ``ValueError``)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    if not isinstance(data, dict):
        raise ValueError("its data is not a JSON object")
    return data


def saved_algorithm(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """The algorithm class recorded in a model file (read before SB3 builds anything); for an SB3
    file without one, the algorithm its policy's module names (``stable_baselines3.dqn.policies``:
    ``DQN``), else ``"non-sb3-ctd"``; None when ``path`` is not a file path or not a readable zip
    (SB3's own load then reports it)."""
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
    parts = str(policy.get("__module__", "")).split(".") if isinstance(policy, dict) else []
    # SB3 and sb3-contrib keep each algorithm's policies in <package>.<algorithm>.policies
    if len(parts) == 3 and parts[2] == "policies" and parts[1] != "common":
        return parts[1].upper()
    return "non-sb3-ctd"
