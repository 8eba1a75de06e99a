"""Where commands write: one writer per output folder, whole files or none, never an input.

Every file a command writes goes through here:

- ``claim(out, outputs, inputs)``: before anything is written, the command takes the lock
  of its output folder (``OUT/.hilbench.lock``, ``fcntl.flock``, the holder's pid in it; a
  second writer is refused in one line naming that pid), and checks that no output is one
  of its inputs (the same file, by resolved path or ``os.path.samefile``) and that no
  output would be written through a symbolic link inside the folder (or is one itself);
- ``write_atomic(path, data)``: JSON, CSV, DBC, TOML and PNG results are written to a
  temporary file in the same folder, then renamed over ``path`` (``os.replace``): a reader
  sees the old file or the new one, never half of one; on a full disk nothing is left
  (``temporary_beside`` and ``replace_with`` are its two halves, for a file written over a
  run and valid only at its end: an MF4 log);
- ``cut_to_last_line(path)``: a streamed log (candump lines, sweep rows) that could not
  be written on is cut back to its last whole line;
- ``write_error(path, err)``: an ``OSError`` while writing (a full disk, a read-only
  folder, no permission) as one ``OutputError`` line naming the file;
- ``session()``: the command line's record of what a command completed (``completed()``),
  so an error or an interruption can list the outputs that are whole, and the lock's
  release when the command ends.

No ``fsync``: the guarantees are against interruptions and full disks, not power loss.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from .errors import OutputError

__all__ = [
    "LOCK_NAME",
    "Session",
    "check_inputs",
    "check_no_symlink",
    "check_outside",
    "claim",
    "cut_to_last_line",
    "lock_folder",
    "log_started",
    "record",
    "replace_with",
    "session",
    "temporary_beside",
    "write_atomic",
    "write_error",
]

#: The lock file in an output folder; it holds the pid of the process writing there.
LOCK_NAME = ".hilbench.lock"

#: ``errno`` values said as the disk's (or the folder's) fault, not a bug.
_WRITE_ERRORS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is used up",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}


def write_error(path: str | Path, err: OSError, what: str = "") -> OutputError:
    """``err`` (raised writing ``path``) as one line naming the file."""
    reason = _WRITE_ERRORS.get(err.errno or 0) or err.strerror or type(err).__name__
    return OutputError(f"{path}: cannot write{' ' + what if what else ''}: {reason}")


# -- the command's session: completed outputs, held locks ----------------------------------


@dataclass
class Session:
    """One command's outputs: those written whole (``completed``), the logs started (which
    are whole up to their last line), and the locks it holds until it ends."""

    completed: list[Path] = field(default_factory=list)
    logs: list[Path] = field(default_factory=list)
    stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)

    def written(self) -> list[Path]:
        """Every output that is whole now: the completed files and the logs that exist."""
        seen: dict[Path, None] = {}
        for p in [*self.completed, *self.logs]:
            if p.exists():
                seen.setdefault(p, None)
        return list(seen)

    def summary(self) -> str:
        """``written: A, B`` or ``nothing written``."""
        paths = self.written()
        return f"written: {', '.join(map(str, paths))}" if paths else "nothing written"


_SESSION: ContextVar[Session | None] = ContextVar("hilbench_outputs_session", default=None)


@contextlib.contextmanager
def session() -> Iterator[Session]:
    """A command's session (``hilbench.cli.main``): locks taken in it are released at its end."""
    s = Session()
    token = _SESSION.set(s)
    try:
        with s.stack:
            yield s
    finally:
        _SESSION.reset(token)


def record(path: str | Path) -> None:
    """Note ``path`` as a completed output of the command under way (if any)."""
    s = _SESSION.get()
    if s is not None:
        s.completed.append(Path(path))


def log_started(path: str | Path) -> None:
    """Note ``path`` as a log the command under way streams (not ``os.devnull``)."""
    s = _SESSION.get()
    if s is not None and Path(path) != Path(os.devnull):
        s.logs.append(Path(path))


# -- one writer per folder -------------------------------------------------------------------

#: Folders this process holds the lock of: resolved path -> [fd, depth] (a lock is taken
#: once per process: flock locks of two descriptors of one process exclude each other).
_HELD: dict[Path, list[int]] = {}


@contextlib.contextmanager
def lock_folder(folder: str | Path, option: str = "--out") -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (made if missing); ``OutputError`` naming the
    holder's pid if another process writes there. Re-entrant within a process."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        key = folder.resolve()
    except OSError as err:
        raise OutputError(
            f"{option} {folder}: cannot create {err.filename or folder}: {err.strerror}"
        ) from None
    held = _HELD.get(key)
    if held is not None:
        held[1] += 1
        try:
            yield folder
        finally:
            held[1] -= 1
        return
    lock = folder / LOCK_NAME
    check_no_symlink(lock, folder)
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as err:
        raise write_error(lock, err, "the lock") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise OutputError(
                f"{option} {folder}: another hilbench (pid {pid}) is writing there; "
                f"wait for it to end or give another {option}"
            ) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as err:
            raise write_error(lock, err, "the lock") from None
        _HELD[key] = [fd, 1]
        try:
            yield folder
        finally:
            del _HELD[key]
    finally:
        os.close(fd)  # releases the lock (the file stays: removing it would race a taker)


