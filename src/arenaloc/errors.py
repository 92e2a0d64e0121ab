"""Exceptions that the command line turns into one clear line on stderr."""

from __future__ import annotations

from pathlib import Path


class ArenalocError(Exception):
    """An error a user can act on: bad input, bad config. Never shown with a traceback."""


class FileError(ArenalocError):
    """A problem with one file; the message always names it: ``"<path>: <problem>"``."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")

    def __reduce__(self):  # picklable, so errors cross process boundaries (parallel runs)
        return (type(self), (self.path, self.problem))


class InputError(FileError):
    """A file that cannot be read as what it should be."""


class OutputError(FileError):
    """An output that cannot be written (full disk, no permission, a folder where the file goes)."""
