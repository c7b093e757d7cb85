"""Where a cell writes its trials' MCAP recordings, and its config's ``[recording]``.

A cell serving trials (:class:`~baxter_pour.cell.service.CellController`) records each one
into ``<directory>/<trial_id>.mcap`` (:func:`recording_path`; the recorder is
:class:`~baxter_pour.recording.writer.TrialRecorder`). Where the directory is:

- the embedded simulated cell of ``learn`` / ``campaign`` (and ``bench``): beside the
  store, ``<store>.recordings/`` (:func:`recordings_beside`);
- ``baxter-pour cell`` (``--sim`` or ``--robot``): the config's ``[recording] directory``
  (relative to the config file), else beside its ``--store`` (``<store>.recordings/``),
  else ``./recordings`` (:data:`DEFAULT_DIRECTORY`, relative to where it runs).

A cell TOML (the sim cell's ``--sim-config``, the robot cell's ``--config``) may have::

    [recording]
    enabled = true          # false: record nothing (default true)
    max_mb = 200            # stop writing a trial's file past this many MB (10^6 bytes)
    directory = "recordings"  # relative to this file

Bad values are a :class:`~baxter_pour.errors.CellError` naming the file, the key and the
value (:func:`parse_recording_section`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
from pathlib import Path
from typing import Any

from baxter_pour.errors import CellError, RecordingError
from baxter_pour.recording.writer import RecordingConfig

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_DIRECTORY", "RECORDING_KEYS", "RECORDING_SECTION", "RecordingSection",
           "parse_recording_section", "recording_config", "recording_path",
           "recordings_beside"]

#: The cell TOML section.
RECORDING_SECTION = "recording"
#: Its keys.
RECORDING_KEYS = ("enabled", "max_mb", "directory")
#: ``baxter-pour cell``'s directory without a config's ``directory`` nor a ``--store``.
DEFAULT_DIRECTORY = Path("recordings")
#: A trial id as the link allows it (drivers.link.messages.TrialRequest: 1-64 characters
#: of [A-Za-z0-9_-]): never a path separator, never "." or "..".
_TRIAL_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: Bytes per MB of ``max_mb`` (SI megabytes).
_MB = 1_000_000


@dataclasses.dataclass(frozen=True)
class RecordingSection:
    """A cell config's ``[recording]``: ``enabled``; ``max_mb`` (a trial's file stops
    growing past it, MB; None: the recorder's default); ``directory`` (absolute, or None:
    the command's default)."""

    enabled: bool = True
    max_mb: float | None = None
    directory: Path | None = None


def parse_recording_section(path: str | Path, value: Any) -> RecordingSection:
    """The ``[recording]`` table ``value`` of the cell TOML at ``path`` (a relative
    ``directory`` is relative to the file's directory); :class:`CellError` naming the file,
    the key and the value for an unknown key or a bad value."""
    p = Path(path)
    if not isinstance(value, dict):
        raise CellError(f"{p}: {RECORDING_SECTION} = {value!r} must be a "
                        f"[{RECORDING_SECTION}] table")
    unknown = sorted(set(value) - set(RECORDING_KEYS))
    if unknown:
        raise CellError(f"{p}: [{RECORDING_SECTION}] unknown key(s) {unknown}; known: "
                        f"{list(RECORDING_KEYS)}")
    enabled = value.get("enabled", True)
    if not isinstance(enabled, bool):
        raise CellError(f"{p}: [{RECORDING_SECTION}] enabled = {enabled!r} must be true or "
                        "false")
    max_mb = value.get("max_mb")
    if max_mb is not None:
        if (isinstance(max_mb, bool) or not isinstance(max_mb, int | float)
                or not math.isfinite(max_mb) or max_mb <= 0):
            raise CellError(f"{p}: [{RECORDING_SECTION}] max_mb = {max_mb!r} must be a "
                            "positive number of MB")
        max_mb = float(max_mb)
        try:  # the recorder's own limits (its smallest cap)
            RecordingConfig(max_bytes=int(max_mb * _MB))
        except RecordingError as exc:
            raise CellError(f"{p}: [{RECORDING_SECTION}] max_mb = {max_mb!r}: {exc}") from None
    directory = value.get("directory")
    if directory is not None:
        if not isinstance(directory, str) or not directory.strip():
            raise CellError(f"{p}: [{RECORDING_SECTION}] directory = {directory!r} must be "
                            "a non-empty path")
        d = Path(directory).expanduser()
        directory = d if d.is_absolute() else p.parent / d
    return RecordingSection(enabled=enabled, max_mb=max_mb, directory=directory)


def recordings_beside(store: str | Path) -> Path:
    """The recordings directory beside the store at ``store``: ``<store>.recordings``."""
    s = Path(store)
    return s.with_name(s.name + ".recordings")


def recording_path(directory: str | Path, trial_id: str) -> Path:
    """``<directory>/<trial_id>.mcap``; :class:`CellError` for a trial id that is not a
    link trial id (1-64 characters of ``[A-Za-z0-9_-]``), which could leave the directory."""
    if not isinstance(trial_id, str) or _TRIAL_ID.fullmatch(trial_id) is None:
        raise CellError(f"trial id {trial_id!r} is not 1-64 characters of [A-Za-z0-9_-]: no "
                        "recording file is named after it")
    return Path(directory) / f"{trial_id}.mcap"


def recording_config(section: RecordingSection | None, *,
                     default_directory: str | Path) -> RecordingConfig | None:
    """The :class:`RecordingConfig` a cell records with (None: recording off): the
    section's directory, else ``default_directory``; its ``max_mb`` as ``max_bytes``."""
    section = section or RecordingSection()
    if not section.enabled:
        return None
    config = RecordingConfig(directory=Path(section.directory or default_directory))
    if section.max_mb is not None:
        config = dataclasses.replace(config, max_bytes=int(section.max_mb * _MB))
    return config
