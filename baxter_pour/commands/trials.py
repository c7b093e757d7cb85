"""``baxter-pour trials``: list, export or show the trial store (opened read-only).

``trials show ID`` prints one row and draws its recording (:mod:`baxter_pour.recording.
plot`); ``trials export --mcap DIR`` copies the listed rows' recordings into ``DIR`` with an
``index.json``. Both only read the store.
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import shutil
from pathlib import Path
from typing import Any

from baxter_pour import jsonio
from baxter_pour.campaign import (
    format_table,
)
from baxter_pour.commands import common
from baxter_pour.errors import CampaignError, CommandError, ExitCode
from baxter_pour.inputs import at_least
from baxter_pour.store import PARAM_COLUMNS, STATUSES, TRIAL_COLUMNS, TrialRow, TrialStore

log = logging.getLogger(__name__)

__all__ = ["find_row", "recording_path", "register", "show_row"]

#: ``trials list``'s default of ``--last``.
LAST_DEFAULT = 50
#: The name of ``trials export --mcap DIR``'s index.
INDEX_NAME = "index.json"


def find_row(store: TrialStore, ident: str) -> TrialRow:
    """The row ``ident`` names: its row id (an integer, as ``trials list`` prints it), its
    trial_id, or a unique prefix of a trial_id. :class:`CommandError` (exit 2) naming
    ``ident`` for none or for several."""
    ident = ident.strip()
    if not ident:
        raise CommandError("trials show needs a trial: its row id (trials list) or trial_id")
    rows = store.trials()
    if ident.isdigit():
        for r in rows:
            if int(r["id"]) == int(ident):
                return r
    exact = [r for r in rows if r["trial_id"] == ident]
    if exact:
        return exact[0]
    matches = [r for r in rows if str(r["trial_id"]).startswith(ident)]
    if len(matches) == 1:
        return matches[0]
    if matches:
        names = ", ".join(f"{r['id']} ({r['trial_id']})" for r in matches[:5])
        more = f" and {len(matches) - 5} more" if len(matches) > 5 else ""
        raise CommandError(f"trial {ident!r} is ambiguous in {store.path}: it starts "
                           f"{len(matches)} trial ids ({names}{more}); give more of it")
    last = f" (row ids 1..{rows[-1]['id']})" if rows else " (the store is empty)"
    raise CommandError(f"no trial {ident!r} in {store.path}{last}: give a row id as "
                       "`trials list` prints it, a trial_id or a unique prefix of one")


def recording_path(row: TrialRow, store_path: Path) -> Path | None:
    """Where ``row``'s recording is. Its ``recording`` column is the path the cell wrote
    (on the cell's host; a relative one is relative to where the cell ran): that path if
    the file is there, else relative to the store's directory, else the same name in the
    recordings directory beside the store (``<store>.recordings/``: a store moved or copied
    with its recordings), else the column's path as it is (missing). A row without the
    column's value (a store from before recordings): the embedded cell's place,
    ``<store>.recordings/<trial_id>.mcap``, if a file is there. None: no recording."""
    beside = store_path.with_name(store_path.name + ".recordings")
    value = row.values.get("recording")
    if not value:
        guess = beside / f"{row['trial_id']}.mcap"
        return guess if guess.is_file() else None
    p = Path(str(value))
    candidates = [p, *(() if p.is_absolute() else (store_path.parent / p,)), beside / p.name]
    return next((c for c in candidates if c.is_file()), p)


def _when(ns: Any) -> str:
    if not ns:
        return ""
    t = datetime.datetime.fromtimestamp(int(ns) / 1e9, tz=datetime.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _num(v: Any, fmt: str, unit: str = "") -> str:
    return "" if v is None else f"{float(v):{fmt}}{unit}"


def show_row(row: TrialRow, recording: Path | None) -> list[tuple[str, str]]:
    """``row`` as (key, value) lines for a person to read: what happened, with what
    parameters, how long each stage took, how well the arm tracked, where the recording
    is."""
    v = row.values
    status = v["status"] + (f" ({v['failure_kind']})" if v.get("failure_kind") else "")
    out: list[tuple[str, str]] = [
        ("id", str(v["id"])), ("trial_id", str(v["trial_id"])),
        ("status", status),
        ("result", str(v.get("result_status") or "")),
        ("reason", str(v.get("reason") or "")),
        ("measured", _num(v.get("measured_g"), ".1f", " g")),
        ("scale state", str(v.get("scale_state") or "")),
        ("target", (_num(v.get("target_g"), ".1f", " g")
                    + (f" ± {float(v['tol_g']):.1f} g" if v.get("tol_g") else ""))),
        ("campaign", " / ".join(str(x) for x in (v.get("campaign"), v.get("role"),
                                                 v.get("search")) if x)),
        ("cell", f"{v['cell']} ({'simulated' if v['simulated'] else 'real'})"),
    ]
    out += [(f"param {c}", f"{float(v[c]):.4f}") for c in PARAM_COLUMNS]
    timings = json.loads(v["timings_s"]) if v.get("timings_s") else {}
    if timings:
        out.append(("timings", ", ".join(f"{k} {float(t):.3f} s" for k, t in timings.items())))
    out += [
        ("plan duration", _num(v.get("plan_duration_s"), ".3f", " s")),
        ("tracking error", _num(v.get("tracking_error_rad"), ".5f", " rad (max |measured − "
                                "planned| while streaming)")),
        ("plan digest", str(v.get("plan_digest") or "")),
        ("bottle left", _num(v.get("bottle_left_g"), ".1f", " g")
         + (f" ± {float(v['bottle_left_se_g']):.1f} g" if v.get("bottle_left_se_g") else "")),
        ("started", _when(v.get("trial_started_ns") or v.get("created_ns"))),
        ("finished", _when(v.get("trial_finished_ns") or v.get("completed_ns"))),
    ]
    devs = json.loads(v["deviations"]) if v.get("deviations") else []
    out += [("deviation", str(d)) for d in devs]
    out.append(("recording", str(recording) if recording is not None else "none"))
    return [(k, s) for k, s in out if s != ""]


def _print_pairs(pairs: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in pairs)
    for k, s in pairs:
        print(f"{k:<{width}}  {s}")


def _geometry(row: TrialRow) -> Any:
    """The row's cell geometry (its ``cell_config``'s), else None (the default cell)."""
    from trajectories.cell import CellGeometry
    from trajectories.errors import CellConfigError

    try:
        g = json.loads(row["cell_config"]).get("geometry")
        return CellGeometry.from_mapping(g) if isinstance(g, dict) else None
    except (ValueError, TypeError, CellConfigError) as exc:
        log.warning("trial %s: its cell's geometry is not readable (%s); the default "
                    "cell's is used for the measured tilt and cup", row["trial_id"], exc)
        return None


def run_show(store: TrialStore, args: argparse.Namespace) -> int:
    if not args.id:
        raise CommandError("trials show needs a trial: its row id (trials list) or trial_id")
    row = find_row(store, args.id)
    rec_path = recording_path(row, store.path)
    _print_pairs(show_row(row, rec_path))
    if rec_path is None:
        print(f"trial {row['trial_id']} has no recording (recorded with recordings off, or "
              "before they existed): nothing to plot")
        return int(ExitCode.FAILED)
    if not rec_path.is_file():
        print(f"trial {row['trial_id']}: its recording {rec_path} is missing: nothing to plot")
        return int(ExitCode.FAILED)
    from baxter_pour.recording.plot import plot_trial
    from baxter_pour.recording.reader import read_recording

    rec = read_recording(rec_path)
    out = Path(args.out) if args.out else rec_path.with_suffix(".png")
    series = plot_trial(rec, out, geometry=_geometry(row),
                        title=f"trial {row['id']} ({row['trial_id']})")
    if series.truncated:
        print(f"recording {rec_path} is cut (no footer: its process was killed); plotted "
              "up to where it ends")
    if series.stopped:
        print(f"stopped at {series.stopped_t_s:.2f} s: {series.stop_reason}")
    print(f"wrote {out}")
    return 0


def run_export_mcap(store: TrialStore, rows: list[TrialRow], directory: Path) -> int:
    """Copy the recordings of ``rows`` into ``directory`` as ``<trial_id>.mcap`` with an
    index (JSON: row id, trial_id, status, grams, file or null, and why it is null)."""
    directory.mkdir(parents=True, exist_ok=True)
    index, copied, missing, none = [], 0, [], 0
    for r in rows:
        src = recording_path(r, store.path)
        entry: dict[str, Any] = {"id": r["id"], "trial_id": r["trial_id"],
                                 "status": r["status"], "grams": r["measured_g"],
                                 "file": None}
        if src is None:
            entry["missing"] = "no recording"
            none += 1
        elif not src.is_file():
            entry["missing"] = f"{src} not found"
            missing.append(f"{r['id']} ({r['trial_id']}): {src}")
        else:
            dst = directory / f"{r['trial_id']}.mcap"
            if src.resolve() != dst.resolve():
                shutil.copy2(src, dst)
            entry["file"] = dst.name
            copied += 1
        index.append(entry)
    jsonio.write_json(directory / INDEX_NAME, {"store": str(store.path), "trials": index})
    for m in missing:
        print(f"missing recording of trial {m}")
    print(f"copied {copied} recording(s) of {len(rows)} trial(s) to {directory}"
          + (f"; {len(missing)} missing" if missing else "")
          + (f"; {none} without a recording" if none else "")
          + f"; index {directory / INDEX_NAME}")
    return 0


def run_trials(args: argparse.Namespace) -> int:
    # Read-only: no lock taken, nothing recovered or replayed (a missing, empty or
    # damaged store is a StoreError, exit 2).
    with TrialStore(args.store, read_only=True) as store:
        if args.action == "show":
            return run_show(store, args)
        if args.id:
            raise CommandError(f"trials {args.action} takes no trial ({args.id!r}): "
                               "that is `trials show ID`")
        if args.last is not None:
            at_least("--last", args.last, 1)
        rows = store.trials(campaign=args.campaign, status=args.status)
        if args.action == "export":
            if not args.out and not args.mcap:
                raise CampaignError("trials export needs --out FILE.csv or FILE.json, or "
                                    "--mcap DIR")
            if args.out:
                out = Path(args.out)
                if out.suffix not in (".json", ".csv"):
                    raise CampaignError(f"--out {out}: use a .csv or .json file name")
                out.parent.mkdir(parents=True, exist_ok=True)
                if out.suffix == ".json":
                    store.export_json(out)
                else:
                    store.export_csv(out)
                print(f"wrote {store.count()} trials to {out}")
            if args.mcap:
                listed = rows[-args.last:] if args.last is not None else rows
                return run_export_mcap(store, listed, Path(args.mcap))
            return 0
        listed = rows[-(args.last if args.last is not None else LAST_DEFAULT):]
        shown = [{
            "id": r["id"], "campaign": r["campaign"] or "", "role": r["role"],
            "search": r["search"] or "",
            "status": r["status"] + (f" ({r['failure_kind']})" if r.lost else ""),
            "grams": r["measured_g"],
            "params": " ".join(f"{v:.3f}" for v in r.params),
            "sim": "yes" if r["simulated"] else "no",
            "reason": (r["reason"] or "")[:60],
        } for r in listed]
        print(format_table(shown, ["id", "campaign", "role", "search", "status", "grams",
                                   "params", "sim", "reason"]))
        which = ", ".join(f"{k} {v}" for k, v in (("campaign", args.campaign),
                                                  ("status", args.status)) if v)
        print(f"{len(listed)} of {len(rows)} trial(s)" + (f" ({which})" if which else "")
              + f"; columns of an export: {len(TRIAL_COLUMNS)}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "trials", help="list, export or show the trial store",
        description="list the trial store, export it (CSV/JSON rows, or the recordings "
                    "with --mcap DIR), or show one trial: its row and a PNG of its "
                    "recording (weight, tilt, spout-to-cup distance, tracking error)",
        epilog=f"exit codes: {ExitCode.OK:d} ok, {ExitCode.FAILED:d} show: the trial has no "
               f"recording (the row is printed), {ExitCode.USAGE:d} no such trial, or a "
               "missing or damaged store")
    p.add_argument("action", choices=("list", "export", "show"), nargs="?", default="list")
    p.add_argument("id", nargs="?", default=None,
                   help="show: the trial, its row id (as `trials list` prints it), its "
                        "trial_id or a unique prefix of one")
    p.add_argument("--store", default=common.DEFAULT_STORE,
                   help=f"trial store (default {common.DEFAULT_STORE})")
    p.add_argument("--campaign", default=None, help="only this campaign")
    p.add_argument("--status", default=None,
                   choices=STATUSES)
    p.add_argument("--last", type=int, default=None,
                   help=f"list (export --mcap): the last N (default {LAST_DEFAULT}; every "
                        "row for export --mcap)")
    p.add_argument("--out", default=None,
                   help="export: FILE.csv or FILE.json; show: the PNG (default: beside the "
                        "recording, <trial_id>.png)")
    p.add_argument("--mcap", default=None, metavar="DIR",
                   help="export: copy the listed rows' recordings (.mcap) into DIR, with "
                        f"an {INDEX_NAME} (row id, trial_id, status, grams, file)")
    p.set_defaults(func=run_trials)
