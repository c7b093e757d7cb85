"""``baxter-pour trials``: list or export the trial store (opened read-only)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from baxter_pour.campaign import (
    format_table,
)
from baxter_pour.commands import common
from baxter_pour.errors import CampaignError
from baxter_pour.inputs import at_least
from baxter_pour.store import STATUSES, TRIAL_COLUMNS, TrialStore

log = logging.getLogger(__name__)

__all__ = ["register"]


def run_trials(args: argparse.Namespace) -> int:
    # Read-only: no lock taken, nothing recovered or replayed (a missing, empty or
    # damaged store is a StoreError, exit 2).
    with TrialStore(args.store, read_only=True) as store:
        if args.action == "export":
            if not args.out:
                raise CampaignError("trials export needs --out FILE.csv or FILE.json")
            out = Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.suffix == ".json":
                store.export_json(out)
            elif out.suffix == ".csv":
                store.export_csv(out)
            else:
                raise CampaignError(f"--out {out}: use a .csv or .json file name")
            print(f"wrote {store.count()} trials to {out}")
            return 0
        at_least("--last", args.last, 1)
        rows = store.trials(campaign=args.campaign, status=args.status)
        listed = rows[-args.last:]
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
    p = subparsers.add_parser("trials", help="list or export the trial store")
    p.add_argument("action", choices=("list", "export"), nargs="?", default="list")
    p.add_argument("--store", default=common.DEFAULT_STORE,
                   help=f"trial store (default {common.DEFAULT_STORE})")
    p.add_argument("--campaign", default=None, help="only this campaign")
    p.add_argument("--status", default=None,
                   choices=STATUSES)
    p.add_argument("--last", type=int, default=50, help="list the last N (default 50)")
    p.add_argument("--out", default=None, help="export: FILE.csv or FILE.json")
    p.set_defaults(func=run_trials)
