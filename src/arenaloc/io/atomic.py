"""The one way arenaloc writes a file: into a temporary file beside it, then renamed into place.

A reader of an output (an estimate, a report page, a profile, a tuned config) sees the complete
old file or the complete new one, never a torn one: the new content goes to a hidden temporary
file in the same folder (same filesystem, so the rename is atomic), is flushed and fsync'ed,
and only then replaces the target with :func:`os.replace`. On any failure (full disk, a folder
where the file should be, no permission, Ctrl-C, SIGTERM) the temporary file is removed, the
previous file is untouched, and the error is an :class:`OutputError` naming the output. Two
processes writing one path each rename a complete file: the last rename wins, the content never
interleaves. After ``kill -9`` mid-write a hidden ``.<name>.*.tmp<suffix>`` file may remain;
the target itself is never torn.

A folder output (a ROS 2 bag directory) is written the same way by :func:`atomic_folder`: into a
hidden folder beside it, then renamed into place; an existing folder there is first renamed
aside and removed only after the new one is in place, so a reader sees the whole old bag, for an
instant no bag, or the whole new one, never a half-written one.

Only arenaloc's own earlier output is ever replaced. Every writer names the
:class:`~arenaloc.io.own.OutputKind` it writes, and a path may be replaced only if nothing is
there or the kind recognises what is there as arenaloc's earlier output of that kind
(:func:`replaceable_file`, :func:`replaceable_folder`): never a device, a pipe, a folder where a
file goes, someone's file under an output's name, nor a folder of someone's files. A command
checks all its outputs before any work (:func:`check_outputs`; :func:`refuse_inputs` keeps them
off its inputs) and each writer checks its own again when it writes: each refusal is an
:class:`OutputError` naming the path and why, before anything is written.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import OutputError
from .own import OutputKind

__all__ = ["OutputError", "OutputKind", "atomic_folder", "atomic_output", "check_outputs", "output_file",
           "output_folder", "refuse_inputs", "replaceable_file", "replaceable_folder", "write_atomic",
           "write_text_atomic"]

#: What every refusal to replace something ends with: the way out is the user's, never arenaloc's.
_WAY_OUT = "not replaced (remove it or choose another path)"


def _problem(exc: OSError) -> str:
    return f"cannot write it: {exc.strerror or type(exc).__name__}" + (f" (errno {exc.errno})" if exc.errno else "")


def output_folder(path: str | Path, what: str = "output folder") -> Path:
    """``path`` as an existing folder (created with its parents), or an :class:`OutputError` naming it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(path, f"is a file, not a folder (the {what})")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(path, f"cannot create the {what}: {exc.strerror or exc}") from None
    return path


