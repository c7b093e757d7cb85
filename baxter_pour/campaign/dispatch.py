"""Independent work of a campaign, run concurrently where the runner can pour several at
once: library draws, the searches of Fig. 2, the chains of Fig. 3, several seeds'
libraries, the variants of a ``--sweep``.

:func:`run_tasks` is the one place that decides. A runner pours concurrently when its
``concurrency`` (live cells) is above 1, or when it is a pool of cells (it has ``lease``
and is not a single :class:`~baxter_pour.campaign.runner.LinkRunner`: a pool's cells may
join later, so even one live cell now gets the tasks in threads, each blocked in the
pool's lease until a cell is free). Otherwise the tasks run one after the other in the
calling thread, exactly as before there were pools.

Work *within* a task stays sequential (a search's pours each depend on the last); tasks
are independent by construction (each reads only its own rows of the store), so their
results do not depend on the order they finish in, and :func:`run_tasks` returns them in
the tasks' order.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from baxter_pour.campaign.runner import LinkRunner

log = logging.getLogger(__name__)

__all__ = ["MAX_TASK_THREADS", "TasksInterrupted", "run_tasks", "runner_concurrency",
           "runs_concurrently", "stop_point", "task_threads"]

T = TypeVar("T")

#: The most threads one :func:`run_tasks` call starts. A pool's tasks mostly wait for a
#: free cell inside its lease, so more threads than cells keep every cell busy while
#: other tasks compute their next proposal; the bound keeps a large campaign (Fig. 2:
#: 12 targets x 3 tolerances x methods x seeds) from starting hundreds.
MAX_TASK_THREADS = 64

#: How often the calling thread wakes while waiting for tasks (so that Ctrl-C is seen).
_POLL_S = 0.5


class TasksInterrupted(Exception):
    """Raised by :func:`stop_point` in a task whose :func:`run_tasks` was interrupted
    (Ctrl-C in the calling thread): the task stops before its next pour (what it poured
    is in the store; a rerun resumes from there)."""


#: The interrupt events of the run_tasks calls whose worker this thread is (nested calls:
#: the outer ones' too).
_context = threading.local()


def stop_point() -> None:
    """Where a task may stop when its :func:`run_tasks` is interrupted: before each pour
    (:class:`TasksInterrupted`); nothing in the calling thread or when not interrupted."""
    for event in getattr(_context, "interrupts", ()):
        if event.is_set():
            raise TasksInterrupted("interrupted: the campaign is stopping; what was poured "
                                   "is in the store")


def runner_concurrency(runner: Any) -> int:
    """How many pours ``runner`` can have in flight now (its ``concurrency``, at least 1;
    1 for a runner that does not say)."""
    try:
        return max(1, int(getattr(runner, "concurrency", 1)))
    except (TypeError, ValueError):
        return 1


def _is_pool(runner: Any) -> bool:
    """A pool of cells: it leases cells and is not one cell's :class:`LinkRunner`."""
    return callable(getattr(runner, "lease", None)) and not isinstance(runner, LinkRunner)


def runs_concurrently(runner: Any) -> bool:
    """Whether independent tasks on ``runner`` run in threads (see the module doc)."""
    return runner_concurrency(runner) > 1 or _is_pool(runner)


def task_threads(runner: Any, tasks: int, *, limit: int = MAX_TASK_THREADS) -> int:
    """The threads :func:`run_tasks` uses for ``tasks`` tasks on ``runner`` (1: none, the
    calling thread): up to ``limit`` for a pool, up to its concurrency for another
    runner that can pour several at once."""
    if tasks <= 1 or not runs_concurrently(runner):
        return 1
    return max(1, min(tasks, limit if _is_pool(runner) else runner_concurrency(runner),
                      limit))


class _Missing:
    pass


_MISSING = _Missing()


