"""Errors of img2prog.

Every error a user can cause derives from :class:`Img2ProgError`; the CLI turns
it into one line on stderr and exit code 2.
"""
from __future__ import annotations


class Img2ProgError(ValueError):
    """Base class of all user-facing errors (bad input, bad files, bad options)."""


class ProgramSyntaxError(Img2ProgError):
    """Program text that does not parse.  Carries the 1-based line and column."""

    def __init__(self, message: str, *, line: int, col: int, source: str | None = None):
        self.line, self.col, self.source, self.reason = line, col, source, message
        where = f"{source}:" if source else ""
        super().__init__(f"{where}{line}:{col}: {message}")


class ProgramError(Img2ProgError):
    """A program that parses but breaks a rule (unknown name, argument count, range, loops)."""


class ShapeError(Img2ProgError):
    """A tensor or array of the wrong shape, dtype or range."""


class InputError(Img2ProgError):
    """An unreadable, missing or malformed input file."""


class CheckpointError(Img2ProgError):
    """A corrupt, truncated or foreign checkpoint."""
