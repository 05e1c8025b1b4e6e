"""Argument types shared by the command-line entry points (train, evaluate, the expert gate, bench).

A bad path fails when the arguments are parsed, as argparse's one `error:` line with exit status 2, not after the
run whose results it was to hold.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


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