def claim(
    out: str | Path | None,
    outputs: Mapping[str, str | Path | None] = {},
    inputs: Mapping[str, str | Path | None] = {},
    *,
    option: str = "--out",
) -> None:
    """What a command does before it writes: every output checked against every input
    (``check_inputs``) and against symbolic links inside ``out``, then ``out``'s lock taken
    for the rest of the command (the CLI's ``session``; with none, until the process ends).
    ``outputs`` and ``inputs``: the option (or a description) naming each path."""
    check_inputs(outputs, inputs)
    for key, path in outputs.items():
        if path is None:
            continue
        check_no_symlink(Path(path), None if out is None else Path(out))
        if Path(path).is_dir():
            raise OutputError(f"{key} {path}: is a folder; give a file")
    if out is None:
        return
    s = _SESSION.get()
    cm = lock_folder(out, option)
    if s is None:
        cm.__enter__()  # no session to end it: held until this process ends
    else:
        s.stack.enter_context(cm)


# -- outputs against inputs, and symbolic links ----------------------------------------------


def _same(a: Path, b: Path) -> bool:
    try:
        if os.path.samefile(a, b):
            return True
    except OSError:
        pass  # one of them does not exist (yet): compare where they point
    return a.resolve() == b.resolve()


def check_inputs(
    outputs: Mapping[str, str | Path | None], inputs: Mapping[str, str | Path | None]
) -> None:
    """``OutputError`` if an output is an input (or two outputs are one file): a command
    never writes over what it reads. Keys name each path (an option, ``OUT/run.json``)."""
    named_in = [(k, Path(v)) for k, v in inputs.items() if v is not None]
    named_out = [(k, Path(v)) for k, v in outputs.items() if v is not None]
    for k_out, p_out in named_out:
        if p_out == Path(os.devnull):
            continue
        for k_in, p_in in named_in:
            if _same(p_out, p_in):
                raise OutputError(
                    f"{k_out} {p_out}: is the input {k_in} {p_in}; refusing to write over "
                    "it (give another path)"
                )
    for i, (k_a, p_a) in enumerate(named_out):
        for k_b, p_b in named_out[i + 1 :]:
            if p_a != Path(os.devnull) and _same(p_a, p_b):
                raise OutputError(f"{k_a} {p_a}: is also {k_b}; give them different paths")


def check_outside(folders: Mapping[str, Path], inputs: Mapping[str, str | Path | None]) -> None:
    """``OutputError`` if an input lies in a folder the command fills with files of its
    own naming (a sweep's ``runs/``): one of them could be written over it."""
    for k_dir, folder in folders.items():
        where = folder.resolve()
        for k_in, p_in in inputs.items():
            if p_in is not None and where in Path(p_in).resolve().parents:
                raise OutputError(
                    f"{k_in} {p_in}: is inside {k_dir} {folder}, which this command fills; "
                    "move it out"
                )


def check_no_symlink(path: Path, root: Path | None = None) -> None:
    """``OutputError`` if ``path`` is a symbolic link, or if a folder between ``root`` and
    it is: a write would land outside ``root``."""
    if path == Path(os.devnull):
        return
    steps = [path]
    if root is not None:
        try:
            rel = path.relative_to(root)
        except ValueError:
            rel = None
        if rel is not None:
            steps = [root.joinpath(*rel.parts[: n + 1]) for n in range(len(rel.parts))]
    for p in steps:
        if p.is_symlink():
            where = f" inside {root}" if root is not None and p != path else ""
            raise OutputError(
                f"{p}: is a symbolic link{where}; refusing to write through it "
                f"(to {os.readlink(p)})"
            )


# -- whole files -----------------------------------------------------------------------------


def write_atomic(
    path: str | Path,
    data: str | bytes | Callable[[BinaryIO], None],
    *,
    what: str = "",
) -> Path:
    """Write ``data`` (text as UTF-8, bytes, or a function writing to a binary file) to
    ``path`` whole or not at all: a temporary file beside it, renamed over it. An
    ``OSError`` is one ``OutputError`` line naming ``path`` (the temporary file removed);
    the path is recorded as completed in the command's session."""
    path = Path(path)
    check_no_symlink(path)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = temporary_beside(path)
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
        replace_with(path, tmp)
        tmp = None
    except OSError as err:
        raise write_error(path, err, what) from err
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return path


def temporary_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder (``.NAME.XXXX.tmp``), for a file
    written whole and then renamed over ``path`` (``replace_with``); ``OSError`` as it
    comes. A writer that needs the file's name (asammdf) opens it by name."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def replace_with(path: Path, tmp: Path) -> None:
    """Rename the whole file ``tmp`` (from ``temporary_beside``) over ``path``, with the
    permissions a new file gets, and record ``path`` as completed; ``OSError`` as it comes."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
    record(path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def cut_to_last_line(path: str | Path) -> None:
    """Cut ``path`` back to its last ``\\n`` (a streamed file whose last write failed half
    way); nothing if it cannot be opened."""
    try:
        with open(path, "rb+") as f:
            end = f.seek(0, os.SEEK_END)
            pos = end
            while pos > 0:
                step = min(4096, pos)
                f.seek(pos - step)
                chunk = f.read(step)
                nl = chunk.rfind(b"\n")
                if nl >= 0:
                    f.truncate(pos - step + nl + 1)
                    return
                pos -= step
            f.truncate(0)
    except OSError:
        pass
