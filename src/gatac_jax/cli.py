"""The argument parser, types and log set-up shared by the command-line entry points (train, evaluate, the expert
gate, bench).

A bad argument is one line `<prog>: error: ...` with exit status 2; a bad output path fails when the arguments are
parsed, not after the run whose results it was to hold.
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path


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


def quiet_logging() -> None:
    """Our progress at INFO; orbax (through absl) and the per-object grasp counts only at WARNING."""
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("gatac_jax").setLevel(logging.INFO)
    logging.getLogger("gatac_jax.objects").setLevel(logging.WARNING)
    logging.getLogger("absl").setLevel(logging.WARNING)
