"""The local search on the second core while stage 1 solves its masters (issue 19).

Stage 1 of ``optimized`` (:mod:`pipeline.planning.optimized`) spends its time in interior-
point solves of the path master, which are serial (IPX) and release the GIL; the goal's
machine has 2 cores.  On sparse instances (waves of traffic, a sparse radio) the integer
plan comes from the covering repair and the local search (the LP dive and the restricted
MILP are skipped: ``_sparse_cover``), and the local search gets only what stage 1 leaves.
:class:`BackgroundSearch` runs that search in a thread *during* stage 1:

* after each master solve the main thread offers the master's λ and paths
  (:meth:`BackgroundSearch.offer`; only the latest offer is kept);
* the thread rounds them (``rounding``: ``optimized`` passes the paper's rounding), and
  only where the rounding leaves servable pairs unserved (the sparse instances: elsewhere
  the LP dive and the support swaps make the plan, and the thread solves no LP) repairs
  the flights' cover (:func:`~pipeline.planning.local_search.repair_cover`), scores them
  (one allocation LP) and keeps them when they beat the best plan it holds,
  then re-plans one UAV at a time from that best plan
  (:func:`~pipeline.planning.local_search.local_search`) until a newer offer arrives, the
  deadline passes or :meth:`BackgroundSearch.finish` is called;
* :meth:`BackgroundSearch.finish` stops the thread (after the LP in flight) and returns
  the best plan and its score: one more candidate of the integer phase, which compares it
  with the final LP's roundings as it compares every candidate.

Only flights of the flight network are ever produced (every move keeps eqs. 1-5), so the
candidate is feasible whatever the thread's timing; the thread has its own
:class:`~pipeline.planning.local_search.PlanScorer` (one LP at a time).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning.local_search import PlanScorer, Score, better, local_search, repair_cover

#: the thread waits this long for an offer before it looks at its stop flag again
POLL_S = 0.5


@dataclass
class BackgroundReport:
    offers: int = 0  # roundings offered
    taken: int = 0  # of them, scored in the thread (a newer offer replaces one not yet taken)
    kept: int = 0  # of them, better than the best plan held then
    moves_tried: int = 0
    moves_kept: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, int]:
        return {"offers": self.offers, "taken": self.taken, "kept": self.kept, "moves_tried": self.moves_tried,
                "moves_kept": self.moves_kept}


class BackgroundSearch:
    """Covering repair + local search in a thread on the roundings offered (module
    docstring), until ``deadline`` (``time.perf_counter()`` seconds) or :meth:`finish`.
    ``rounding(payload)`` → flights (int (D, K)) or None, called in the thread on each
    offer's payload."""

    def __init__(self, scorer: PlanScorer, deadline: float, rounding: Callable[[Any], np.ndarray | None]) -> None:
        self.scorer, self.deadline, self.rounding = scorer, float(deadline), rounding
        self.report = BackgroundReport()
        self.best: tuple[np.ndarray, Score, str] | None = None
        self._offer: tuple[Any, str] | None = None
        self._lock = threading.Lock()
        self._new = threading.Event()  # an offer is waiting
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="uavcover-background-search", daemon=True)
        self._error: BaseException | None = None
        self._exhausted = False  # the best plan is a local optimum of the search: wait for an offer
        self._thread.start()

    # the main thread -------------------------------------------------------------------
    def offer(self, payload: Any, how: str) -> None:
        """Hand the thread a new ``rounding`` payload (the caller must not change it
        afterwards); an offer it has not taken yet is replaced."""
        with self._lock:
            self._offer = (payload, how)
            self.report.offers += 1
        self._new.set()

    def cancel(self) -> None:
        """Ask the thread to stop (after the LP in flight) without waiting for it."""
        self._stop.set()
        self._new.set()

    def finish(self) -> tuple[np.ndarray, Score, str] | None:
        """Stop the thread (it ends after the LP in flight) and return the best
        (flights, score, how) it found, None if it scored nothing."""
        self.cancel()
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self.best

    # the thread ------------------------------------------------------------------------
    def _left(self) -> float:
        return self.deadline - time.perf_counter()

    def _interrupted(self) -> bool:
        return self._stop.is_set() or self._new.is_set() or self._left() <= 0

    def _take(self) -> tuple[Any, str] | None:
        with self._lock:
            got, self._offer = self._offer, None
            self._new.clear()
        return got

    def _run(self) -> None:
        try:
            while not self._stop.is_set() and self._left() > 0:
                got = self._take()
                if got is not None:
                    self._consider(*got)
                if self.best is None or self._exhausted or self._interrupted():
                    self._new.wait(POLL_S)
                    continue
                self._search()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread by finish()
            self._error = exc

    def _consider(self, payload: Any, how: str) -> None:
        """Round the offer; unless it serves every pair while nothing is held, repair its
        cover, score it and keep it if it beats the best."""
        rep = self.report
        rep.taken += 1
        arcs = self.rounding(payload)
        if arcs is None:
            return
        zeros = self.scorer.zeros(arcs)
        if self.best is None and zeros == 0:  # not a sparse instance (so far): no LP
            rep.history.append({"stage": "background-offer", "how": how, "zeros": 0, "skipped": "serves every pair"})
            return
        fixed, info = repair_cover(self.scorer.inst, self.scorer.net, arcs,
                                   deadline=time.perf_counter() + max(1.0, 0.1 * self._left()))
        if info["moves"]:
            how = f"{how} + cover repair ({info['zeros_before']} -> {info['zeros_after']} unserved pairs)"
        best = None if self.best is None else self.best[1]
        sc = self.scorer.score(fixed, time_limit_s=max(1.0, self._left()), beat=best)
        keep = np.isfinite(sc.t) and (best is None or better(sc, best))
        rep.history.append({"stage": "background-offer", "how": how, "zeros": sc.zeros, "t": sc.t, "kept": keep,
                            "seconds": sc.seconds})
        if keep:
            rep.kept += 1
            self.best, self._exhausted = (fixed, sc, how), False

    def _search(self) -> None:
        """The local search from the best plan until the next offer, the stop or the deadline."""
        assert self.best is not None
        arcs, sc, how = self.best
        # without the guarded passes: their moves nearly all need an LP, which would take
        # the machine from stage 1's masters (waves:1, session 20: guarded moves here
        # slowed the 6th master past its deadline); the final search runs them
        out, srep = local_search(self.scorer, arcs, deadline=self.deadline, start=sc, stop=self._interrupted,
                                 guard=False)
        self.report.moves_tried += srep.tried
        self.report.moves_kept += srep.accepted
        self.report.history.extend(srep.history)
        if srep.accepted and better(srep.best, sc):
            tag = "" if " + background local search" in how else " + background local search"
            self.best = (out, srep.best, how + tag)
        if not self._interrupted():  # it ended on its own: no one-UAV move improves the plan
            self._exhausted = True


__all__ = ["BackgroundReport", "BackgroundSearch"]
