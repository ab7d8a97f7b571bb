"""Artifact files: atomic writes (an artifact is either complete on disk or not there at all), checked loads, writer locks."""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import os
import pickle
import re
import secrets
import shutil
import socket
import sys
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_helios.common.errors import HeliosError

try:
    import fcntl
except ImportError:  # (Windows) the recorded pid tells a live holder
    fcntl = None  # type: ignore[assignment]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Not tempfile.mkstemp: its files are mode 0600, and the artifact would keep that mode. Opened
    # with 0666, the file gets the umask's mode (0644), as every other file; the name carries the
    # writer's pid, so clean_stale_tmp can tell a dead writer's leftover from a live one's file.
    while True:
        tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{TMP_SUFFIX}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
    try:
        with deferred_interrupts():  # a stop waits for the write: never a file cut mid-way, nor torch's error for it
            yield tmp
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


TMP_SUFFIX = ".tmp"
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.tmp$")
_OLD_TMP_RE = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp$")  # tempfile.mkstemp's names


def clean_stale_tmp(folder: str | os.PathLike, min_age_s: float = 60.0) -> list[Path]:
    """Remove the leftovers of interrupted :func:`atomic_path` writes in ``folder``; returns them.

    A temporary file whose writer (the pid in its name) is no longer alive is removed; one in the
    older ``mkstemp`` naming (no pid) only once it is ``min_age_s`` old, so a live writer keeps its file.
    """
    import time

    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    now = time.time()
    for child in folder.iterdir():
        match = _TMP_RE.match(child.name)
        if (not match and not _OLD_TMP_RE.match(child.name)) or not child.is_file():
            continue
        pid = match.group("pid") if match else None
        try:
            if pid is not None:
                if int(pid) == os.getpid() or _pid_alive(int(pid)):
                    continue
            elif now - child.stat().st_mtime < min_age_s:
                continue
            child.unlink()
            removed.append(child)
        except OSError:
            continue
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: The first bytes of a zip archive (SB3 model zips and ``torch.save`` files are zip archives).
ZIP_MAGIC = b"PK\x03\x04"


