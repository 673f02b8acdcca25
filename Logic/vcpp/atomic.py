"""Atomic file output: a reader never sees a half-written file.

Everything is written to a temporary file in the destination folder and moved
into place with :func:`os.replace`, which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, Iterator

from .errors import OutputExistsError, VCPPError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` on success.

    ``suffix`` is given to the temporary name so writers that look at the file
    extension (pynrrd, VTK) choose the right format.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise VCPPError(f"output folder {folder} does not exist: create it first")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or ".tmp", dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_with(path: str | os.PathLike, writer: Callable[[Path], None], suffix: str = "") -> None:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path, suffix=suffix) as tmp:
        writer(tmp)


def _is_output_set(folder: Path) -> bool:
    """A folder VCPP wrote: a plan document (``plan.json``, ``<planner>_plan.json``, ``plan_set.json``)
    at its top or one level down (the trajectory search's ``plan_N/``)."""
    if any(folder.glob("*plan.json")) or any(folder.glob("plan_set.json")) or any(folder.glob("*/plan.json")):
        return True
    return (folder / "candidates.csv").exists() or (folder / "rounds.csv").exists()


def check_output_folder(path: str | os.PathLike, replace: bool = False) -> Path:
    """Check, before any work, that ``path`` can take a new output set: it is not a file, and it is
    new, empty, or (with ``replace``) an earlier VCPP output set. Raises :class:`OutputExistsError`
    for an earlier output set without ``replace``, :class:`VCPPError` otherwise."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise VCPPError(f"the output folder {target} is an existing file: name a folder (new or empty)")
    if target.is_dir() and any(target.iterdir()):
        if not _is_output_set(target):
            raise VCPPError(f"the output folder {target} holds files that are not a VCPP output: "
                            "name a new or empty folder")
        if not replace:
            raise OutputExistsError(f"the output folder {target} holds an earlier plan: "
                                    "replace it, or name a new folder")
    return target


@contextlib.contextmanager
def _no_interrupt() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back for a few system calls: it is delivered when they are done."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def staged_folder(path: str | os.PathLike, replace: bool = False) -> Iterator[Path]:
    """Yield a staging folder beside ``path``; on success it takes the place of ``path`` in two
    renames that Ctrl-C cannot split, so a reader sees the whole old output set or the whole new
    one, never a mix. On failure or interrupt the staging folder is removed and ``path`` is as it was.
    ``replace``: an earlier output set at ``path`` may be replaced (see :func:`check_output_folder`)."""
    target = check_output_folder(path, replace)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise VCPPError(f"the folder {parent} (where {target.name} would go) does not exist: create it first")
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(stage, 0o777 & ~umask)  # mkdtemp makes 0700; give the folder normal permissions
    try:
        yield stage
        with _no_interrupt():
            old = None
            if target.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=parent))
                os.replace(target, old / "set")
            os.replace(stage, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
