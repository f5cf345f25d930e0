"""Command-line inputs checked before anything runs: one line naming what is wrong, exit status 2.

The ``type=`` functions here turn a command-line word into a value or raise
:class:`InputError` with a message naming the word; the ``safeland`` parser prints that
message as one line on stderr and exits with status 2 (:mod:`gcs.cli`). A subcommand that
finds a bad input later, when it opens it, raises :class:`InputError` too, which the CLI
reports the same way.

Configs: a path, or the name of a config shipped in the ``configs`` package (``scenario1``,
``scenario2-px4.yaml``), found with :mod:`importlib.resources` so that it works from any
directory and from an installed wheel.
"""
from __future__ import annotations

import argparse
import math
import os
from importlib import resources
from pathlib import Path

BAD_INPUT = 2
"""Exit status of a command given an input it cannot use."""
BUNDLED_CONFIGS_PACKAGE = "configs"
CONFIG_SUFFIXES = (".yaml", ".yml")


class InputError(argparse.ArgumentTypeError):
    """An input (file, folder, port, value) that cannot be used; the message names it.

    An :class:`argparse.ArgumentTypeError`, so that argparse reports it with its message when a
    ``type=`` function raises it.
    """


def bundled_config_names() -> list[str]:
    """The names (without ``.yaml``) of the configs shipped with SafeLand, sorted."""
    folder = resources.files(BUNDLED_CONFIGS_PACKAGE)
    return sorted(entry.name[: -len(".yaml")] for entry in folder.iterdir() if entry.name.endswith(".yaml"))


def bundled_config(name: str) -> Path | None:
    """The file of the shipped config ``name`` (``scenario1`` or ``scenario1.yaml``), or None."""
    file_name = name if name.endswith(CONFIG_SUFFIXES) else f"{name}.yaml"
    resource = resources.files(BUNDLED_CONFIGS_PACKAGE) / file_name
    if not resource.is_file():
        return None
    return Path(str(resource))  # pip installs packages unpacked: the resource is a file on disk


def config_file(text: str) -> Path:
    """``type=`` of a config argument: an existing path, else a shipped config of that name.

    A word without a folder part that names no file here is looked up among the shipped
    configs; anything else is returned as it is (the config loader reports a missing or
    unreadable file, naming it).
    """
    path = Path(text)
    if path.exists() or path.parent != Path("."):
        return path
    bundled = bundled_config(text)
    if bundled is not None:
        return bundled
    raise InputError(f"{text}: no such file, and no shipped config of that name "
                                     f"(shipped: {', '.join(bundled_config_names())})")


def output_folder(text: str) -> Path:
    """``type=`` of an output folder: missing (it is created) or a folder, inside a writable one."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise InputError(f"{text}: exists and is not a folder")
    _check_writable_ancestor(path, text)
    return path


def output_file(text: str) -> Path:
    """``type=`` of an output file: not a folder, in a folder that exists and is writable."""
    path = Path(text)
    if path.is_dir():
        raise InputError(f"{text}: is a folder, expected a file name")
    parent = path.parent
    if not parent.is_dir():
        raise InputError(f"{text}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{text}: the folder {parent} is not writable")
    return path


def _check_writable_ancestor(path: Path, text: str) -> None:
    """Raise unless the nearest existing ancestor of ``path`` is a writable folder."""
    ancestor = path
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(f"{text}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK):
        raise InputError(f"{text}: the folder {ancestor} is not writable")


def existing_file(text: str) -> Path:
    """``type=`` of an input file that must exist and be a file."""
    path = Path(text)
    if not path.exists():
        raise InputError(f"{text}: no such file")
    if not path.is_file():
        raise InputError(f"{text}: not a file")
    return path


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        raise InputError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise InputError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """``type=``: a finite number above 0."""
    value = _number(text, float)
    if value <= 0.0:
        raise InputError(f"{text} is not above 0")
    return value


def non_negative_float(text: str) -> float:
    """``type=``: a finite number at least 0."""
    value = _number(text, float)
    if value < 0.0:
        raise InputError(f"{text} is below 0")
    return value


def positive_int(text: str) -> int:
    """``type=``: an integer of at least 1."""
    value = _number(text, int)
    if value < 1:
        raise InputError(f"{text} is not at least 1")
    return value


def non_negative_int(text: str) -> int:
    """``type=``: an integer of at least 0."""
    value = _number(text, int)
    if value < 0:
        raise InputError(f"{text} is below 0")
    return value


def int_list(minimum: int = 1):
    """``type=`` factory: comma-separated integers, each at least ``minimum`` (``"3,10"``)."""

    def parse(text: str) -> list[int]:
        words = [word.strip() for word in text.split(",") if word.strip()]
        if not words:
            raise InputError(f"{text!r}: expected comma-separated integers, e.g. 3,10")
        values = [_number(word, int) for word in words]
        low = [v for v in values if v < minimum]
        if low:
            raise InputError(f"{text}: {low[0]} is below {minimum}")
        return values

    parse.__name__ = "integer list"
    return parse


def word_list(choices: tuple[str, ...]):
    """``type=`` factory: comma-separated words, each one of ``choices`` (``"daqp,osqp"``)."""

    def parse(text: str) -> list[str]:
        words = [word.strip() for word in text.split(",") if word.strip()]
        unknown = [w for w in words if w not in choices]
        if not words or unknown:
            raise InputError(f"{text!r}: expected comma-separated words of {', '.join(choices)}")
        return words

    parse.__name__ = "word list"
    return parse