def replaceable_file(path: str | Path, kind: OutputKind) -> Path:
    """``path`` if a file output of ``kind`` may be written there: nothing is there, or a file
    ``kind`` recognises as arenaloc's own earlier output (the one rule every writer follows). An
    :class:`OutputError` naming the path for anything else: a folder, a device, a pipe, a broken
    link, or someone's file."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(path, "is a folder, not a file")
    if path.exists() and not path.is_file():
        # Not "remove it": a device (/dev/null, a serial port) is nothing to remove.
        raise OutputError(path, "is not a regular file (a device or a pipe?): not replaced; choose another path")
    if path.is_symlink() and not path.exists():
        raise OutputError(path, f"is a broken symbolic link: {_WAY_OUT}")
    if path.exists() and not kind.is_own(path):
        raise OutputError(path, f"is not arenaloc's own earlier {kind.name}: {_WAY_OUT}")
    return path


def check_outputs(planned: Iterable[tuple[str | Path, OutputKind]]) -> list[Path]:
    """Each ``(path, kind)`` a command will write checked by :func:`replaceable_file`, before any
    work: the first that may not be written is the :class:`OutputError`. Returns the paths."""
    return [replaceable_file(path, kind) for path, kind in planned]


def refuse_inputs(outputs: Iterable[str | Path], inputs: Iterable[str | Path]) -> None:
    """An :class:`OutputError` if any of ``outputs`` is one of ``inputs`` (the same file or folder,
    by any name or link): a run never writes over what it reads."""
    existing = [Path(p) for p in inputs if Path(p).exists()]
    for out in map(Path, outputs):
        if not out.exists():
            continue
        for given in existing:
            if os.path.samefile(out, given):
                raise OutputError(out, f"is an input of this run ({given}): not replaced; choose another output")


def output_file(path: str | Path, kind: OutputKind) -> Path:
    """``path`` checked as a file of ``kind`` arenaloc may write (its folder created): fail before the work, not after."""
    path = replaceable_file(path, kind)
    output_folder(path.parent if str(path.parent) else Path("."), f"folder of {path.name}")
    return path


@contextmanager
def atomic_output(path: str | Path, kind: OutputKind) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without error, it becomes ``path``.

    ``path`` is first checked by :func:`replaceable_file` with ``kind``, the kind of file written.
    Write to the yielded path with any writer that takes a path (``savemat``, ``savefig``,
    ``open``); it keeps ``path``'s suffix, so writers that choose the format by suffix still do.
    An ``OSError`` from the block, the fsync or the rename is an :class:`OutputError` naming
    ``path``; any exception removes the temporary file and leaves ``path`` as it was.
    """
    path = replaceable_file(path, kind)
    folder = path.parent if str(path.parent) else Path(".")
    if folder.exists() and not folder.is_dir():
        raise OutputError(path, f"its folder {folder} is a file")
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=folder)
    except OSError as exc:
        raise OutputError(path, _problem(exc)) from None
    os.close(fd)
    tmp = Path(name)
    try:
        try:
            yield tmp
            with tmp.open("rb+") as fh:
                os.fsync(fh.fileno())
            # mkstemp makes the file 0600; an output gets the usual permissions (umask applied).
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, path)
        except OSError as exc:
            raise OutputError(path, _problem(exc)) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def replaceable_folder(path: str | Path, kind: OutputKind) -> Path:
    """``path`` if nothing is there, an empty folder is, or a folder ``kind`` recognises as
    arenaloc's earlier output of its kind; an :class:`OutputError` for anything else (a file, a
    device, a folder of someone's files)."""
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise OutputError(path, f"is not a folder: the {kind.name} goes in a folder of its own; {_WAY_OUT}")
    if path.is_dir() and any(path.iterdir()) and not kind.is_own(path):
        raise OutputError(path, f"is a folder that is not arenaloc's own earlier {kind.name}: {_WAY_OUT}")
    return path


@contextmanager
def atomic_folder(path: str | Path, kind: OutputKind) -> Iterator[Path]:
    """Yield a path (not yet existing) in a hidden folder beside ``path``; when the block ends without
    error, the folder made there (every file fsync'ed) replaces ``path`` (see the module docstring).

    ``path`` is first checked by :func:`replaceable_folder` with ``kind``. Any exception removes
    what the block wrote and leaves ``path`` as it was; an ``OSError`` is an
    :class:`OutputError` naming ``path``.
    """
    path = replaceable_folder(path, kind)
    folder = path.parent if str(path.parent) else Path(".")
    if folder.exists() and not folder.is_dir():
        raise OutputError(path, f"its folder {folder} is a file")
    try:
        work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder))
    except OSError as exc:
        raise OutputError(path, _problem(exc)) from None
    new, old = work / path.name, work / ".previous"
    try:
        try:
            yield new
            for file in (f for f in new.rglob("*") if f.is_file()):
                with file.open("rb+") as fh:
                    os.fsync(fh.fileno())
            if path.exists() or path.is_symlink():
                os.replace(path, old)
            try:
                os.replace(new, path)
            except OSError:
                if old.exists() and not path.exists():
                    os.replace(old, path)  # put the previous output back
                raise
        except OSError as exc:
            raise OutputError(path, _problem(exc)) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def write_atomic(path: str | Path, write: Callable[[Path], object], kind: OutputKind) -> Path:
    """Call ``write(temp_path)`` and rename the result into ``path``, a file of ``kind`` (see :func:`atomic_output`)."""
    path = Path(path)
    with atomic_output(path, kind) as tmp:
        write(tmp)
    return path


def write_text_atomic(path: str | Path, text: str, kind: OutputKind) -> Path:
    """Write ``text`` (UTF-8) to ``path``, a file of ``kind``, atomically."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), kind)
