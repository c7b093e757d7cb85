"""The initial random library of a campaign: random pours, those that poured nothing or
everything dropped (as the paper dropped pours of 0 or all 450 g)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from baxter_pour.campaign.runner import TrialRunner, format_params, recorded_trial
from baxter_pour.errors import CampaignError
from baxter_pour.progress import note, progress
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome
from trajectories.tilt import TILT_PARAM_BOUNDS

log = logging.getLogger(__name__)

__all__ = ["Library", "LibraryConfig", "ensure_library"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LibraryConfig:
    """The initial random library.

    ``pours``: random pours to draw (the paper: 40); ``keep``: if set, draw until this
    many are kept instead (at most ``max_pours``). A pour is dropped when it poured
    nothing (``measured_g < nothing_g``) or everything (``measured_g > everything_g``), as
    the paper dropped pours of 0 or all 450 g. ``seed``: the draws' random stream.
    """

    name: str = "library"
    pours: int = 40
    keep: int | None = None
    max_pours: int = 400
    nothing_g: float = 5.0
    everything_g: float = 440.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.pours < 1 or self.max_pours < 1:
            raise CampaignError(f"library pours ({self.pours}) and max_pours "
                                f"({self.max_pours}) must be >= 1")
        if self.keep is not None and self.keep < 1:
            raise CampaignError(f"library keep must be >= 1, got {self.keep}")
        if not 0 <= self.nothing_g < self.everything_g:
            raise CampaignError(f"need 0 <= nothing_g ({self.nothing_g}) < everything_g "
                                f"({self.everything_g})")

    def draws(self) -> FloatArray:
        rng = np.random.default_rng(self.seed)
        lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
        n = self.max_pours if self.keep is not None else self.pours
        return np.asarray(lo + rng.random((n, len(lo))) * (hi - lo), dtype=float)

    def kept(self, grams: float) -> bool:
        return self.nothing_g <= grams <= self.everything_g


@dataclass
class Library:
    """The kept pours (``X`` parameters, ``y`` grams) and how many were drawn, dropped
    and failed."""

    X: FloatArray
    y: FloatArray
    drawn: int
    dropped: int
    failed: int


def ensure_library(store: TrialStore, runner: TrialRunner, config: LibraryConfig, *,
                   campaign: str, say: Callable[[str], None] = note) -> Library:
    """The library of ``campaign`` in the store, drawing (or resuming) the missing pours.

    ``say``: where the summary line goes (default: the progress display)."""
    draws = config.draws()
    done: dict[int, TrialOutcome | None] = {}
    X: list[FloatArray] = []
    y: list[float] = []
    dropped = failed = 0

    def account(i: int, grams: float | None) -> None:
        nonlocal dropped, failed
        if grams is None:
            failed += 1
        elif config.kept(grams):
            X.append(draws[i])
            y.append(grams)
        else:
            dropped += 1

    for row in store.trials(campaign=campaign, role="library"):
        if row["status"] in ("measured", "failed"):
            i = int(str(row["search"]).removeprefix("draw-"))
            if i not in done:
                done[i] = None
                account(i, row["measured_g"] if row["status"] == "measured" else None)
    if done:
        log.info("library %s of campaign %s: resuming after %d pour(s) in the store",
                 config.name, campaign, len(done))

    def finished() -> bool:
        if config.keep is not None:
            return len(X) >= config.keep or len(done) >= len(draws)
        return len(done) >= len(draws)

    if not finished():
        total = config.keep if config.keep is not None else len(draws)
        unit = "kept" if config.keep is not None else "pours"
        with progress(total=total, initial=len(X) if config.keep else len(done),
                      desc=f"library {config.name}", unit=unit, leave=False) as bar:
            for i in range(len(draws)):
                if finished():
                    break
                if i in done:
                    continue
                out = recorded_trial(store, runner, draws[i].tolist(), role="library",
                                     campaign=campaign, search=f"draw-{i}", target_g=None,
                                     tol_g=None)
                done[i] = out
                before = len(X)
                account(i, out.measured_g if out.ok else None)
                if config.keep is None or len(X) > before:
                    bar.update(1)
                state = ("kept" if len(X) > before else
                         f"failed: {out.reason}" if not out.ok else "dropped")
                if not out.ok:
                    log.warning("library pour %d failed (not retried; the next draw "
                                "follows): %s", i + 1, out.reason)
                note(f"library pour {i + 1:3d}: {format_params(draws[i].tolist())} -> "
                     + (f"{out.measured_g:6.1f} g" if out.ok and out.measured_g is not None
                        else "   --  ") + f"  {state}")
    lib = Library(np.array(X).reshape(-1, draws.shape[1]), np.array(y), len(done), dropped,
                  failed)
    summary = (f"library {config.name!r}: {len(lib.y)} pours kept of {lib.drawn} drawn "
               f"({lib.dropped} dropped as nothing/everything, {lib.failed} failed)")
    log.info("%s", summary)
    say(summary)
    if len(lib.y) < 2:
        raise CampaignError(
            f"the library has only {len(lib.y)} usable pours of {lib.drawn}: draw more "
            f"(--library-pours or --library-keep)"
        )
    return lib
