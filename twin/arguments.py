"""The command lines' argument parser: argparse with one-line errors (exit status 2), like
every other error of the `armtwin` command (twin/cli.py) and the server's settings."""

from __future__ import annotations

import argparse
from typing import NoReturn


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit status 2), like every other error here."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")
