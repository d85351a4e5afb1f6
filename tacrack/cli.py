"""What tacrack's command lines share."""
from __future__ import annotations

import argparse


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit status 2 (no usage block)."""

    def error(self, message):
        message = " ".join(str(message).split("\n"))
        self.exit(2, f"{self.prog}: error: {message}\n")
