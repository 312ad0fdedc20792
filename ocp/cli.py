"""The ``sphererobot`` console script: the model's commands plus planning and MPC.

The composition root: it adds this layer's commands to the model's parser and its signal
handling (:mod:`ocp.interrupt`), so SIGINT and SIGTERM end a run with its files written.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from sphererobot.cli import run

from . import interrupt

__all__ = ["main"]


def commands() -> list:
    """Registration functions of the commands this layer adds to the model's parser."""
    from .cli_capability import add_capability
    from .cli_mpc import add_demo, add_mpc  # each module imports its heavy parts when run
    from .cli_plan import add_plan
    from .cli_identify import add_identify
    from .cli_sweep import add_sweep

    return [add_plan, add_mpc, add_demo, add_sweep, add_identify, add_capability]


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``sphererobot``."""
    sys.exit(run(argv, extra=commands(), guard=interrupt))


if __name__ == "__main__":
    main()
