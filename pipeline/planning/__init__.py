"""Stage 7: plan every UAV's action at every step (the paper's Section III model).

The planner sees only an instance (the four tables and D, B, H), never the geography.
Modules: ``instance`` (the contract tables as arrays, servable pairs, the one μ̄ of
eq. 9), ``start`` (where each UAV starts), ``network`` (the flight network: eqs. 1-5 as
a fleet flow), ``flow_model`` (the whole LP/MILP, row blocks named by the paper's
equations), ``exact`` (the MILP), ``relaxed`` (LP relaxation + integral plan),
``lagrangian`` (the dual bound U(α, w), prefix/window LP bounds and the fast planner),
``allocation`` (the spectrum LP on fixed flights), ``baseline`` (least-recently-visited),
``metrics``, ``run`` (strategies → contract tables), ``highs`` (the solver wrapper).
"""
