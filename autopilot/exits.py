"""How a run ends: the autopilot's exit codes, and the exception a step raises to end the run with one.

Apart from autopilot/loop.py so that the modes, the supervisor and the handshake, which the loop imports, can
name them without importing the loop.
"""

from __future__ import annotations

EXIT_OK, EXIT_FAILED, EXIT_DIVERGED, EXIT_NO_VEHICLE, EXIT_LINK_LOST, EXIT_FENCE, EXIT_TAKEN_OVER = 0, 1, 3, 4, 5, 6, 7
EXIT_INTERRUPTED = 130


class Stop(Exception):  # noqa: N818 - control flow that ends the run, not always an error
    """Raised inside a step to end the run with an exit code and a message."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
