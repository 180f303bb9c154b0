"""What every strategy returns: :class:`PlanResult`, and the relative gap.

The shared interface of the planners (``plan_<name>(instance, *, objective, time_limit_s,
...) -> PlanResult``): the flights, the allocation of the chosen objective (always from
:func:`pipeline.planning.objectives.allocate`), eq. (10)'s value, a bound when one is
known and why not when it is not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning.instance import Allocation, Plan


@dataclass
class PlanResult:
    """What a planner returns.

    ``objective``: eq. (10), min μ̄ over the servable pairs of (plan, allocation), Mbit/s
    per vehicle, whatever the chosen objective; ``upper_bound``: a proven bound on eq.
    (10)'s optimum (MILP dual bound, LP relaxation, Lagrangian bound), None or not finite
    when none is known (then ``bound_reason`` says why, and the metrics leave
    ``upper_bound``/``gap`` out); ``gap`` = 1 − objective/upper_bound (0 when both are
    0); ``status``: solver status string; ``proven_optimal``: the gap is closed;
    ``levels``: the leximin levels reached (dicts ``level``, ``value``, ``bound`` (None
    when the planner has no bound for that level), ``pairs``: pairs fixed at it);
    ``objective_name`` / ``objective_value``: the chosen objective and its own scalar
    (eq. 10's value for ``paper`` and ``leximin``, Σ μ̄^(1−α)/(1−α) for ``alpha-fair``);
    ``report``: LP sizes, method, repair counts, timings.
    """

    plan: Plan
    allocation: Allocation
    objective: float
    upper_bound: float | None
    gap: float
    solve_seconds: float
    status: str
    proven_optimal: bool = False
    total_throughput_mbps: float = float("nan")
    report: dict[str, Any] = field(default_factory=dict)
    levels: list[dict[str, Any]] = field(default_factory=list)
    bound_reason: str = ""
    objective_name: str = "paper"
    objective_value: float = float("nan")

    @property
    def has_bound(self) -> bool:
        """A finite upper bound is known."""
        return self.upper_bound is not None and bool(np.isfinite(self.upper_bound))


def relative_gap(objective: float, upper_bound: float | None) -> float:
    """1 − objective/upper_bound (0 when the bound is ≤ 0 and the objective matches; NaN
    when the bound is unknown)."""
    if upper_bound is None or not np.isfinite(upper_bound):
        return float("nan")
    if upper_bound <= 1e-12:
        return 0.0
    return float(max(0.0, 1.0 - objective / upper_bound))
