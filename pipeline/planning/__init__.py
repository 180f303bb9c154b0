"""Stage 7: plan every UAV's action at every step (the paper's Section III model).

Modules: ``instance`` (the contract tables as arrays, servable pairs), ``exact`` (the
MILP, eqs. 1-10), ``relaxed`` (LP relaxation + feasible integral plan), ``lagrangian``
(the dual bound U(α, w), prefix/window LP bounds and the fast planner), ``allocation``
(the spectrum LP on fixed flights), ``baseline`` (least-recently-visited), ``metrics``.
"""
