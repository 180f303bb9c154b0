"""How many LPs the planner solves side by side: the ``workers`` setting (issue 19).

The planner's solves are serial (IPX, dual simplex, HiGHS one thread), and HiGHS releases
the GIL in ``run``, so a second LP in a thread uses a core the first leaves idle
(:class:`~pipeline.planning.local_search.PlanScorer`, :mod:`pipeline.planning.background_search`).
``workers`` is ``"auto"`` or an int: ``planning.workers`` of a scenario, ``uavcover plan
--workers``, ``plan_optimized(workers=)``.  ``"auto"`` is the environment's
:data:`WORKERS_ENV` when set (a process sharing its cores with siblings, as the sweep's
local Dask workers: :func:`flows.sweep_flow.dask_task_runner` sets it), else
min(:data:`MAX_WORKERS`, usable cores).  What a user may write is checked by
:func:`pipeline.config.valid_workers` (the configuration does not import the planner: the
stage cache keys follow imports).
"""

from __future__ import annotations

import os

from pipeline.errors import ConfigError

#: at most this many scorer LPs at once (``workers="auto"``): the goal's machine has 2
#: cores and the scorer's LPs (IPX, dual simplex) are serial, so a second one in a thread
#: (HiGHS releases the GIL in ``run``) uses the core the first leaves idle.  Measured on
#: waves:0's stage-1 master (HiGHS 1.16, IPX, one thread each): one solve 9.6 s alone,
#: two at once 10.2 s wall
MAX_WORKERS = 2
#: the environment variable that sets ``workers="auto"`` for a whole process (an int ≥ 1)
WORKERS_ENV = "UAVCOVER_PLAN_WORKERS"


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def resolve_workers(workers: int | str | None) -> int:
    """Parallel scorer LPs for ``workers``: ``"auto"``/None = the environment's
    :data:`WORKERS_ENV` when set (a process that shares its cores with siblings: the
    sweep's Dask workers, :func:`flows.sweep_flow.dask_task_runner`), else
    min(:data:`MAX_WORKERS`, usable cores); an int given (≥ 1) as it is."""
    if workers is None or workers == "auto":
        env = os.environ.get(WORKERS_ENV, "").strip()
        if env:
            if not env.isdigit() or int(env) < 1:
                raise ConfigError(f"environment variable {WORKERS_ENV}={env!r}: expected an int >= 1 "
                                  "(parallel scorer LPs of the optimized planner)", field=WORKERS_ENV)
            return int(env)
        return max(1, min(MAX_WORKERS, usable_cores()))
    if isinstance(workers, str) or int(workers) < 1:
        raise ValueError(f"workers={workers!r}; expected 'auto' or an int >= 1")
    return int(workers)


__all__ = ["MAX_WORKERS", "WORKERS_ENV", "resolve_workers", "usable_cores"]
