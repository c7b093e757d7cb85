"""``baxter-pour bench report``: the documented figures, generated from the committed runs.

Renders one Markdown table per benchmark record (``docs/benchmarks/*.json``, written by
``baxter-pour bench X --out docs/benchmarks``) into ``docs/benchmarks.md`` between the
markers ``<!-- BEGIN bench X -->`` and ``<!-- END bench X -->``, each headed by the run's
command, git revision, time and machine; and the README's command-line table (between
``<!-- BEGIN cli -->`` and ``<!-- END cli -->``) from the ``baxter-pour`` parser itself,
and its exit-code table (``exit-codes`` markers) from ``baxter_pour.cli``.
``--check`` writes nothing and fails when a committed table differs from what the
records and the parser make (``tests/test_bench_report.py`` and ``tests/test_docs.py``
run the same comparison), so no figure stands without the run that made it.

    python -m baxter_pour.bench.report          # same as: baxter-pour bench report
"""

from __future__ import annotations

import argparse
import logging
import re
import statistics
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from baxter_pour.bench import record

__all__ = [
    "BENCHMARKS_MD",
    "README_MD",
    "RENDERERS",
    "ReportError",
    "cli_commands",
    "cli_table",
    "exit_code_table",
    "fill",
    "render",
    "render_docs",
    "render_readme",
]

log = logging.getLogger(__name__)

BENCHMARKS_MD = Path("docs/benchmarks.md")
README_MD = Path("README.md")


class ReportError(ValueError):
    """A document lacks a marker pair, or a record has no table to render it."""


# -- provenance --------------------------------------------------------------------------

def _gib(n: int | None) -> str:
    return "?" if n is None else f"{n / 2**30:.1f} GiB"


def provenance(doc: dict[str, Any], source: str) -> str:
    """One line: where the figures come from (record, command, revision, time, machine)."""
    git, m = doc["git"], doc["machine"]
    rev = "no git" if git["revision"] is None else (
        f"revision `{git['revision'][:10]}`" + (" (uncommitted changes)" if git["dirty"]
                                                else ""))
    cpu = m.get("cpu_model") or m.get("machine") or "?"
    load = m.get("load_avg_1m")
    return (f"From [`{source}`]({source}): `{doc['command']}`; {rev}; "
            f"{doc['timestamp_utc']}; {m['cpu_count']} × {cpu}, {_gib(m['memory_total_bytes'])}, "
            f"Python {m['python']}, {m['platform']}"
            + ("" if load is None else f", load {load:.2f} at the start") + ".")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


# -- one renderer per bench --------------------------------------------------------------

def _plan(f: dict[str, Any]) -> list[str]:
    rows = []
    for name, label in (("predicted", "as shipped (predicted corners)"),
                        ("replan", "baseline: replan after a violation")):
        p = f["policies"][name]
        rows.append([label] + [f"{_f(p[k + '_ms_median'])} / {_f(p[k + '_ms_p95'])}"
                               for k in ("ik", "timing", "total")]
                    + [_f(p["corner_scale"], ".3f"), str(p["replans"])])
    table = _table(["policy", "IK ms (median / p95)", "timing ms", "total ms",
                    "corner scale", "replans"], rows)
    return [table, (
        f"A {f['plan_duration_s']:.2f} s pour, {f['samples']} samples at {f['rate_hz']:g} Hz, "
        f"{f['repeats']} runs per policy, interleaved. Baseline / shipped: total "
        f"{f['ratio_total']:.2f}×, IK {f['ratio_ik']:.2f}×. A full IK solve at every sample "
        f"takes {f['full_solve_ik_ms_median']:.1f} ms (median of {f['full_solve_repeats']}), "
        f"{f['full_solve_ratio']:.1f}× the planner's IK. Largest error in the pour: spout "
        f"{f['max_spout_error_mm']:.2g} mm, tilt {f['max_tilt_error_deg']:.2g}°.")]


