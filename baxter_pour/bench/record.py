"""The one envelope every ``baxter-pour bench ...`` writes its figures in.

A record is a JSON object::

    {"schema": 1, "bench": "plan",
     "command": "baxter-pour bench plan --repeats 50 ...",   # every option, defaults included
     "git": {"revision": "<sha>" | null, "dirty": bool | null},
     "machine": {"platform": ..., "python": ..., "cpu_count": ..., "cpu_model": ...,
                 "memory_total_bytes": ..., "load_avg_1m": ...},
     "timestamp_utc": "2026-12-15T08:40:00+00:00",
     "figures": {...}}                                        # the bench's own medians, ratios

Nothing in it names the host. The command line is rebuilt from the parsed options (so it
reproduces the run whatever spelling was typed).
``git.dirty`` says whether the tracked and untracked files differ from the revision,
ignoring the committed records under ``docs/benchmarks/`` themselves (rewriting them
must not mark the next run dirty).
Without git, or outside a checkout, both git fields are ``null``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import os
import platform
import shlex
import subprocess
from pathlib import Path
from typing import Any

from baxter_pour import jsonio

__all__ = [
    "DEFAULT_OUT_DIR",
    "RECORD_DIR",
    "REPO_ROOT",
    "SCHEMA",
    "RecordError",
    "add_out_argument",
    "command_line",
    "envelope",
    "git_revision",
    "machine",
    "out_path",
    "read",
    "write",
]

log = logging.getLogger(__name__)

#: Version of the envelope's layout.
SCHEMA = 1
#: The repository root (this file is ``baxter_pour/bench/record.py``).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: Where the committed records live, relative to the repository root.
RECORD_DIR = Path("docs/benchmarks")
#: Where a bench writes when ``--out`` is not given.
DEFAULT_OUT_DIR = Path("out/bench")

_PROG = "baxter-pour bench"


class RecordError(ValueError):
    """A benchmark record cannot be read or does not have the envelope's layout."""


def add_out_argument(parser: argparse.ArgumentParser, bench: str) -> None:
    """``--out FILE_OR_DIR`` (default ``out/bench/<bench>.json``); remembers the bench's
    name and parser so :func:`command_line` can rebuild the invocation."""
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT_DIR / f"{bench}.json", metavar="FILE_OR_DIR",
        help=f"JSON record: a .json file, or a directory for {bench}.json in it "
             f"(default {DEFAULT_OUT_DIR / f'{bench}.json'})")
    parser.set_defaults(bench_name=bench, bench_parser=parser)


def out_path(out: Path, bench: str) -> Path:
    """The record file for ``--out``: itself if it ends in ``.json``, else ``out/<bench>.json``."""
    return out if out.suffix == ".json" else out / f"{bench}.json"


def _format_value(action: argparse.Action, value: Any) -> list[str]:
    if isinstance(value, list | tuple):
        items = [str(v) for v in value]
        # nargs=N options take separate words; list-typed ones (``--sizes 25,50``) one.
        return items if action.nargs not in (None, "?") else [",".join(items)]
    return [str(value)]


def command_line(args: argparse.Namespace) -> str:
    """The full command of a bench run, every option spelled out (defaults included)."""
    parser: argparse.ArgumentParser = args.bench_parser
    words = [*shlex.split(_PROG), args.bench_name]
    for action in parser._actions:
        if not action.option_strings or action.dest in ("help", argparse.SUPPRESS):
            continue
        value = getattr(args, action.dest, None)
        flag = max(action.option_strings, key=len)
        if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
            if value != action.default:
                words.append(flag)
        elif value is not None:
            words += [flag, *_format_value(action, value)]
    return shlex.join(words)


def _git(*argv: str) -> str | None:
    try:
        proc = subprocess.run(["git", *argv], cwd=REPO_ROOT, capture_output=True, text=True,
                              timeout=10.0, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.info("git %s unavailable: %s", " ".join(argv), exc)
        return None
    if proc.returncode != 0:
        log.info("git %s failed (%d): %s", " ".join(argv), proc.returncode,
                 proc.stderr.strip())
        return None
    return proc.stdout


def git_revision() -> dict[str, Any]:
    """``{"revision": sha or None, "dirty": bool or None}`` of the checkout this runs from."""
    head = _git("rev-parse", "HEAD")
    if head is None:
        return {"revision": None, "dirty": None}
    status = _git("status", "--porcelain", "--", ".", f":(exclude){RECORD_DIR.as_posix()}")
    return {"revision": head.strip(), "dirty": None if status is None else bool(status.strip())}


def _proc_field(path: str, key: str) -> str | None:
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                name, _, value = line.partition(":")
                if name.strip() == key:
                    return value.strip()
    except OSError:
        return None
    return None


def _memory_total_bytes() -> int | None:
    kib = _proc_field("/proc/meminfo", "MemTotal")
    if kib is not None and kib.split()[0].isdigit():
        return int(kib.split()[0]) * 1024
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def machine() -> dict[str, Any]:
    """What the figures were taken on, without the host's name."""
    try:
        load: float | None = round(os.getloadavg()[0], 2)
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "cpu_count": os.cpu_count(),
        "cpu_model": _proc_field("/proc/cpuinfo", "model name"),
        "memory_total_bytes": _memory_total_bytes(),
        "load_avg_1m": load,
    }


def envelope(bench: str, command: str, figures: dict[str, Any]) -> dict[str, Any]:
    """The record of one run of ``bench``: provenance plus its ``figures``."""
    return {
        "schema": SCHEMA,
        "bench": bench,
        "command": command,
        "git": git_revision(),
        "machine": machine(),
        "timestamp_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "figures": figures,
    }


def write(args: argparse.Namespace, figures: dict[str, Any]) -> Path:
    """Write the record of this bench run where ``--out`` says; the path written."""
    path = out_path(args.out, args.bench_name)
    record = envelope(args.bench_name, command_line(args), jsonio.strict(figures))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(jsonio.dumps(record, indent=2) + "\n", encoding="utf-8")
    log.info("bench %s: wrote %s", args.bench_name, path)
    return path


_KEYS = ("schema", "bench", "command", "git", "machine", "timestamp_utc", "figures")


def read(path: Path) -> dict[str, Any]:
    """A record written by :func:`write`, checked for the envelope's keys and schema."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise RecordError(f"{path}: not a readable JSON record: {exc}") from exc
    if not isinstance(doc, dict):
        raise RecordError(f"{path}: a record is a JSON object, got {type(doc).__name__}")
    missing = [k for k in _KEYS if k not in doc]
    if missing:
        raise RecordError(f"{path}: not a bench record, missing {missing}")
    if doc["schema"] != SCHEMA:
        raise RecordError(f"{path}: schema {doc['schema']!r}, this reader knows {SCHEMA}")
    return doc
