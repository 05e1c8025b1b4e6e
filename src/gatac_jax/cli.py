"""The argument parser, types and log set-up shared by the command-line entry points (train, evaluate, the expert
gate, bench).

A bad argument is one line `<prog>: error: ...` with exit status 2; a bad output path fails when the arguments are
parsed, not after the run whose results it was to hold.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with one-line errors: the default prints the whole usage (38 lines for train) first."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def output_file(text: str) -> Path:
    """An argparse type: a file to write, whose folder exists and is writable and which is not itself a folder."""
    path = Path(text)
    folder = path.parent  # "." for a bare name
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"folder {folder} does not exist (for {text})")
    if not os.access(folder, os.W_OK):
        raise argparse.ArgumentTypeError(f"folder {folder} is not writable (for {text})")
    return path


def output_folder(text: str) -> Path:
    """An argparse type: a folder to write into, which exists or can be made (its parent exists and is
    writable), and which is not a file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    existing = path if path.exists() else path.parent
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"folder {existing} does not exist (for {text})")
    if not os.access(existing, os.W_OK):
        raise argparse.ArgumentTypeError(f"folder {existing} is not writable (for {text})")
    return path


def _shown(value: Any) -> str:
    """A default as --help shows it."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return " ".join(_shown(v) for v in value)
    return "none" if value is None else str(value)


def _or_none(kind: type) -> Callable[[str], Any]:
    """An argparse type for a `kind | None` field: "none" gives None."""
    def parse(text: str) -> Any:
        return None if text.lower() == "none" else kind(text)
    parse.__name__ = kind.__name__  # argparse names the type in its "invalid float value" errors
    return parse


def add_config_options(parser: argparse.ArgumentParser, defaults: Any, exclude: tuple[str, ...] = ()) -> None:
    """One option per field of the dataclass instance `defaults` that has a help (`metadata["help"]`, e.g.
    `training.config.option`): --field-name, typed from the field's annotation (bool: --x / --no-x; a tuple: one
    value per element; `T | None`: T or "none"), with the field's value in `defaults` in its help. An option not
    given is absent from the parsed namespace, so `config_overrides` returns only what the command line set. The
    fields named in `exclude` get no option (a caller that parses them its own way)."""
    hints = typing.get_type_hints(type(defaults))
    for field in dataclasses.fields(defaults):
        meta = field.metadata
        if "help" not in meta or field.name in exclude:
            continue
        shown = meta.get("default_text", _shown(getattr(defaults, field.name)))
        kwargs: dict[str, Any] = {"dest": field.name, "default": argparse.SUPPRESS,
                                  "help": f"{meta['help']} (default {shown})".replace("%", "%%")}
        kind = hints[field.name]
        if isinstance(kind, types.UnionType):  # T | None
            kwargs["type"] = _or_none(next(k for k in typing.get_args(kind) if k is not type(None)))
        elif kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(kind) is tuple:
            elements = typing.get_args(kind)
            kwargs.update(nargs=len(elements), type=elements[0])
        else:
            kwargs["type"] = kind
        for key in ("choices", "metavar"):
            if key in meta:
                kwargs[key] = meta[key]
        parser.add_argument("--" + field.name.replace("_", "-"), **kwargs)


def config_overrides(args: argparse.Namespace, defaults: Any, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """The fields of `add_config_options(parser, defaults, exclude)` that the command line set, as field values."""
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(defaults)
             if "help" in f.metadata and f.name not in exclude and hasattr(args, f.name)}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}


def quiet_logging() -> None:
    """Our progress at INFO; orbax (through absl) and the per-object grasp counts only at WARNING."""
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("gatac_jax").setLevel(logging.INFO)
    logging.getLogger("gatac_jax.objects").setLevel(logging.WARNING)
    logging.getLogger("absl").setLevel(logging.WARNING)


def interruptible() -> None:
    """Ctrl-C (SIGINT) stops a run between iterations even where the shell started it in the background: a
    non-interactive shell starts background jobs with SIGINT ignored, and Python then never raises
    KeyboardInterrupt, so `timeout -s INT` (experiments/gpu_variants.sh) or `kill -INT` had no effect."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
