"""Learning campaigns: the initial random library, searches for targets, the paper's
Fig. 2 and Fig. 3 protocols. Every pour goes through the trial service over Zenoh and is
recorded in the :class:`~baxter_pour.store.TrialStore` before it is requested.

- :mod:`.runner`: where pours run (:class:`TrialRunner`, :class:`LinkRunner`, the
  embedded simulated cell) and :func:`recorded_trial`;
- :mod:`.pool`: many cells as one runner (:class:`CellPool`: the live, idle cells that
  match a pattern, one leased per pour; a pour whose cell died poured again elsewhere);
- :mod:`.dispatch`: independent work run at once on a pool (:func:`run_tasks`);
- :mod:`.library`: the initial random library (:class:`LibraryConfig`,
  :func:`ensure_library`);
- :mod:`.search`: one target's search (:func:`run_search`) under a counting rule
  (:data:`RULES`: ``library``, the paper's, or ``new-pour``), the methods (:data:`METHODS`:
  the local learner and every GP baseline of ``bench learner``);
- :mod:`.seeds`: each pour's noise seed, from where it stands in the protocol, never
  from the method (the same libraries and noise for every method);
- :mod:`.protocols`: the paper's Fig. 2 and Fig. 3 protocols over one or several seeds,
  and their summaries (mean pours with a 95 % interval, first-pour hit rate, one-shot
  limit, ratio to the best GP baseline);
- :mod:`.reports`: tables, plots and the written report.

The library belongs to the cell (its geometry digest, and a real cell's bottle and
liquid: :func:`~baxter_pour.store.cell_digests`), not to a campaign or a method: any
method, in any campaign, learns from the library pours the store holds for that cell.

Resuming: a library draw is identified in the store by the cell's library digest, its
draw index and its parameters; a search pour by its campaign, role and search key. On
restart the measured (and failed) rows are replayed in order and the campaign goes on
from there; a row left ``started`` by a killed process is
``interrupted``, is not a measurement, and the deterministic learner proposes that pour
again. So nothing is lost and nothing is counted twice.

Counting pours of a search: the measured pours of that search (under the ``library`` rule
0 when the library already holds a hit, as in the paper; under ``new-pour`` at least 1).
A failed trial (e.g. a scale fault) is retried once with the same parameters (and a
noise seed of its own); a second failure ends the search as failed with the reason.
"""

from __future__ import annotations

import logging

from baxter_pour.campaign.dispatch import run_tasks
from baxter_pour.campaign.library import (
    LEARNER_MIN_POURS,
    Library,
    LibraryConfig,
    LibraryTooSmall,
    check_library_size,
    ensure_library,
)
from baxter_pour.campaign.pool import CellPool, DispatchRecord
from baxter_pour.campaign.protocols import (
    CONFIDENCE,
    fig2_targets,
    fig3_bins,
    mean_interval,
    parse_tols,
    rules_told,
    run_fig2,
    run_fig3,
    summary_table,
)
from baxter_pour.campaign.reports import (
    SUMMARY_COLUMNS,
    best_gpr_lines,
    format_table,
    plot_fig2,
    plot_fig3,
    write_report,
)
from baxter_pour.campaign.runner import (
    LinkRunner,
    TrialRunner,
    check_cell_matches_library,
    embedded_sim_cell,
    recorded_trial,
    wait_for_cell,
)
from baxter_pour.campaign.search import (
    ASSUMED_SPREAD_G,
    DEFAULT_METHODS,
    METHODS,
    RULES,
    STEP_ERROR,
    SearchOutcome,
    counted_under,
    make_learner,
    parse_methods,
    run_search,
    warn_if_unreachable,
)
from baxter_pour.campaign.seeds import (
    NOISE_SEED_OPTION,
    library_noise_seed,
    parse_seeds,
    search_noise_seed,
)
from baxter_pour.errors import CampaignError

log = logging.getLogger(__name__)

__all__ = [
    "ASSUMED_SPREAD_G",
    "CONFIDENCE",
    "DEFAULT_METHODS",
    "LEARNER_MIN_POURS",
    "METHODS",
    "NOISE_SEED_OPTION",
    "RULES",
    "STEP_ERROR",
    "SUMMARY_COLUMNS",
    "CampaignError",
    "CellPool",
    "DispatchRecord",
    "Library",
    "LibraryConfig",
    "LibraryTooSmall",
    "LinkRunner",
    "SearchOutcome",
    "TrialRunner",
    "best_gpr_lines",
    "check_cell_matches_library",
    "check_library_size",
    "counted_under",
    "embedded_sim_cell",
    "ensure_library",
    "fig2_targets",
    "fig3_bins",
    "format_table",
    "library_noise_seed",
    "make_learner",
    "mean_interval",
    "parse_methods",
    "parse_seeds",
    "parse_tols",
    "plot_fig2",
    "plot_fig3",
    "recorded_trial",
    "rules_told",
    "run_fig2",
    "run_fig3",
    "run_search",
    "run_tasks",
    "search_noise_seed",
    "summary_table",
    "wait_for_cell",
    "warn_if_unreachable",
    "write_report",
]
