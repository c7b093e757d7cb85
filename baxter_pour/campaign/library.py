"""The cell's library: random pours, those that poured nothing or emptied the bottle dropped
(as the paper dropped pours of 0 or all 450 g). Emptied is judged by the liquid left in the
bottle (``bottle_left_g``, weighed by the arm), not by the cup: some liquid always spills,
so an emptied bottle's cup reads short of the fill; a cell that cannot weigh falls back to
the cup's grams.

The library belongs to the cell, not to a campaign or a method: its draws are one
deterministic sequence per seed (:meth:`LibraryConfig.draws`, each a prefix of a longer
one), and every library pour is stored with the cell's library digest
(:func:`~baxter_pour.store.cell_digests`: its geometry, and a real cell's bottle and
liquid). :func:`ensure_library` takes the first draws of that sequence that this cell
already poured, whichever campaign poured them, and pours only the missing ones; library
pours of another cell (another digest) are not used, and it says so.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from baxter_pour.campaign.dispatch import run_tasks, runner_concurrency
from baxter_pour.campaign.runner import TrialRunner, format_params, recorded_trial
from baxter_pour.campaign.seeds import library_noise_seed
from baxter_pour.errors import CampaignError, ExitCode
from baxter_pour.inputs import at_least
from baxter_pour.progress import note, progress
from baxter_pour.store import TrialRow, TrialStore, cell_digests
from baxter_pour.trial import TrialOutcome
from learner import min_samples
from trajectories.tilt import TILT_PARAM_BOUNDS

log = logging.getLogger(__name__)

__all__ = ["LEARNER_MIN_POURS", "Library", "LibraryConfig", "LibraryTooSmall",
           "check_library_size", "ensure_library"]

FloatArray = NDArray[np.float64]

#: The fewest library pours the learners start from (n + 2 for the five tilt parameters).
LEARNER_MIN_POURS = min_samples(TILT_PARAM_BOUNDS.shape[0])
_WHY_MIN = (f"the learners need at least {LEARNER_MIN_POURS} pours to start from, n + 2 for "
            f"n = {TILT_PARAM_BOUNDS.shape[0]} tilt parameters")


class LibraryTooSmall(CampaignError):
    """The library's pours were poured, but too few were kept for the learners (exit 1:
    the campaign ran and failed; the arguments were valid)."""

    exit_code = ExitCode.FAILED


def check_library_size(pours: int, keep: int | None) -> None:
    """Refuse a library too small for the learners, before anything pours
    (``--library-pours``, ``--library-keep``)."""
    if keep is None:
        at_least("--library-pours", pours, LEARNER_MIN_POURS, why=_WHY_MIN)
    else:
        at_least("--library-keep", keep, LEARNER_MIN_POURS, why=_WHY_MIN)


@dataclass(frozen=True)
class LibraryConfig:
    """The initial random library.

    ``pours``: random pours to draw (the paper: 40); ``keep``: if set, draw until this
    many are kept instead (at most ``max_pours``). A pour is dropped when it poured
    nothing (``measured_g < nothing_g``) or emptied the bottle: less than ``emptied_g``
    left in it (``bottle_left_g``, weighed by the arm: 20 g is about 4 % of the default
    450 g fill, above the film and the neck's dregs a drained bottle keeps) — or, when the
    cell cannot weigh the bottle, the cup's ``measured_g > everything_g`` — as the paper
    dropped pours of 0 or all 450 g. ``seed``: the draws' random stream.
    """

    pours: int = 40
    keep: int | None = None
    max_pours: int = 400
    nothing_g: float = 5.0
    everything_g: float = 440.0
    emptied_g: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_library_size(self.pours, self.keep)
        if self.keep is not None and self.keep > self.max_pours:
            raise CampaignError(f"--library-keep {self.keep}: more than the {self.max_pours} "
                                "draws allowed (a larger --library-pours raises the limit)")
        if not 0 <= self.nothing_g < self.everything_g:
            raise CampaignError(f"need 0 <= nothing_g ({self.nothing_g}) < everything_g "
                                f"({self.everything_g})")
        if not 0 <= self.emptied_g < self.everything_g:
            raise CampaignError(f"need 0 <= emptied_g ({self.emptied_g}) < everything_g "
                                f"({self.everything_g})")

    def draws(self) -> FloatArray:
        rng = np.random.default_rng(self.seed)
        lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
        n = self.max_pours if self.keep is not None else self.pours
        return np.asarray(lo + rng.random((n, len(lo))) * (hi - lo), dtype=float)

    def kept(self, grams: float, bottle_left_g: float | None = None) -> bool:
        """Whether a pour of ``grams`` in the cup, ``bottle_left_g`` left in the bottle
        (None: not weighed, the cup decides), stays in the library."""
        return self.drop_reason(grams, bottle_left_g) is None

    def drop_reason(self, grams: float, bottle_left_g: float | None = None) -> str | None:
        """Why a pour is dropped (None: kept), see the class doc."""
        if grams < self.nothing_g:
            return f"poured nothing ({grams:.1f} g < nothing_g = {self.nothing_g} g)"
        if bottle_left_g is not None:
            if bottle_left_g < self.emptied_g:
                return (f"emptied the bottle ({bottle_left_g:.1f} g left < emptied_g = "
                        f"{self.emptied_g} g)")
            return None
        if grams > self.everything_g:
            return (f"poured everything ({grams:.1f} g > everything_g = {self.everything_g} "
                    "g; the bottle was not weighed, the cup decides)")
        return None


@dataclass
class Library:
    """The kept pours (``X`` parameters, ``y`` grams, ``trial_ids`` their rows), how many
    were drawn, dropped and failed, and how many of them this call poured (``poured``;
    the rest were in the store)."""

    X: FloatArray
    y: FloatArray
    drawn: int
    dropped: int
    failed: int
    trial_ids: list[str] = field(default_factory=list)
    poured: int = 0
    digest: str | None = None


def _stored_draws(store: TrialStore, digest: str | None,
                  draws: FloatArray) -> dict[int, TrialRow]:
    """The cell's finished library rows that are draws of this sequence, by draw index
    (a row whose parameters are not the draw's is another seed's; a lost pour, whose
    outcome is unknown, is no row of its draw: it is poured again)."""
    found: dict[int, TrialRow] = {}
    if digest is None:
        return found
    for row in store.trials(role="library", library_digest=digest):
        if row.lost:
            log.info("library %s: %s was lost (%s: %s); it is poured again", digest[:12],
                     row["search"], row["failure_kind"], row["reason"])
            continue
        if row["status"] not in ("measured", "failed"):
            continue
        try:
            i = int(str(row["search"]).removeprefix("draw-"))
        except ValueError:
            continue
        if 0 <= i < len(draws) and i not in found and np.allclose(row.params, draws[i],
                                                                 rtol=0, atol=1e-12):
            found[i] = row
    return found


def _poured_row(store: TrialStore, campaign: str, i: int, draw: FloatArray) -> TrialRow | None:
    """The row of draw ``i`` (parameters ``draw``) this campaign just poured: its latest
    row of that draw (several seeds' libraries share the search key ``draw-<i>``, and
    may pour at the same time)."""
    rows = [row for row in store.trials(role="library", campaign=campaign,
                                        search=f"draw-{i}")
            if np.allclose(row.params, draw, rtol=0, atol=1e-12)]
    return rows[-1] if rows else None


def _kept(config: LibraryConfig, row: TrialRow) -> bool:
    """Whether a finished library row stays in the library."""
    if row["status"] != "measured" or row["measured_g"] is None:
        return False
    return config.kept(float(row["measured_g"]), row.values.get("bottle_left_g"))


def _next_wave(config: LibraryConfig, draws: FloatArray, stored: dict[int, TrialRow],
               done: dict[int, TrialRow | None], start: int, kept: int,
               concurrency: int) -> tuple[list[int], int]:
    """The next draws to account in order from ``start`` (``kept`` kept so far), and
    where the one after starts: the stored ones, and the missing ones to pour, at most
    ``concurrency`` of them with ``keep``, all the remaining ones without.

    With ``keep`` a missing draw joins the wave only if the sequential run would surely
    pour it: even if every earlier draw of the wave were kept, fewer than ``keep`` would
    be kept before it. So no draw is poured that the sequential run would not pour."""
    wave: list[int] = []
    pours = 0
    could_keep = kept  # the most that can be kept before draw i
    i = start
    while i < len(draws):
        if i in done:
            i += 1
            continue
        if config.keep is not None and could_keep >= config.keep:
            break
        if i in stored:
            could_keep += _kept(config, stored[i])
        else:
            if config.keep is not None and pours >= concurrency:
                break
            pours += 1
            could_keep += 1
        wave.append(i)
        i += 1
    return wave, i


def _say_other_libraries(store: TrialStore, digest: str | None,
                         say: Callable[[str], None]) -> None:
    others = {d: n for d, n in store.library_digests().items() if d != digest}
    if not others:
        return
    parts = [f"{n} of " + ("an unknown cell (a store from before digests)" if d is None
                           else f"cell {d[:12]}") for d, n in others.items()]
    msg = (f"library pours not used: {', '.join(parts)} (another geometry, bottle or "
           f"liquid than this cell's {digest[:12] if digest else 'unknown'})")
    log.warning("%s", msg)
    say(msg)


def ensure_library(store: TrialStore, runner: TrialRunner, config: LibraryConfig, *,
                   campaign: str, say: Callable[[str], None] = note) -> Library:
    """The cell's library in the store, drawing (or resuming) the missing pours; the new
    pours are recorded under ``campaign``.

    ``say``: where the summary lines go (default: the progress display)."""
    draws = config.draws()
    _, digest = cell_digests(runner.describe())
    if digest is None:
        log.warning("cell %s describes no geometry: its library cannot be matched to "
                    "earlier pours", runner.cell)
    stored = _stored_draws(store, digest, draws)
    _say_other_libraries(store, digest, say)
    done: dict[int, TrialRow | None] = {}
    X: list[FloatArray] = []
    y: list[float] = []
    ids: list[str] = []
    dropped = failed = poured = 0

    def account(i: int, row: TrialRow | None) -> None:
        nonlocal dropped, failed
        done[i] = row
        grams = row["measured_g"] if row is not None and row["status"] == "measured" else None
        if grams is None:
            failed += 1
            return
        left = row.values.get("bottle_left_g") if row is not None else None
        why = config.drop_reason(grams, left)
        if why is None:
            X.append(draws[i])
            y.append(float(grams))
            ids.append(str(row["trial_id"]) if row is not None else "")
        else:
            dropped += 1
            log.info("library draw %d dropped: %s", i, why)

    def finished() -> bool:
        if config.keep is not None:
            return len(X) >= config.keep or len(done) >= len(draws)
        return len(done) >= len(draws)

    # The first draws the store holds, in order; from the first missing one on, pour.
    for i in range(len(draws)):
        if finished() or i not in stored:
            break
        account(i, stored[i])
    if done:
        log.info("library of cell %s: %d pour(s) already in the store", runner.cell,
                 len(done))

    if not finished():
        total = config.keep if config.keep is not None else len(draws)
        unit = "kept" if config.keep is not None else "pours"

        def pour(i: int) -> tuple[int, TrialOutcome, TrialRow | None]:
            out = recorded_trial(store, runner, draws[i].tolist(), role="library",
                                 campaign=campaign, search=f"draw-{i}", target_g=None,
                                 tol_g=None, noise_seed=library_noise_seed(config.seed, i))
            return i, out, _poured_row(store, campaign, i, draws[i])

        with progress(total=total, initial=len(X) if config.keep else len(done),
                      desc="library pours", unit=unit, leave=False) as bar:

            def told(i: int, out: TrialOutcome, row: TrialRow | None) -> None:
                """A pour's progress line, as it comes back."""
                kept = row is not None and _kept(config, row)
                state = "kept" if kept else f"failed: {out.reason}" if not out.ok else "dropped"
                if not out.ok:
                    log.warning("library pour %d failed (not retried; the next draw "
                                "follows): %s", i + 1, out.reason)
                note(f"library pour {i + 1:3d}: {format_params(draws[i].tolist())} -> "
                     + (f"{out.measured_g:6.1f} g" if out.ok and out.measured_g is not None
                        else "   --  ") + f"  {state}")
                if config.keep is None or kept:
                    bar.update(1)

            cursor = 0
            while not finished():
                wave, cursor = _next_wave(config, draws, stored, done, cursor, len(X),
                                          runner_concurrency(runner))
                pours = [i for i in wave if i not in stored]
                outcomes = run_tasks(runner, [functools.partial(pour, i) for i in pours],
                                     on_done=lambda _, r: told(*r),
                                     what="library-draw")
                poured += len(pours)
                got = {i: row for i, _, row in outcomes}
                # In draw order, as the sequential run: the wave poured no draw past the
                # one that completes the library (see _next_wave).
                for i in wave:
                    if finished():
                        break
                    account(i, stored[i] if i in stored else got[i])
                if not wave:
                    break
    lib = Library(np.array(X).reshape(-1, draws.shape[1]), np.array(y), len(done), dropped,
                  failed, ids, poured, digest)
    summary = (f"library of cell {runner.cell}: {len(lib.y)} pours kept of {lib.drawn} drawn "
               f"({lib.dropped} dropped as nothing/emptied, {lib.failed} failed); "
               + (f"{poured} poured now, {lib.drawn - poured} from the store" if poured
                  else "all from the store, none poured now"))
    log.info("%s", summary)
    say(summary)
    if len(lib.y) < LEARNER_MIN_POURS:
        raise LibraryTooSmall(
            f"the library has only {len(lib.y)} usable pours of {lib.drawn}, the learners "
            f"need {LEARNER_MIN_POURS}: draw more (--library-pours or --library-keep)"
        )
    return lib
