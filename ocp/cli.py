"""The ``sphererobot`` console script: the model's commands plus planning and MPC."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from sphererobot.cli import run

__all__ = ["main"]


def commands() -> list:
    """Registration functions of the commands this layer adds to the model's parser."""
    from .cli_plan import add_plan  # each module imports its heavy parts when run

    return [add_plan]


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``sphererobot``."""
    sys.exit(run(argv, extra=commands()))