def is_zip_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` starts as a zip archive does: a damaged zip still does, a file of another kind does not."""
    try:
        with open(path, "rb") as handle:
            return handle.read(4) == ZIP_MAGIC
    except OSError:
        return False


def zip_crc_problem(path: str | os.PathLike) -> str | None:
    """Why the zip archive ``path`` is damaged (truncated, unreadable, a member failing its CRC check); None if intact.

    A content check: every member is read and checked against its CRC, so a zip with a few bytes
    overwritten is caught as well as a truncated one (neither ``torch.load`` nor SB3 checks the CRCs).
    """
    import zlib

    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, ValueError, RuntimeError, NotImplementedError) as exc:
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'}"
    return None if bad is None else f"member {bad!r} fails its CRC check"


def check_torch_file(path: str | os.PathLike, what: str, fix: str) -> None:
    """Refuse a damaged ``torch.save`` file (:func:`zip_crc_problem`) with a one-line error before it is loaded.

    A file that is no zip at all (an older torch format, a file of another kind) is left to
    ``torch.load`` and the caller's own message for it.
    """
    if is_zip_file(path):
        problem = zip_crc_problem(path)
        if problem is not None:
            raise HeliosError(f"{what} {str(path)!r} is damaged ({problem}); {fix}")


#: The lock file of a folder's one writer (:func:`writer_lock`): a run folder's (``train``), a bench folder's (``bench``).
LOCK_NAME = "writer.lock"


def _lock_owner(fd: int) -> tuple[int, str] | None:
    """The (pid, host) a lock file records; None if it records none (new, or cut short)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        record = json.loads(os.read(fd, 4096).decode())
        return int(record["pid"]), str(record["host"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _held_error(path: Path, what: str, owner: tuple[int, str] | None, hint: str = "") -> HeliosError:
    who = "an unknown process" if owner is None else f"pid {owner[0]} on {owner[1]}"
    return HeliosError(f"{what} {str(path.parent)!r} is being written by {who} (lock {path.name}); wait for it to end "
                       f"or stop it{hint}")  # fmt: skip


def _flock(fd: int) -> bool:
    """Lock ``fd`` without waiting: True, False where there is no ``flock`` (platform, file system); BlockingIOError if held."""
    if fcntl is None:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise
    except OSError:
        return False
    return True


def _acquire_lock(path: Path, what: str) -> int:
    """Open and lock ``path`` for this process; returns its descriptor. HeliosError if a live process holds it.

    ``flock`` tells a live holder (the kernel releases a dead one's); without it, a recorded pid
    on this host that is still running (or any on another host) does.
    """
    me = (os.getpid(), socket.gethostname())
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            flocked = _flock(fd)
        except BlockingIOError:
            owner = _lock_owner(fd)
            os.close(fd)
            raise _held_error(path, what, owner) from None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)  # locked a file its holder removed on release: lock the new one
    owner = _lock_owner(fd)
    if owner is not None and owner != me:
        if not flocked and (owner[1] != me[1] or _pid_alive(owner[0])):
            os.close(fd)
            raise _held_error(path, what, owner, " (delete the lock file if that process is gone)")
        print(f"warning: {what} {str(path.parent)!r} was locked by pid {owner[0]} on {owner[1]}, which ended without "
              "releasing it; taking the lock over", file=sys.stderr)  # fmt: skip
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, json.dumps({"pid": me[0], "host": me[1]}).encode())
    return fd


@contextlib.contextmanager
def writer_lock(folder: str | os.PathLike, what: str) -> Iterator[Path]:
    """Hold ``folder``'s :data:`LOCK_NAME` (owner pid and host) inside the block: one writer per folder.

    A second writer gets a HeliosError naming the owner; the lock of a process that died without
    releasing it (``kill -9``) is taken over with a one-line warning. Released (the file removed)
    when the block ends, also on an error or Ctrl-C.

    :param what: the folder's name in messages (``"run folder"``, ``"bench folder"``).
    """
    path = Path(folder) / LOCK_NAME
    fd = _acquire_lock(path, what)
    try:
        yield path
    finally:
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                path.unlink()  # while still locked: no one else can hold this file
        except FileNotFoundError:
            pass  # (the folder was removed: a new run that never started)
        finally:
            os.close(fd)


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` through a temporary file and a rename.

    torch's zip writer reports a full disk as ``RuntimeError: [enforce fail at inline_container.cc] ...
    unexpected pos``: it is raised as the ``OSError`` (ENOSPC) it is, so the command says so in one line (EIO where
    the disk has room).
    """
    with atomic_path(path) as tmp:
        try:
            torch.save(obj, tmp)
        except RuntimeError as exc:
            if "inline_container" not in str(exc) and "file write failed" not in str(exc):
                raise
            # A full disk, unless the disk has room (then a quota, an I/O error, a folder removed meanwhile).
            full = shutil.disk_usage(Path(path).parent if Path(path).parent.is_dir() else ".").free < 16_000_000
            code = errno.ENOSPC if full else errno.EIO
            raise OSError(code, f"{os.strerror(code)} (torch: {str(exc).splitlines()[0][:80]})", os.fspath(path)) from exc


def atomic_write_text(text: str, path: str | os.PathLike) -> None:
    """Write a text file through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_csv(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike, columns: Sequence[str] | None = None) -> None:
    """Write ``rows`` as a CSV (``\n`` line ends) through :func:`atomic_write_text`.

    :param columns: the header; None: every key of the rows, in the order they first appear
        (a row without a column leaves its cell empty).
    """
    if columns is None:
        columns = list(dict.fromkeys(key for row in rows for key in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({key: row.get(key, "") for key in columns})
    atomic_write_text(buffer.getvalue(), path)


def save_artifact(path: str | os.PathLike, fmt: str, version: int, spec: dict[str, Any], module: torch.nn.Module) -> Path:
    """Write ``module``'s artifact (format header, version, spec, CPU weights) atomically; returns the path."""
    payload = {
        "format": fmt,
        "format_version": version,
        "spec": spec,
        "state_dict": {k: v.detach().cpu() for k, v in module.state_dict().items()},
    }
    atomic_torch_save(payload, path)
    return Path(path)


def load_artifact(
    path: str | os.PathLike,
    fmt: str,
    version: int,
    what: str,
    missing_hint: str,
    title: str | None = None,
    foreign_hints: Mapping[str, str] | None = None,
    damaged_hint: str = "write it again (a damaged artifact cannot be repaired)",
) -> dict[str, Any]:
    """The payload dict of a ``torch.save``d artifact, after checking it exists, reads, has ``fmt`` and ``version``.

    :param fmt: the payload's expected ``"format"`` header.
    :param version: the ``"format_version"`` this code reads.
    :param what: the artifact's name in messages (e.g. ``"skill model"``).
    :param missing_hint: the fix named when the file does not exist (e.g. which file to pass).
    :param title: its name in the wrong-header message (default ``what``).
    :param foreign_hints: for other artifacts' headers, a hint appended to the wrong-header message.
    :param damaged_hint: the fix named when the file's content is damaged (:func:`check_torch_file`).
    """
    path = Path(path)
    if not path.is_file():
        raise HeliosError(f"{what} {str(path)!r} does not exist; {missing_hint}")
    check_torch_file(path, what, damaged_hint)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise HeliosError(
            f"{str(path)!r} is not a readable {what} ({type(exc).__name__}); it may be truncated or of another kind"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        foreign = payload.get("format") if isinstance(payload, dict) else None
        hint = (foreign_hints or {}).get(foreign, "") if isinstance(foreign, str) else ""
        raise HeliosError(f"{str(path)!r} is not an sb3-helios {title or what} (no {fmt!r} header){hint}")
    if payload.get("format_version") != version:
        raise HeliosError(
            f"{str(path)!r} has {what.replace(' ', '-')} format version {payload.get('format_version')}; "
            f"this sb3-helios reads version {version}"
        )
    return payload


def yaml_safe(value: Any) -> Any:
    """A copy PyYAML's ``safe_dump`` accepts: tuples -> lists, paths -> str, numpy scalars -> Python."""
    if isinstance(value, Mapping):
        return {str(k): yaml_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [yaml_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


#: How a recorded relative path begins (:func:`record_path`): ``./`` or ``../``, so that it is told from a Minari id or a
#: shipped prior's name (``helios/kitchen-mixed-v0``, ``kitchen-helios``), which are recorded as they are.
_RECORDED_RELATIVE = ("./", "../", ".\\", "..\\")


def record_path(value: Any, folder: str | os.PathLike) -> Any:
    """How a record file in ``folder`` (``bench.yml``, ``args.yml``) records ``value``: an absolute path relative to ``folder``.

    The relative path starts with ``./`` or ``../`` (``../prior/skill_model.pt``), so the record keeps resolving
    (:func:`resolve_recorded`) when ``folder`` is moved or copied together with what it names, on any machine.
    Anything else is kept as it is: a Minari id, a shipped prior's name, a path given relative to the working
    directory, None; an absolute path with no relative form (another drive) too. Lists and dicts: each value.
    """
    if isinstance(value, Mapping):
        return {key: record_path(item, folder) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [record_path(item, folder) for item in value]
    if not isinstance(value, (str, os.PathLike)) or not os.path.isabs(os.fspath(value)):
        return value
    try:
        relative = Path(os.path.relpath(os.fspath(value), Path(folder).resolve())).as_posix()
    except ValueError:  # (Windows) another drive
        return os.fspath(value)
    return relative if relative == ".." or relative.startswith("../") else f"./{relative}".removesuffix("/.")


#: The entry of a record file (``bench.yml``, ``args.yml``) naming, absolute, the folder it was written in: where
#: :func:`resolve_recorded` looks for a relative path that names nothing beside the record (the folder moved alone).
WRITTEN_IN_KEY = "written_in"


def resolve_recorded(value: Any, folder: str | os.PathLike, written_in: str | os.PathLike | None = None) -> Any:
    """The absolute path a record file in ``folder`` means by ``value`` (:func:`record_path`'s inverse); others as they are.

    Only a path starting with ``./`` or ``../`` is relative to ``folder``: absolute paths (every record written
    before records were relative) and ids or names are returned unchanged. Where the path names nothing beside
    ``folder`` but does beside ``written_in`` (the folder the record was written in: the record was moved without
    what it names), that is the one. Lists and dicts: each value.
    """
    if isinstance(value, Mapping):
        return {key: resolve_recorded(item, folder, written_in) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [resolve_recorded(item, folder, written_in) for item in value]
    if not isinstance(value, str) or not (value in (".", "..") or value.startswith(_RECORDED_RELATIVE)):
        return value
    here = os.path.normpath(Path(folder).resolve() / value)
    if written_in is not None and not os.path.exists(here):
        before = os.path.normpath(Path(written_in) / value)
        if os.path.isabs(before) and os.path.exists(before):
            return before
    return here


def to_record(values: Mapping[str, Any], keys: Sequence[str], folder: str | os.PathLike, *,
              record_folder: bool = True) -> dict[str, Any]:  # fmt: skip
    """``values`` as a record file in ``folder`` holds them: the entries ``keys`` by :func:`record_path`, and, with
    ``record_folder``, the folder's absolute path under :data:`WRITTEN_IN_KEY` (a published copy leaves it out)."""
    record = {key: record_path(value, folder) if key in keys else value
              for key, value in values.items() if key != WRITTEN_IN_KEY}  # fmt: skip
    if record_folder:
        record[WRITTEN_IN_KEY] = str(Path(folder).resolve())
    return record


def from_record(saved: Mapping[str, Any], keys: Sequence[str], folder: str | os.PathLike) -> dict[str, Any]:
    """:func:`to_record`'s inverse: the entries ``keys`` of a record file in ``folder`` made absolute (:func:`resolve_recorded`)."""
    written_in = saved.get(WRITTEN_IN_KEY)
    return {key: resolve_recorded(value, folder, written_in) if key in keys else value
            for key, value in saved.items() if key != WRITTEN_IN_KEY}  # fmt: skip


@contextlib.contextmanager
def temporary_env(name: str, value: str) -> Iterator[None]:
    """Set the environment variable ``name`` to ``value`` inside the block, restored afterwards."""
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Inside the block, SIGINT and SIGTERM wait; the first one is delivered to its handler when the block ends.

    Why: a KeyboardInterrupt raised inside ``torch.save`` surfaces from its zip writer's cleanup as
    ``RuntimeError: [enforce fail at inline_container.cc] ... unexpected pos``, a traceback where the
    run should save and stop; and a snapshot of several files (a checkpoint's buffer and zip) must land
    whole or not at all. A Ctrl-C more than :data:`REPEAT_GRACE_S` after the stop began (the held signal,
    or the one whose save this is) still stops at once: a write that hangs. Blocks nest (the outermost
    delivers); ignored signals and handlers set outside Python are left alone; elsewhere than the
    main thread a no-op.
    """
    import signal
    import threading
    import time

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[tuple[int, float, Any]] = []
    old: dict[int, Any] = {}

    def _hold(signum: int, frame: Any) -> None:
        began, now = _hold.stop_began, time.monotonic()  # type: ignore[attr-defined]
        held.append((signum, now, frame))
        if began is None:
            _hold.stop_began = now  # type: ignore[attr-defined]  # a block nested from here on knows the stop began
        if signum == signal.SIGINT and began is not None and now - began > REPEAT_GRACE_S:
            raise KeyboardInterrupt("a second interrupt: stopping at once")

    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(sig)
            if handler is not signal.SIG_IGN and handler is not None:
                old[sig] = handler
        # When the stop began, if this save is a stop's (ignore_repeated_signals' handler, or an outer block's).
        _hold.stop_began = getattr(old.get(signal.SIGINT), "stop_began", None)  # type: ignore[attr-defined]
        for sig in old:
            signal.signal(sig, _hold)
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if held:
            signum, _, frame = held[0]
            handler = old[signum]
            if callable(handler):
                handler(signum, frame)  # raises KeyboardInterrupt / Terminated, or ignores a repeat, as it would have
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt so that ``kill`` saves a run as Ctrl-C does."""


#: Seconds after a first Ctrl-C / SIGTERM in which a second Ctrl-C is taken for the same stop (the
#: echo of ``timeout -s INT``, a group kill, a double key press) and ignored; a later one forces the stop.
REPEAT_GRACE_S = 5.0


def ignore_repeated_signals(first: float | None = None) -> Any:
    """The handler of SIGINT / SIGTERM once a stop has begun: SIGTERM is ignored, SIGINT within :data:`REPEAT_GRACE_S`.

    A SIGINT after the grace period raises KeyboardInterrupt again: the user's deliberate second
    Ctrl-C still stops a save or a wait that hangs (the atomic writes keep the older artifacts whole).
    """
    import signal
    import time

    start = time.monotonic() if first is None else first

    def _handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGINT and time.monotonic() - start > REPEAT_GRACE_S:
            raise KeyboardInterrupt("a second interrupt: stopping at once")

    _handler.stop_began = start  # type: ignore[attr-defined]  # read by deferred_interrupts: a save after a stop
    return _handler


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Inside the block, SIGTERM raises :class:`Terminated` (SIGINT its KeyboardInterrupt); the old handlers come back after it.

    Once one of the two has arrived, later ones are ignored until the block ends, so the save that
    follows is not cut short: ``kill -- -PGID`` and the parent's forward, the parent-death signal,
    ``timeout -s INT`` (which signals its child, then the child's group). A Ctrl-C more than
    :data:`REPEAT_GRACE_S` after the first still stops (:func:`ignore_repeated_signals`). Only the
    main thread can set handlers: elsewhere a no-op.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        repeated = ignore_repeated_signals()
        signal.signal(signal.SIGTERM, repeated)
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, repeated)
        if signum == signal.SIGTERM:
            raise Terminated(f"signal {signum}")
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, _raise)
    old_int = signal.getsignal(signal.SIGINT)
    if old_int is not signal.SIG_IGN:  # an ignored Ctrl-C (nohup, a background job) stays ignored
        signal.signal(signal.SIGINT, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int if old_int is not None else signal.SIG_DFL)


#: The parent of a :func:`die_with_parent` worker, as it was when the worker started.
_PARENT_PID: int | None = None


def die_with_parent() -> None:
    """Worker-process initializer: send this process SIGTERM when its parent dies (Linux; elsewhere a no-op).

    A benchmark or collection whose parent dies (``kill -9``, the OOM killer) would otherwise
    leave its spawn workers training on, unseen, holding the CPU cores. Inside
    :func:`terminate_as_interrupt` the signal saves the run first; :func:`exit_if_orphaned` then ends it.
    """
    import ctypes
    import signal
    import sys

    global _PARENT_PID
    _PARENT_PID = os.getppid()
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return


def exit_if_orphaned(code: int = 143) -> None:
    """In a :func:`die_with_parent` worker whose parent has died, exit now: no one is left to take its result.

    Seen once: a worker that saved on its parent's death signal, after the parent had waited
    2 min in the pool's shutdown, then blocked for ever on its queues (not reproduced since;
    the tests' kills end their workers without this). Exiting here rules it out.
    """
    import sys

    if _PARENT_PID is not None and os.getppid() != _PARENT_PID:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        os._exit(code)