def _sim(f: dict[str, Any]) -> list[str]:
    table = _table(["cell", "real-time factor", "ms per 2 ms step"], [
        ["with liquid", f"{f['rtf']:.1f}×", _f(f["ms_per_step"], ".3f")],
        ["liquid off (baseline)", f"{f['rtf_dry']:.1f}×", _f(f["ms_per_step_dry"], ".3f")],
    ])
    return [table, (
        f"A {f['plan_s']:.2f} s pour planned by `plan_pour` plus settling: {f['sim_s']:.2f} s "
        f"of sim time, {f['steps']:.0f} steps, {f['particle_g']:g} g particles; cup "
        f"{f['cup_g']:.1f} g, spilled {f['spilled_g']:.1f} g. Median of {f['repeats']:.0f} "
        f"pours; wall time with / without liquid {f['ratio']:.2f}.")]


def _link(f: dict[str, Any]) -> list[str]:
    rows = [[f"{r['rate_hz']:g} Hz", f"{r['sent']} / {r['lost']}",
             f"{_f(r['latency_ms_median'], '.3f')} / {_f(r['latency_ms_p99'], '.3f')} / "
             f"{_f(r['latency_ms_max'], '.3f')} ms",
             f"{_f(r['jitter_ms_std'], '.3f')} / {_f(r['jitter_ms_max'], '.3f')} ms"]
            for r in f["runs"]]
    verdicts = "; ".join(f"{k}: {'pass' if ok else 'FAIL'}" for k, ok in f["targets"].items())
    return [_table(["rate", "sent / lost", "one-way latency median / p99 / max",
                    "send-period jitter std / max"], rows), (
        f"Codec: {f['codec_us_median']:.2f} µs median encode+decode of a 7-joint "
        f"`JointCommand` (stdlib json without validation: "
        f"{f['codec_json_baseline_us_median']:.2f} µs, {f['codec_ratio']:.1f}×). "
        f"Targets: {verdicts}.")]


def _trial(f: dict[str, Any]) -> list[str]:
    rows = []
    # A record from before issue 17 has no recording-off run (its service recorded nothing).
    recorded = "service_norec_s" in f
    paths = (("direct", "`PourSim` directly (reset + plan + run)", "cup"),
             ("service", "trial through the Zenoh service, recording on (MCAP)"
              if recorded else "trial through the Zenoh service", "measured"),
             *((("service_norec", "trial through the Zenoh service, recording off",
                 "measured"),) if recorded else ()))
    for key, label, grams in paths:
        xs = f[f"{key}_s"]
        rows.append([label, f"{f[f'{key}_median_s'] * 1e3:.1f}", f"{min(xs) * 1e3:.1f}",
                     f"{max(xs) * 1e3:.1f}",
                     f"{grams} {statistics.median(f['grams'][key]):.1f} g"])
    table = _table(["path", "median ms", "fastest ms", "slowest ms", "grams (median)"], rows)
    if not recorded:
        return [table, (
            f"{f['repeats']} pairs of the pour {tuple(f['tilt'])}, alternating, after an "
            f"uncounted warm-up pair. Service / direct: ratio of the medians "
            f"**{f['ratio']:.3f}** (overhead {100 * (f['ratio'] - 1):+.1f} %), median of the "
            f"per-pair ratios {f['paired_ratio']:.3f}, fastest / fastest "
            f"{f['fastest_ratio']:.3f}.")]
    size = f.get("recording_bytes_median")
    return [table, (
        f"{f['repeats']} rounds of the pour {tuple(f['tilt'])} (direct, recording on, "
        f"recording off), in a rotated order, after an uncounted warm-up round. Recording on "
        f"/ direct: ratio of the medians **{f['ratio']:.3f}** (overhead "
        f"{100 * (f['ratio'] - 1):+.1f} %), median of the per-round ratios "
        f"{f['paired_ratio']:.3f}, fastest / fastest {f['fastest_ratio']:.3f}. Recording off "
        f"/ direct: {f['norec_ratio']:.3f} (per round {f['norec_paired_ratio']:.3f}, fastest "
        f"{f['norec_fastest_ratio']:.3f}). Recording on / off: **{f['on_off_ratio']:.3f}** "
        f"(per round {f['on_off_paired_ratio']:.3f})"
        + (f"; a trial's recording {size / 1e3:.0f} kB (median)" if size else "")
        + (f"; CPU of the process per pour (median, all threads): direct "
           f"{f['direct_cpu_median_s'] * 1e3:.0f} ms, recording on "
           f"{f['service_cpu_median_s'] * 1e3:.0f} ms, off "
           f"{f['service_norec_cpu_median_s'] * 1e3:.0f} ms, on / off "
           f"**{f['on_off_cpu_ratio']:.3f}**" if "on_off_cpu_ratio" in f else "") + ".")]


