"""The bound polished by first-order steps on U(α, w) (issue 19).

``optimized``'s certified bound is the smallest Lagrangian bound U(α, w) it evaluated
(:func:`~pipeline.planning.lagrangian.lagrangian_bound`: valid for the whole problem at
any α ≥ 0 and any w in the simplex of the servable pairs).  On sparse instances stage 1
stops long before its column generation converges (masters of 10-170 s), and the bound
it leaves (stage 1's masters' duals, then the best α for their w,
:func:`~pipeline.planning.coverage_dual.alpha_for_weights`) is far above the LP.

One evaluation of U is a longest path over the flight network plus m_w (0.09 s on
``waves:1``), so a first-order method takes hundreds of steps in one master's time.
:func:`polish_steps` runs :func:`~pipeline.planning.lagrangian.minimize_dual` (deflected
projected subgradient steps in α and w jointly, Polyak's step towards a known lower
bound) from the best (α, w) of the run; ``optimized`` calls it after stage 1, and
:class:`BoundPolish` runs it in a thread while the main thread solves the final
allocation: a sequence of single-threaded HiGHS solves (which release the GIL), so on the
goal's 2-core machine the second core is idle there and the polish costs the plan
nothing.  Every U evaluated is a valid bound, so the polished bound is valid however early
the steps stop.

The settings, measured offline on ``waves:1`` from stage 1's 5th master's duals (U 0.810,
restricted LP 0.2015; 240 s of steps each): plain steps (deflection 1, stall 10) 0.293-0.300;
deflection 0.3 / stall 10 0.273; deflection 0.3 / stall 30 0.262; deflection 0.2 / stall 20 /
step scale 4 **0.258** (after ~1,000 evaluations; then the step scale has halved to
nothing).  In 600 s runs: docs/benchmarks.md "The bound polished".
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.planning.instance import Instance
from pipeline.planning.lagrangian import DualResult, minimize_dual
from pipeline.planning.network import FlightNetwork

#: :func:`~pipeline.planning.lagrangian.minimize_dual`'s settings for the polish (module docstring)
POLISH_DEFLECTION = 0.2
POLISH_STALL_STEPS = 20
POLISH_STEP_SCALE = 4.0


@dataclass
class DualPoint:
    """Multipliers (α (K, Z), w (A, K)) and the bound U(α, w) they certify."""

    bound: float
    alpha: np.ndarray
    w: np.ndarray


def better_point(a: DualPoint | None, b: DualPoint | None) -> DualPoint | None:
    """The point with the smaller finite bound (None when neither has one)."""
    pts = [p for p in (a, b) if p is not None and np.isfinite(p.bound)]
    return min(pts, key=lambda p: p.bound) if pts else None


def polish_steps(instance: Instance, net: FlightNetwork, start: DualPoint, *, target: float, time_limit_s: float,
                 stop: Any = None) -> DualResult:
    """:func:`~pipeline.planning.lagrangian.minimize_dual` from ``start`` with the polish's
    settings (:data:`POLISH_DEFLECTION`, :data:`POLISH_STALL_STEPS`,
    :data:`POLISH_STEP_SCALE`) for at most ``time_limit_s`` (or until ``stop.is_set()``,
    or the step scale has halved to nothing).  Its bound is ≤ ``start.bound``: the first
    evaluation is at ``start`` (inf if stopped before it)."""
    return minimize_dual(
        instance, net, start.w, alpha0=start.alpha, target=max(float(target), 0.0), iterations=10**9,
        time_limit_s=max(0.0, float(time_limit_s)), deflection=POLISH_DEFLECTION, stall_steps=POLISH_STALL_STEPS,
        step_scale=POLISH_STEP_SCALE, stop=stop)


def polish_trace(res: DualResult, points: int = 4) -> list[float]:
    """The smallest U after 1/``points``, 2/``points``, ... of the steps (a report's view
    of how far the polish still moved at its end)."""
    if not res.history:
        return []
    h = np.minimum.accumulate(np.asarray(res.history, dtype=float))
    return [float(h[max(0, int(np.ceil(len(h) * (i + 1) / points)) - 1)]) for i in range(points)]


class BoundPolish:
    """:func:`~pipeline.planning.lagrangian.minimize_dual` from ``start`` in a thread
    until ``deadline`` (``time.perf_counter()`` seconds) or :meth:`finish`.
    ``target``: a lower bound on the optimum (Polyak's step aims at it)."""

    def __init__(self, instance: Instance, net: FlightNetwork, start: DualPoint, *, target: float,
                 deadline: float) -> None:
        self.start_bound = float(start.bound)
        self.result: DualResult | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._args = (instance, net, start, float(target), float(deadline))
        self._thread = threading.Thread(target=self._run, name="uavcover-bound-polish", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        instance, net, start, target, deadline = self._args
        try:
            self.result = polish_steps(instance, net, start, target=target,
                                       time_limit_s=deadline - time.perf_counter(), stop=self._stop)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread by finish()
            self._error = exc

    def cancel(self) -> None:
        """Ask the thread to stop (after the evaluation in flight) without waiting."""
        self._stop.set()

    def finish(self) -> DualResult | None:
        """Stop the thread and return its result (None if it evaluated nothing)."""
        self.cancel()
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self.result


__all__ = ["POLISH_DEFLECTION", "POLISH_STALL_STEPS", "POLISH_STEP_SCALE", "BoundPolish", "DualPoint",
           "better_point", "polish_steps", "polish_trace"]
