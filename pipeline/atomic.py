"""Atomic outputs: every file or folder a stage writes appears whole or not at all.

A writer builds its output in a temporary sibling ``.<name>.tmp-<owner>`` beside it, never inside
it (DVC would cache whatever a tracked folder holds), and swaps it in only when complete: a file
with one ``os.replace``; a folder with two renames, the previous folder parked as
``.<name>.old-<owner>`` until the new one is in place and removed after. A kill at any point leaves
the previous output (or the new one) whole, plus at most a leftover sibling.

Leftovers of dead writers go on the next write of the same output (:func:`clean_leftovers`, which
also puts back a folder parked by a swap that was cut short) and whenever a ``pearl`` command starts
(:func:`sweep_leftovers` over ``data/`` and ``reports/``), so they also go when DVC restores a
killed stage from its run cache instead of rerunning it. ``<owner>`` is the writer's pid and kernel
start time, so a live concurrent writer's siblings are never touched, even after pid reuse (on the
same host: a workspace shared by several machines would need a host in the owner too).

Fault injection for tests: ``PEARL_FAULT=<event>:<output name>`` (a shell pattern) makes the
process SIGKILL itself at that point. Events: ``writing`` (half of a file's bytes are written),
``built`` (the temporary sibling is complete, not yet swapped in), ``swapping`` (a folder's previous
version is parked, the new one not yet in place) and writer-specific ones
(``reward-checkpoints:<run>``: checkpoints saved, rewards not yet relabelled).
"""

from __future__ import annotations

import fnmatch
import glob
import io
import json
import os
import re
import shutil
import signal
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

FAULT_ENV = "PEARL_FAULT"
TIMINGS_DIR = Path("reports/timings")
# ".<output>.<role>-<pid>-<start>-<id>[.<suffix of a file output>]"; legacy ones have no owner
# (".x.tsv.tmp", ".x.zarr.old-1a2b")
_LEFTOVER = re.compile(r"^\.(?P<out>.+)\.(?P<role>tmp|old)(?:-(?P<owner>[^.]*))?(?:\.[^.]*)?$")


def fault_point(event: str, path: Path | str) -> None:
    """Kill this process with SIGKILL if ``PEARL_FAULT`` names ``<event>:<name of path>``."""
    pattern = os.environ.get(FAULT_ENV)
    if pattern and fnmatch.fnmatchcase(f"{event}:{Path(path).name}", pattern):
        os.kill(os.getpid(), signal.SIGKILL)


# ---------------------------------------------------------------------------------- writers


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    path = Path(path)
    with atomic_file(path) as tmp, open(tmp, "wb") as handle:
        half = len(data) // 2
        handle.write(data[:half])
        handle.flush()
        fault_point("writing", path)
        handle.write(data[half:])
        handle.flush()
        os.fsync(handle.fileno())
    return path


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(obj: Any, path: Path | str) -> Path:
    """``torch.save`` that never leaves a truncated checkpoint (serialised in memory first)."""
    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


@contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """Yield a temporary sibling to write the file into (same suffix, so writers that pick a format
    from the name still do); it replaces ``path`` on a clean exit."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    tmp = _sibling(path, "tmp", path.suffix)
    try:
        yield tmp
        fault_point("built", path)
        os.replace(tmp, path)
    finally:
        _remove(tmp)


@contextmanager
def atomic_dir(path: Path | str) -> Iterator[Path]:
    """Yield an empty temporary folder; on a clean exit it replaces the folder ``path`` as one unit."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    tmp = _sibling(path, "tmp")
    tmp.mkdir()
    try:
        yield tmp
        fault_point("built", path)
        _swap_in(tmp, path)
    finally:
        _remove(tmp)


def _swap_in(tmp: Path, path: Path) -> None:
    """Rename ``tmp`` to ``path``; the previous folder is removed only once the new one is in place."""
    if not _exists(path):
        os.replace(tmp, path)
        return
    old = _sibling(path, "old")
    os.replace(path, old)
    fault_point("swapping", path)
    os.replace(tmp, path)
    _remove(old)


def write_timings(run: str, stage: str, directory: Path = TIMINGS_DIR, **values: Any) -> Path:
    """Wall-clock figures of one stage run, ``reports/timings/<run>.<stage>.json``: kept out of the
    stores and the tracked metrics, whose bytes must not depend on the machine or the clock."""
    record = {"run": run, "stage": stage, **{k: round(v, 3) if isinstance(v, float) else v for k, v in values.items()}}
    return atomic_write_text(Path(directory) / f"{run}.{stage}.json", json.dumps(record, indent=2) + "\n")


# ---------------------------------------------------------------------------------- leftovers


def clean_leftovers(path: Path | str) -> None:
    """Remove dead writers' temporary siblings of ``path``; put back a folder a cut swap parked."""
    path = Path(path)
    if path.parent.is_dir():
        pattern = f".{glob.escape(path.name)}.*"
        _clean(path, [p for p in path.parent.glob(pattern) if _is_dead_leftover_of(p, path.name)])


def sweep_leftovers(*roots: Path | str) -> None:
    """:func:`clean_leftovers` for every output in ``roots`` and in their direct sub-folders
    (``data/target``, ``reports/eval``, ...), where the stages' outputs live."""
    for root in map(Path, roots):
        if not root.is_dir():
            continue
        folders = [root] + [d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".") and d.suffix != ".zarr"]
        for folder in folders:
            groups: dict[str, list[Path]] = {}
            for entry in folder.iterdir():
                match = _LEFTOVER.match(entry.name)
                if match and _is_dead_leftover_of(entry, match["out"]):
                    groups.setdefault(match["out"], []).append(entry)
            for name, leftovers in groups.items():
                _clean(folder / name, leftovers)


def _clean(path: Path, leftovers: list[Path]) -> None:
    olds = sorted((p for p in leftovers if _LEFTOVER.match(p.name)["role"] == "old"), key=lambda p: p.stat().st_mtime)
    for tmp in leftovers:
        if tmp not in olds:
            _remove(tmp)
    if olds and not _exists(path):  # killed between the two renames of a swap: restore
        os.replace(olds.pop(), path)
    for old in olds:
        _remove(old)


def _is_dead_leftover_of(entry: Path, name: str) -> bool:
    match = _LEFTOVER.match(entry.name)
    return bool(match) and match["out"] == name and not _owner_alive(match["owner"])


def _sibling(path: Path, role: str, suffix: str = "") -> Path:
    return path.with_name(f".{path.name}.{role}-{_owner()}-{uuid.uuid4().hex[:6]}{suffix}")


def _owner() -> str:
    pid = os.getpid()
    return f"{pid}-{_start_time(pid)}"


def _owner_alive(owner: str | None) -> bool:
    """Whether the process that named a sibling still runs (a legacy sibling has no owner: no)."""
    parts = (owner or "").split("-")
    if len(parts) != 3 or not parts[0].isdigit():
        return False
    return _start_time(int(parts[0])) == parts[1]


def _start_time(pid: int) -> str:
    """The process's start time in clock ticks since boot ("0" without /proc), "" if not running."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rpartition(")")[2].split()[19]  # field 22 of proc(5); the name may hold spaces
    except FileNotFoundError:
        if Path("/proc/self/stat").exists():
            return ""
    except OSError:
        pass
    try:  # no /proc (macOS): existence only
        os.kill(pid, 0)
    except ProcessLookupError:
        return ""
    except PermissionError:
        pass
    return "0"


def _exists(path: Path) -> bool:
    return path.exists() or path.is_symlink()


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif _exists(path):
        path.unlink(missing_ok=True)