def _scale(f: dict[str, Any]) -> list[str]:
    decode = _table(["TPDO1 decode (8 bytes)", "µs per frame"], [
        ["bare `struct` unpack (the floor)", _f(f["bare_unpack_us"])],
        ["`canopen` PdoMap (`on_message` + every variable's `raw`)", _f(f["canopen_pdo_us"])],
        ["the driver's per-frame path (poll − python-can recv)", _f(f["driver_frame_us"])],
    ])
    latency = _table(["frame on the bus →", "median µs", "received"], [
        ["raw python-can receive", _f(f["raw_recv_latency_us_median"], ".0f"),
         f"{f['raw_received']} / {f['frames']}"],
        ["`WeightReading` on a Zenoh subscriber (loopback)",
         _f(f["reading_latency_us_median"], ".0f"), f"{f['zenoh_received']} / {f['frames']}"],
    ])
    return [decode, latency, (
        f"canopen / driver {f['canopen_vs_driver']:.1f}×, driver / bare unpack "
        f"{f['driver_vs_bare']:.1f}×; a reading reaches Zenoh in "
        f"{f['latency_ratio']:.1f}× the raw receive latency (p99 "
        f"{_f(f['reading_latency_us_p99'], '.0f')} µs).")]


def _learner_best_gpr(f: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per size, the best GP baseline of a ``bench learner`` record: its ``best_gpr``
    (written since issue 16), or for an older record the ``gpr*`` row of fewest mean
    iterations."""
    if "best_gpr" in f:
        return dict(f["best_gpr"])
    best: dict[str, dict[str, Any]] = {}
    for r in f["results"]:
        b = best.get(str(r["size"]))
        if r["method"].startswith("gpr") and (b is None
                                              or r["mean_iterations"] < b["mean_iterations"]):
            best[str(r["size"])] = {"method": r["method"],
                                    "mean_iterations": r["mean_iterations"]}
    return best


def _learner(f: dict[str, Any]) -> list[str]:
    best = _learner_best_gpr(f)
    rows = []
    for r in sorted(f["results"], key=lambda r: (r["method"], r["size"])):
        size, limit = str(r["size"]), f["one_shot_limit"][str(r["size"])]
        b = best.get(size)
        gp = r["method"].startswith("gpr")
        if "vs_best_gpr" in r or gp:
            vs, vs_limit = r.get("vs_best_gpr"), r.get("vs_one_shot_limit")
        else:  # an older record: the same ratios from its rows
            vs = (r["mean_iterations"] / b["mean_iterations"]
                  if b and b["mean_iterations"] > 0 else None)
            vs_limit = r["mean_iterations"] / limit if limit > 0 else None
        rows.append([r["method"], size, f"{limit:.2f}", f"{r['mean_iterations']:.2f}",
                     str(r["failures"]),
                     f"{b['method']} {b['mean_iterations']:.2f}" if b else "–",
                     _f(vs), _f(vs_limit),
                     f"{r['proposal_ms_median']:.1f} / {r['proposal_ms_p95']:.1f}"])
    blocks = [_table(["method", "size", "one-shot limit", "mean iterations", "failures",
                      "best GP (mean iterations)", "vs best GP", "vs one-shot limit",
                      "ms per proposal (median / p95)"], rows),
              f"{f['function']} {f['dim']}-D, {f['targets']} targets × {f['seeds']} seed(s), "
              f"tolerance {f['tol']:g}, at most {f['max_iter']} evaluations per target."]
    speed = f.get("proposal_cost_ms_median")
    if speed:
        blocks.append(_table(["samples", "local (incremental) ms", "full rebuild ms", "gpr ms"],
                             [[str(s["size"]), _f(s.get("local"), ".1f"),
                               _f(s.get("local-full"), ".1f"), _f(s.get("gpr"), ".0f")]
                              for s in speed]))
    return blocks


def _batch(f: dict[str, Any]) -> list[str]:
    rows = [[r["method"] + (" (liar)" if r["liar"] else ""), str(r["size"]), str(r["k"]),
             f"{f['one_shot_limit'][str(r['size'])]:.2f}", f"{r['mean_rounds']:.2f}",
             _f(r["mean_rounds_vs_k1"]), f"{r['mean_evaluations']:.2f}",
             _f(r["mean_evaluations_vs_k1"]), str(r["failures"]),
             f"{r['first_round_hit_rate']:.2f}", f"{r['mean_wall_s'] * 1e3:.0f}",
             _f(r["mean_wall_s_vs_k1"]), f"{r['proposal_ms_mean']:.1f}"]
            for r in f["results"]]
    return [_table(["method", "size", "k", "one-shot limit", "mean rounds", "vs k = 1",
                    "mean evaluations", "vs k = 1", "failures", "first-round hit rate",
                    "wall ms per target", "vs k = 1", "ms per round's proposal (mean)"],
                   rows),
            f"{f['function']} {f['dim']}-D, {f['targets']} targets × {f['seeds']} seed(s), "
            f"tolerance {f['tol']:g}, at most {f['max_rounds']} rounds per target; k worker "
            f"threads stand in for the cells, each pour taking {f['pour_s']:g} s of wall "
            "time, the proposals included in the wall time."]


def _campaign(f: dict[str, Any]) -> list[str]:
    rows = []
    for r in f["summary"]:
        ci = ("" if r["ci_low"] is None else
              f" [{r['ci_low']:.2f}, {r['ci_high']:.2f}]")
        rows.append([r["rule"], f"{r['tol_g']:g}", r["method"], f"{r['mean_pours']:.2f}{ci}",
                     _f(r["first_pour_hit_rate"]), f"{r['hits']} / {r['targets']}",
                     str(r["max_pours"]), _f(r["one_shot_limit"]), _f(r["vs_best_gpr"])])
    best = "; ".join(f"{r['rule']} rule, {r['tol_g']:g} g: {r['best_gpr']}"
                     + (f" (local {r['vs_best_gpr']:.2f}×)" if r["vs_best_gpr"] is not None
                        else "")
                     for r in f["summary"] if r["method"] == "local" and r.get("best_gpr"))
    kept = [lib["kept"] for lib in f["libraries"]]
    return [_table(["rule", "tol g", "method", "mean pours [95 % t interval]",
                    "first-pour hit rate", "hits / targets", "max pours", "one-shot limit",
                    "vs best GP"], rows), (
        f"{len(f['targets_g'])} targets over {min(f['targets_g']):g}–"
        f"{max(f['targets_g']):g} g × {len(f['seeds'])} seed(s) (each a library and a noise "
        f"stream, the same for every method), libraries of {min(kept)}–{max(kept)} kept "
        f"pours, at most {f['max_pours']} pours per target, run under the "
        f"{f['rule']} rule. Best GP baseline: {best or '–'}.")]


def _ms_pair(q: dict[str, Any]) -> str:
    return f"{_f(q.get('median_ms'), '.1f')} / {_f(q.get('p90_ms'), '.1f')}"


def _campaign_cells(f: dict[str, Any]) -> list[str]:
    rows = [[str(r["cells"]), f"{r['wall_s']:.1f}", str(r["pours"]), _f(r["s_per_pour"]),
             f"{r['speedup']:.2f}", _ms_pair(r["dispatch"]["request_to_start"]),
             _ms_pair(r["dispatch"]["result_to_next_request"]),
             _f(r["router_cpu_ms_per_pour"], ".1f"), _f(r["client_cpu_ms_per_pour"], ".1f"),
             _f(r["cells_cpu_ms_per_pour"], ".0f"), "yes" if r["report_equal"] else "NO"]
            for r in f["runs"]]
    out = [_table(["cells", "wall s", "pours", "s per pour", "speed-up",
                   "request → cell start ms (median / p90)",
                   "result → next request ms (median / p90)", "router CPU ms per pour",
                   "client CPU ms per pour", "cells' CPU ms per pour", "report equal"], rows),
           f"Fig. 2 on {len(f['targets_g'])} targets × {len(f['seeds'])} seed(s), methods "
           f"{', '.join(f['methods'])}, tolerances {', '.join(f'{t:g}' for t in f['tols_g'])} "
           f"g, libraries of {f['library']['pours']} random pours, at most {f['max_pours']} "
           f"pours per target; reports equal to the first run's (all but ids, timing and "
           f"cell names): **{'yes' if f['reports_equal'] else 'no'}**."]
    probe, streams, store = f.get("router_probe"), f.get("streams"), f.get("store_probe")
    notes = []
    if probe:
        one = probe["one_subscriber"]
        notes.append(f"Router probe: {one['received_per_s']:.0f} express messages/s of "
                     f"{probe['payload_bytes']} B forwarded, "
                     f"{_f(one['router_cpu_us_per_message'], '.1f')} µs of router CPU each; "
                     f"with no subscriber {_f(probe['no_subscriber']['router_cpu_s_per_s'], '.3f')}"
                     " CPU-s/s (a client sends nothing no one subscribed to).")
    if streams:
        notes.append(f"Streams to one subscriber of `pour/**`: "
                     f"{sum(streams['idle_per_s'].values()) / streams['idle_cells']:.0f} "
                     f"samples/s per idle cell, {streams['during_trial_total']} during one "
                     f"{streams['trial_s']:.1f} s trial (with the other cells idle).")
    if store:
        notes.append(f"Store: {store['ms_per_trial']:.2f} ms per pour's begin + complete "
                     f"({store['bytes_per_trial'] / 1e3:.1f} kB per row).")
    return out + ([" ".join(notes)] if notes else [])


#: One renderer per bench: the figures → Markdown blocks (tables, notes), in order.
RENDERERS: dict[str, Callable[[dict[str, Any]], list[str]]] = {
    "plan": _plan, "sim": _sim, "link": _link, "trial": _trial, "learner": _learner,
    "batch": _batch, "scale": _scale, "campaign": _campaign,
    "campaign-cells": _campaign_cells,
}


def render(doc: dict[str, Any], source: str) -> str:
    """The Markdown block of one record: its provenance line, then its table(s)."""
    renderer = RENDERERS.get(doc["bench"])
    if renderer is None:
        raise ReportError(f"{source}: no table for bench {doc['bench']!r} "
                          f"(known: {', '.join(RENDERERS)})")
    return "\n\n".join([provenance(doc, source), *renderer(doc["figures"])])


# -- the README's command table ----------------------------------------------------------

def cli_commands(parser: argparse.ArgumentParser | None = None) -> list[tuple[str, str]]:
    """Every command and subcommand of ``baxter-pour`` with its one-line help, in order."""
    if parser is None:
        from baxter_pour.cli import build_parser

        parser = build_parser()
    found: list[tuple[str, str]] = []

    def walk(p: argparse.ArgumentParser, prefix: str) -> None:
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help or "" for a in action._choices_actions}
                for name, sub in action.choices.items():
                    # positional choices (``trials {list,export}``) are subcommands too
                    modes = [",".join(map(str, a.choices)) for a in sub._actions
                             if not a.option_strings and a.choices
                             and not isinstance(a, argparse._SubParsersAction)]
                    label = " ".join([f"{prefix} {name}", *(f"{{{m}}}" for m in modes)])
                    found.append((label, helps.get(name, "")))
                    walk(sub, f"{prefix} {name}")

    walk(parser, parser.prog)
    return found


def cli_table(parser: argparse.ArgumentParser | None = None) -> str:
    cell = lambda text: text.replace("|", "\\|")  # noqa: E731
    return _table(["command", "what it does"],
                  [[f"`{cmd}`", cell(h)] for cmd, h in cli_commands(parser)])


# -- filling the documents ---------------------------------------------------------------

def fill(text: str, name: str, block: str, where: str) -> str:
    """``text`` with the lines between ``<!-- BEGIN name -->`` and ``<!-- END name -->``
    replaced by ``block``."""
    tag = re.escape(name)
    pattern = re.compile(rf"(<!-- BEGIN {tag} -->\n).*?(<!-- END {tag} -->)", flags=re.S)
    if not pattern.search(text):
        raise ReportError(f"{where}: no <!-- BEGIN {name} --> ... <!-- END {name} --> markers")
    return pattern.sub(lambda m: m.group(1) + block + "\n" + m.group(2), text, count=1)


def render_docs(text: str, paths: Sequence[Path], root: Path = record.REPO_ROOT) -> str:
    """``docs/benchmarks.md``'s text with every record's block filled in."""
    for path in sorted(paths):
        doc = record.read(path)
        try:
            rel = path.resolve().relative_to((root / BENCHMARKS_MD).parent.resolve()).as_posix()
        except ValueError:  # a record outside docs/: named as given
            rel = path.as_posix()
        text = fill(text, f"bench {doc['bench']}", render(doc, rel), str(BENCHMARKS_MD))
    return text


def exit_code_table() -> str:
    """The README's exit-code table, from :data:`baxter_pour.cli.EXIT_CODE_MEANINGS`."""
    from baxter_pour.cli import EXIT_CODE_MEANINGS

    return _table(["exit", "meaning"], [[f"{int(code)}", text.replace("|", "\\|")]
                                        for code, text in EXIT_CODE_MEANINGS.items()])


def render_readme(text: str, parser: argparse.ArgumentParser | None = None) -> str:
    """The README with its command table (from the parser) and exit-code table."""
    text = fill(text, "cli", cli_table(parser), str(README_MD))
    return fill(text, "exit-codes", exit_code_table(), str(README_MD))


def committed_records(root: Path = record.REPO_ROOT) -> list[Path]:
    return sorted((root / record.RECORD_DIR).glob("*.json"))


def run(args: argparse.Namespace) -> int:
    root: Path = args.root
    paths = [Path(p) for p in args.records] or committed_records(root)
    targets = {root / BENCHMARKS_MD: lambda t: render_docs(t, paths, root),
               root / README_MD: render_readme}
    stale = []
    for path, make in targets.items():
        old = path.read_text(encoding="utf-8")
        new = make(old)
        if new == old:
            continue
        if args.check:
            log.warning("bench report: %s differs from its records", path)
            stale.append(str(path))
        else:
            path.write_text(new, encoding="utf-8")
            print(f"updated {path}")
    if stale:
        print(f"out of date (run: baxter-pour bench report): {', '.join(stale)}",
              file=sys.stderr)
        return 1
    print(f"{len(paths)} record(s) rendered; tables up to date")
    return 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("records", nargs="*", metavar="RECORD.json",
                   help=f"records to render (default {record.RECORD_DIR}/*.json)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if a committed table is out of date")
    p.add_argument("--root", type=Path, default=record.REPO_ROOT,
                   help="repository root (the checkout this package runs from)")
    p.set_defaults(func=run)


def register(subparsers: Any) -> None:
    _add_arguments(subparsers.add_parser(
        "report", help="render the docs' benchmark tables and the README's command table "
                       "from the JSON records and the parser"))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m baxter_pour.bench.report",
                                     description=(__doc__ or "").split("\n\n")[0])
    _add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
