"""The flow LP's two μ̄ formulations (eq. 9) against the contract's μ̄ in plain loops.

``build_model(window="direct")`` lists the |W| μ terms of each window row;
``window="cumsum"`` writes the same row as (S(a,k) − S(a,k−H)) / n(a,k) with running sums
S.  Both must give the contract's μ̄ (tests/reference.py): the LP's optimum t equals the
min over the servable pairs of the reference μ̄ of the LP's own shares, and the two
formulations reach the same t.  Windows longer than 4 steps with vehicle-free steps
inside them are where a running-sum window can be off by one step.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import reference as ref
from instances import small

from pipeline.planning import highs
from pipeline.planning.flow_model import build_model
from pipeline.planning.instance import Instance


def _solve(inst: Instance, window: str) -> tuple[float, list[tuple[int, int, int, float]]]:
    """Optimum t of the relaxed flow LP and its shares as (step, zone, area, share) rows."""
    m = build_model(inst, window=window)
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
    s = m.block(r.x, "s")
    rows = [(int(k), int(z), int(a), float(v)) for k, z, a, v in zip(m.s_k, m.s_z, m.s_a, s) if v > 1e-12]
    return float(r.objective), rows


def _reference_objective(inst: Instance, rows) -> float:
    T, N = inst.T_mbps.tolist(), inst.N.tolist()
    thr = ref.area_throughput(T, rows, inst.n_areas, inst.steps)
    mb = ref.mubar(thr, N, inst.window_steps)
    srv = ref.servable(T, N, inst.links.tolist(), inst.is_recharge.tolist(), inst.battery_steps, inst.window_steps)
    return ref.paper_objective(mb, srv)


def test_window_of_exactly_h_steps_by_hand():
    """One area under one site, one UAV, K = 6, H = 5, N = [1, 0, 0, 0, 0, 10], T = 10.

    The UAV can cover the site at steps 0 and 5 (battery 4, recharging between), so the
    area gets the whole zone: μ(0) = 10 / 1 = 10, μ(5) = 10 / 10 = 1.  The window of step
    5 is steps 1..5 (H = 5 steps), whose only step with vehicles is 5: μ̄(5) = 1, and
    μ̄(0) = 10, so eq. (10) gives t = 1.  A running sum that kept step 0 in the window of
    step H would read μ̄(5) = (10 + 1) / 1 = 11 and t = 10."""
    inst = Instance(
        T_mbps=np.array([[10.0]]),
        N=np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 10.0]]),
        is_recharge=np.array([True]),
        links=np.zeros((0, 2), dtype=np.int32),
        drones=1,
        battery_steps=4,
        window_steps=5,
    )
    for window in ("direct", "cumsum"):
        t, rows = _solve(inst, window)
        assert t == pytest.approx(1.0, rel=1e-9), window
        assert _reference_objective(inst, rows) == pytest.approx(1.0, rel=1e-9), window


@pytest.mark.parametrize("seed", range(8))
def test_direct_and_cumsum_windows_give_the_contract_mubar(seed):
    """Random instances, H = 5 or 6 > 4, a third of the N(a,k) set to 0 (steps without
    vehicles inside the windows): both LPs reach the same t, and t is the reference μ̄
    objective of the shares each returns."""
    rng = np.random.default_rng(100 + seed)
    H = 5 + seed % 2
    base = small(seed, steps=12, window_steps=H, battery_steps=6)
    N = base.N * (rng.random(base.N.shape) > 1 / 3)
    N[:, H] = np.maximum(N[:, H], 1.0)  # vehicles at step H in every area: the edge of a window
    N[:, 0] = np.maximum(N[:, 0], 1.0)
    inst = dataclasses.replace(base, N=N)
    t_direct, rows_direct = _solve(inst, "direct")
    t_cumsum, rows_cumsum = _solve(inst, "cumsum")
    assert t_direct > 0
    assert t_cumsum == pytest.approx(t_direct, rel=1e-7)
    assert _reference_objective(inst, rows_direct) == pytest.approx(t_direct, rel=1e-6)
    assert _reference_objective(inst, rows_cumsum) == pytest.approx(t_cumsum, rel=1e-6)