def run_tasks(runner: Any, tasks: Sequence[Callable[[], T]], *,
              on_done: Callable[[int, T], None] | None = None, what: str = "task",
              limit: int = MAX_TASK_THREADS) -> list[T]:
    """Run ``tasks`` (independent callables) and return their results in the tasks' order.

    Concurrently in threads named ``<what>-<k>`` when ``runner`` can pour several at once
    (:func:`runs_concurrently`; at most :func:`task_threads` of them), else one after the
    other in the calling thread (and thus stopped by Ctrl-C at once). ``on_done(index,
    result)`` is called in the calling thread as each task finishes (in the order they
    finish): the place for progress bars and notes, which then never race.

    On an error no new task is started, the running ones finish, and the first error
    (the first to happen) is raised; each other error is logged. On Ctrl-C (any
    exception in the calling thread) no new task starts and the running ones stop at
    their next :func:`stop_point` (before a pour: the pours in flight finish and are
    recorded). Every thread is joined before this returns or raises."""
    tasks = list(tasks)
    threads = task_threads(runner, len(tasks), limit=limit)
    if threads <= 1:
        out: list[T] = []
        for i, task in enumerate(tasks):
            result = task()
            out.append(result)
            if on_done is not None:
                on_done(i, result)
        return out
    log.info("%d %s(s) on %d threads (runner %s, %d pour(s) at once now)", len(tasks),
             what, threads, getattr(runner, "cell", "?"), runner_concurrency(runner))
    return _run_threads(tasks, threads, on_done, what)


def _run_threads(tasks: list[Callable[[], T]], n_threads: int,
                 on_done: Callable[[int, T], None] | None, what: str) -> list[T]:
    results: list[T | _Missing] = [_MISSING] * len(tasks)
    finished: queue.SimpleQueue[tuple[int, BaseException | None] | None] = queue.SimpleQueue()
    lock = threading.Lock()
    stop = threading.Event()
    interrupted = threading.Event()
    interrupts = (*getattr(_context, "interrupts", ()), interrupted)
    next_task = 0

    def worker() -> None:
        nonlocal next_task
        _context.interrupts = interrupts
        try:
            while True:
                with lock:
                    if stop.is_set() or next_task >= len(tasks):
                        return
                    i = next_task
                    next_task += 1
                try:
                    results[i] = tasks[i]()
                except BaseException as exc:  # re-raised in the calling thread
                    stop.set()
                    finished.put((i, exc))
                else:
                    finished.put((i, None))
        finally:
            finished.put(None)

    # Daemons: a second Ctrl-C while the running pours finish exits at once (their rows
    # stay started, and are recovered as interrupted when the store is next opened).
    workers = [threading.Thread(target=worker, name=f"{what}-{k}", daemon=True)
               for k in range(n_threads)]
    errors: list[tuple[int, BaseException]] = []
    try:
        for t in workers:
            t.start()
        running = len(workers)
        while running:
            try:
                item = finished.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            if item is None:
                running -= 1
                continue
            i, exc = item
            if exc is not None:
                errors.append((i, exc))
                continue
            if on_done is not None and not errors:
                try:
                    on_done(i, results[i])  # type: ignore[arg-type]
                except Exception as done_exc:
                    stop.set()
                    errors.append((i, done_exc))
    except BaseException:
        stop.set()
        interrupted.set()
        busy = sum(t.is_alive() for t in workers)
        log.warning("%s(s) interrupted: no new one starts; the %d running stop before "
                    "their next pour", what, busy)
        raise
    finally:
        for t in workers:
            if t.ident is not None:  # started
                t.join()
    if errors:
        (first_i, first), others = errors[0], errors[1:]
        for i, exc in others:
            log.error("%s %d of %d also failed (the first error, of %s %d, is raised): "
                      "%s: %s", what, i + 1, len(tasks), what, first_i + 1,
                      type(exc).__name__, exc)
        raise first
    return [r for r in results if not isinstance(r, _Missing)]
