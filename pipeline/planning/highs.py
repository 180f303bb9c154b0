"""A thin highspy wrapper: load a scipy-sparse LP/MILP, set options, solve, report.

``solve(...)`` takes the model as plain arrays (a scipy sparse constraint matrix, row and
column bounds, costs, optional integrality) and returns a :class:`HighsResult` naming the
status, the algorithm HiGHS actually ran (from its iteration counters), the primal and
dual values, the MILP dual bound and gap, and the wall time.  No model objects leak out.

Reference: Huangfu & Hall, "Parallelizing the dual revised simplex method",
Math. Prog. Comp. 10 (2018); HiGHS documentation (options ``solver``, ``time_limit``,
``mip_rel_gap``, ``run_crossover``).
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import highspy
import numpy as np
import scipy.sparse as sp

from pipeline.errors import SolverError

_banner_shown = False


def new_highs(verbose: bool = False) -> highspy.Highs:
    """A ``highspy.Highs`` object, without the licence banner HiGHS prints (with C printf,
    before any option can be set) at the first construction in a process, unless ``verbose``."""
    global _banner_shown
    if _banner_shown or verbose:
        _banner_shown = True
        return highspy.Highs()
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        h = highspy.Highs()
        try:  # flush C's stdout buffer while it still points at /dev/null
            ctypes.CDLL(None).fflush(None)
        except (OSError, AttributeError):
            pass
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    _banner_shown = True
    return h

#: Values accepted for ``solver`` (HiGHS option of the same name; ``"ipm"`` is IPX, see
#: :func:`set_solver`).
SOLVERS = ("choose", "simplex", "ipm", "pdlp")

_INF = highspy.kHighsInf


def set_solver(h: highspy.Highs, name: str) -> None:
    """Set HiGHS' ``solver`` option to ``name``; our ``"ipm"`` is HiGHS' IPX.

    From HiGHS 1.12 the value ``"ipm"`` means HiPO whenever the optional
    ``highspy-extras`` package is installed (and IPX otherwise), and every interior-point
    figure of ``docs/benchmarks.md`` is IPX's.  Measured with highspy 1.16 + extras 1.16
    on masters dumped from the planner (docs/benchmarks.md "HiPO against IPX"): the
    default city's stage-1 master HiPO 27.6 s on one thread (32.5 s on two) against IPX
    10.4 s; ``waves:0``'s 50.7 s (35.3 s) against 29.4 s.  So ``"ipm"`` asks for
    ``"ipx"`` by name; a HiGHS older than the name (1.7-1.11) rejects it and gets
    ``"ipm"``, which is IPX there.  Raises :class:`SolverError` for a value HiGHS rejects."""
    if name == "ipm" and h.setOptionValue("solver", "ipx") == highspy.HighsStatus.kOk:
        return
    if h.setOptionValue("solver", name) != highspy.HighsStatus.kOk:
        raise SolverError(f"HiGHS rejects solver={name!r}", field="solver")


@dataclass
class HighsResult:
    """What one HiGHS run returned.

    ``status`` is HiGHS' model status string (``"Optimal"``, ``"Time limit reached"``...);
    ``x`` the column values (None when no primal solution exists), ``row_dual`` the row
    duals (None when unavailable), ``objective`` the primal objective (nan without a
    solution), ``dual_bound`` the best proven bound (the objective for a solved LP, the
    MILP dual bound for a MILP), ``gap`` HiGHS' relative MILP gap (0 for an optimal LP),
    ``algorithm`` which algorithm ran (``"simplex"``, ``"ipm"``, ``"ipm+crossover"``,
    ``"pdlp"``, ``"mip"``), ``solve_seconds`` wall time of ``run()``.
    """

    status: str
    x: np.ndarray | None
    row_dual: np.ndarray | None
    col_dual: np.ndarray | None
    objective: float
    dual_bound: float
    gap: float
    algorithm: str
    solve_seconds: float
    n_rows: int
    n_cols: int
    nnz: int
    iterations: dict = field(default_factory=dict)

    @property
    def optimal(self) -> bool:
        return self.status == "Optimal"

    @property
    def has_solution(self) -> bool:
        return self.x is not None


def _algorithm(info, is_mip: bool) -> tuple[str, dict]:
    it = {
        "simplex": int(info.simplex_iteration_count),
        "ipm": int(info.ipm_iteration_count),
        "crossover": int(info.crossover_iteration_count),
        "pdlp": int(info.pdlp_iteration_count),
        "mip_nodes": int(info.mip_node_count),
    }
    if is_mip:
        return "mip", it
    if it["pdlp"] > 0:
        return "pdlp", it
    if it["ipm"] > 0:
        return ("ipm+crossover" if it["crossover"] > 0 else "ipm"), it
    return "simplex", it


def solve(
    c: np.ndarray,
    A: sp.spmatrix,
    row_lo: np.ndarray,
    row_hi: np.ndarray,
    col_lo: np.ndarray,
    col_hi: np.ndarray,
    *,
    integrality: np.ndarray | None = None,
    maximize: bool = True,
    solver: str = "choose",
    time_limit_s: float | None = None,
    mip_gap: float | None = None,
    run_crossover: bool | None = None,
    presolve: bool = True,
    threads: int | None = None,
    primal_tol: float | None = None,
    dual_tol: float | None = None,
    ipm_tol: float | None = None,
    pdlp_gap_tol: float | None = None,
    verbose: bool = False,
) -> HighsResult:
    """Solve ``max/min c·x  s.t.  row_lo <= A x <= row_hi,  col_lo <= x <= col_hi``.

    ``integrality`` (bool or 0/1 array per column) makes the marked columns integer
    (a MILP).  ``±inf`` bounds are passed to HiGHS as its infinity.  Raises
    :class:`SolverError` for an unknown ``solver`` or inconsistent sizes.
    """
    if solver not in SOLVERS:
        raise SolverError(f"unknown solver {solver!r}; expected one of {SOLVERS}", field="solver")
    lp = highs_lp(c, A, row_lo, row_hi, col_lo, col_hi, integrality=integrality, maximize=maximize)
    is_mip = integrality is not None and bool(np.any(integrality))
    h = new_highs(verbose)
    _set_options(
        h, verbose=verbose, solver=None if is_mip else solver, time_limit_s=time_limit_s, mip_gap=mip_gap,
        run_crossover=run_crossover, presolve=presolve, threads=threads, primal_tol=primal_tol,
        dual_tol=dual_tol, ipm_tol=ipm_tol, pdlp_gap_tol=pdlp_gap_tol,
    )
    h.passModel(lp)
    return run(h, is_mip=is_mip, size=(int(lp.num_row_), int(lp.num_col_), len(lp.a_matrix_.value_)))


def highs_lp(
    c: np.ndarray,
    A: sp.spmatrix,
    row_lo: np.ndarray,
    row_hi: np.ndarray,
    col_lo: np.ndarray,
    col_hi: np.ndarray,
    *,
    integrality: np.ndarray | None = None,
    maximize: bool = True,
) -> highspy.HighsLp:
    """The ``highspy.HighsLp`` of the arrays (column-wise matrix, ±inf as HiGHS' infinity);
    raises :class:`SolverError` on inconsistent sizes."""
    A = sp.csc_matrix(A)
    m, n = A.shape
    for name, arr, size in (
        ("c", c, n),
        ("col_lo", col_lo, n),
        ("col_hi", col_hi, n),
        ("row_lo", row_lo, m),
        ("row_hi", row_hi, m),
    ):
        if np.shape(arr) != (size,):
            raise SolverError(f"{name} has shape {np.shape(arr)}, expected ({size},)", field=name)
    A.sort_indices()

    def bound(x: np.ndarray) -> np.ndarray:
        return np.nan_to_num(np.asarray(x, dtype=np.float64), neginf=-_INF, posinf=_INF)

    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = m
    lp.col_cost_ = np.asarray(c, dtype=np.float64)
    lp.col_lower_ = bound(col_lo)
    lp.col_upper_ = bound(col_hi)
    lp.row_lower_ = bound(row_lo)
    lp.row_upper_ = bound(row_hi)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr.astype(np.int32)
    lp.a_matrix_.index_ = A.indices.astype(np.int32)
    lp.a_matrix_.value_ = A.data.astype(np.float64)
    lp.a_matrix_.num_col_ = n
    lp.a_matrix_.num_row_ = m
    lp.sense_ = highspy.ObjSense.kMaximize if maximize else highspy.ObjSense.kMinimize
    if integrality is not None and bool(np.any(integrality)):
        lp.integrality_ = [
            highspy.HighsVarType.kInteger if v else highspy.HighsVarType.kContinuous
            for v in np.asarray(integrality, dtype=bool)
        ]
    return lp


#: ``solve``'s keyword → (HiGHS option name, value conversion)
_OPTIONS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "solver": ("solver", str),
    "time_limit_s": ("time_limit", float),
    "mip_gap": ("mip_rel_gap", float),
    "run_crossover": ("run_crossover", lambda v: "on" if v else "off"),
    "threads": ("threads", int),
    "primal_tol": ("primal_feasibility_tolerance", float),
    "dual_tol": ("dual_feasibility_tolerance", float),
    "ipm_tol": ("ipm_optimality_tolerance", float),
    "pdlp_gap_tol": ("pdlp_optimality_tolerance", float),
}


def _set_options(h: highspy.Highs, *, verbose: bool, presolve: bool, **options: object) -> None:
    """Set the HiGHS options given (None: HiGHS' default)."""
    h.setOptionValue("output_flag", bool(verbose))
    for key, value in options.items():
        if key == "solver" and value is not None:
            set_solver(h, str(value))
        elif value is not None:
            name, conv = _OPTIONS[key]
            h.setOptionValue(name, conv(value))
    if not presolve:
        h.setOptionValue("presolve", "off")


def set_time_limit(h: highspy.Highs, seconds: float | None) -> None:
    """Limit the NEXT ``run()`` of ``h`` to ``seconds`` (None: no limit).

    HiGHS 1.x compares its ``time_limit`` option with the run time accumulated over all
    ``run()`` calls of the object (HiGHS issues #1331, #1477; measured with highspy 1.16:
    a second ``run()`` with the same 0.6 s limit stops after 0.01 s), so a re-solved
    master must be given the clock so far plus its own limit."""
    limit = _INF if seconds is None else float(h.getRunTime()) + max(float(seconds), 0.0)
    h.setOptionValue("time_limit", float(limit))


def _option(h: highspy.Highs, name: str) -> Any:
    """An option's value (highspy 1.16 returns ``(status, value)``, older ones the value)."""
    v = h.getOptionValue(name)
    return v[1] if isinstance(v, tuple) else v


def run(h: highspy.Highs, *, is_mip: bool, size: tuple[int, int, int] = (0, 0, 0)) -> HighsResult:
    """Run a loaded ``highspy.Highs`` and read its status, solution, duals and bound
    (``size``: rows, columns, nonzeros, reported as they are)."""
    m, n, nnz = size
    t0 = time.perf_counter()
    h.run()
    status = h.modelStatusToString(h.getModelStatus())
    if status == "Not Set" and _option(h, "threads") != 0:
        # HiGHS' thread scheduler is global and sized by the process's first run: an
        # object asking another ``threads`` afterwards solves nothing ("Not Set",
        # instantly; measured with highspy 1.x: a default run, then threads=1).  Run it
        # on the scheduler there is (the default 0) rather than lose the solve.
        h.setOptionValue("threads", 0)
        h.run()
        status = h.modelStatusToString(h.getModelStatus())
    seconds = time.perf_counter() - t0
    info = h.getInfo()
    sol = h.getSolution()
    algorithm, iters = _algorithm(info, is_mip)
    has_primal = bool(sol.value_valid) and int(info.primal_solution_status) >= 1
    x = np.asarray(sol.col_value, dtype=np.float64) if has_primal else None
    row_dual = col_dual = None
    if not is_mip and bool(sol.dual_valid):
        row_dual = np.asarray(sol.row_dual, dtype=np.float64)
        col_dual = np.asarray(sol.col_dual, dtype=np.float64)
    objective = float(info.objective_function_value) if has_primal else float("nan")
    if is_mip:
        dual_bound = float(info.mip_dual_bound)
        gap = float(info.mip_gap)
    else:
        dual_bound = objective if status == "Optimal" else float("nan")
        gap = 0.0 if status == "Optimal" else float("nan")
    return HighsResult(
        status=status, x=x, row_dual=row_dual, col_dual=col_dual, objective=objective,
        dual_bound=dual_bound, gap=gap, algorithm=algorithm, solve_seconds=seconds,
        n_rows=m, n_cols=n, nnz=nnz, iterations=iters,
    )
