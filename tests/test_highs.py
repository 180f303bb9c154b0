"""pipeline.planning.highs: the wrapper every LP and MILP goes through."""

from __future__ import annotations

import subprocess
import sys

import pytest

SCRIPT = """
import numpy as np, scipy.sparse as sp
from pipeline.planning import highs
A = sp.csr_matrix(np.array([[1.0, 1.0]]))
for th in {order!r}:
    r = highs.solve(np.array([1.0, 2.0]), A, np.array([-np.inf]), np.array([1.0]), np.zeros(2), np.ones(2),
                    threads=th)
    print(th, r.status, r.objective)
"""


@pytest.mark.parametrize("order", [[None, 1, 2], [2, 1, None]])
def test_a_threads_option_after_another_still_solves(order):
    """HiGHS sizes its global thread scheduler at the process's first run; a later object
    asking for another ``threads`` used to come back "Not Set" with no solution (the
    scorer's LPs then scored -inf in a one-thread benchmark after a default-threaded
    run).  Each process here mixes thread counts: every LP must still be solved, with
    max x1 + 2 x2, x1 + x2 <= 1, 0 <= x <= 1 -> 2.  A fresh process per order: the
    scheduler is per process."""
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(order=order)], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split("\n")
    banner = ("Running HiGHS", "Includes", "Copyright")
    rows = [line.split() for line in out if line.strip() and not line.startswith(banner)]
    assert [r[0] for r in rows] == [str(t) for t in order]
    assert all(r[1] == "Optimal" and float(r[2]) == pytest.approx(2.0) for r in rows), rows


def test_ipm_is_ipx_by_name():
    """Our ``"ipm"`` asks HiGHS for IPX by name: from HiGHS 1.12 the value ``"ipm"`` picks
    HiPO when ``highspy-extras`` is installed, 1.7-2.7x slower on the planner's masters
    (docs/benchmarks.md "HiPO against IPX").  The option HiGHS keeps must be ``"ipx"``
    on a HiGHS that knows the name, the LP must be solved by an interior point, and a
    value HiGHS rejects must raise, not leave HiGHS on its previous solver."""
    import highspy
    import numpy as np
    import scipy.sparse as sp

    from pipeline.errors import SolverError
    from pipeline.planning import highs

    h = highs.new_highs()
    knows_ipx = h.setOptionValue("solver", "ipx") == highspy.HighsStatus.kOk
    h.setOptionValue("solver", "simplex")
    highs.set_solver(h, "ipm")
    assert highs._option(h, "solver") == ("ipx" if knows_ipx else "ipm")
    highs.set_solver(h, "simplex")
    assert highs._option(h, "solver") == "simplex"
    with pytest.raises(SolverError, match="bogus"):
        highs.set_solver(h, "bogus")
    A = sp.csr_matrix(np.array([[1.0, 1.0], [1.0, -1.0]]))
    r = highs.solve(np.array([1.0, 2.0]), A, np.array([-np.inf, -1.0]), np.array([1.5, 1.0]), np.zeros(2),
                    np.ones(2), solver="ipm", run_crossover=False, presolve=False)
    assert r.optimal and r.algorithm == "ipm" and r.objective == pytest.approx(2.5, abs=1e-6)
