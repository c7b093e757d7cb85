"""``baxter-pour trial``: teleoperate one pour on a running cell over Zenoh."""

from __future__ import annotations

import argparse
import contextlib
import logging
import uuid
from typing import Any

from baxter_pour import jsonio, options
from baxter_pour.campaign import recorded_trial
from baxter_pour.commands import common
from baxter_pour.store import TrialStore
from trajectories.tilt import TILT_PARAM_NAMES

log = logging.getLogger(__name__)

__all__ = ["register"]


def run_trial_cmd(args: argparse.Namespace) -> int:
    params = list(options.tilt_from_args(args))
    with contextlib.ExitStack() as stack:
        store = stack.enter_context(TrialStore(args.store)) if args.store else None
        runner = stack.enter_context(common.link_runner(args, args.cell, "teleop"))
        if store is not None:
            out = recorded_trial(store, runner, params, role="teleop", campaign="teleop",
                                 search=None, target_g=args.target, tol_g=None)
        else:
            out = runner.run(uuid.uuid4().hex, params, args.target or 0.0, {"role": "teleop"})
    if args.json:
        print(jsonio.dumps({  # strict JSON: a missing number is null, never NaN
            "status": out.status.value, "measured_g": out.measured_g, "reason": out.reason,
            "params": dict(zip(TILT_PARAM_NAMES, params, strict=True)),
            "scale_state": out.scale_state, "tracking_error_rad": out.tracking_error_rad,
            "plan_digest": out.plan_digest, "timings_s": out.timings_s,
            "simulated": out.simulated,
        }))
    elif out.ok:
        print(f"measured {out.measured_g:.1f} g (scale {out.scale_state}, tracking error "
              f"{out.tracking_error_rad:.4f} rad, {out.timings_s.get('total', 0):.2f} s)")
    else:
        print(f"trial {out.status.value}: {out.reason}")
    return 0 if out.ok else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "trial", help="teleoperate one pour over Zenoh and print the result",
        description="Send the five tilt parameters to a running cell's trial service: "
                    "waits up to --connect-timeout for the cell to appear, says who "
                    "answered (stderr), refuses a real robot cell without --real.",
        epilog=common.EXIT_CODES)
    options.add_cell_argument(p)
    options.add_tilt_arguments(p)
    p.add_argument("--target", type=float, default=None, help="target mass, grams (recorded)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON line")
    p.add_argument("--store", default=common.DEFAULT_STORE,
                   help=f"record the trial in this trial store (default {common.DEFAULT_STORE})")
    p.add_argument("--no-store", dest="store", action="store_const", const=None,
                   help="do not record the trial")
    common.add_timeouts(p)
    common.add_real_argument(p)
    options.add_client_session_arguments(p)
    p.set_defaults(func=run_trial_cmd)
