"""A second traffic engine behind the same interface: UXsim's kinematic-wave model.

UXsim (Seo, "UXsim: an open source macroscopic and mesoscopic traffic simulator in
Python", arXiv:2309.17114, 2023) simulates Newell's simplified car-following model, i.e.
the kinematic-wave (LWR) model with a triangular fundamental diagram, for platoons of
``deltan`` vehicles. Here every link of our :class:`~pipeline.traffic.engine.Network` becomes one
UXsim link (length, free-flow speed, lanes, jam density 1/effective vehicle length per
lane, outflow capacity = our capacity), every node one UXsim node.

Route choice: each platoon is given the route of the vehicles it represents
(``Vehicle.enforce_route``), i.e. the same free-flow shortest-path tree routes the queue
model uses, NOT UXsim's default dynamic user optimum — so both engines differ only in
their traffic-flow model. Platoon origin = tail node of the origin link, destination =
head node of the route's last link.

Platoon rounding (never silent): with ``deltan`` > 1 the V vehicles become
P = round(V / deltan) platoons, shared over origin links by largest remainder (each
origin link's platoons take the departure times of evenly spaced quantiles of its
vehicles). ``report`` gives the vehicles requested, simulated (P x deltan) and the
rounding difference, in total and as the number of origin links that gained/lost
vehicles.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.traffic.demand import Demand, largest_remainder
from pipeline.traffic.engine import ConservationError, Network, ProgressCallback, TrafficResult


def platoons(demand: Demand, deltan: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group vehicles into P = round(V / deltan) platoons of ``deltan``.

    The platoons are shared over the origin links by largest remainder; the platoons of
    a link with n vehicles take the departure (and route) of its vehicles at the quantiles
    (i + 0.5) / p, i = 0..p-1, in departure order.

    Returns
    -------
    (rep, requested, simulated)
        ``rep[j]`` (int64[P]): the vehicle whose route and departure platoon j takes;
        per origin link (in increasing link order, links with vehicles only): the vehicles
        requested and the vehicles simulated (platoons x ``deltan``).
    """
    V = demand.n_vehicles
    origin = np.asarray(demand.origin_link, dtype=np.int64)
    order = np.lexsort((np.arange(V), demand.depart_s, origin))
    links, start, n = np.unique(origin[order], return_index=True, return_counts=True)
    P = int(np.floor(V / deltan + 0.5))
    p_link = largest_remainder(n.astype(np.float64), P)
    # platoon i of a link with n vehicles and p platoons: its vehicle at quantile (i+0.5)/p
    link_of = np.repeat(np.arange(len(links)), p_link)
    first = np.repeat(np.cumsum(p_link) - p_link, p_link)
    i = np.arange(len(link_of)) - first
    q = np.floor((i + 0.5) / np.maximum(p_link[link_of], 1) * n[link_of]).astype(np.int64)
    q = np.minimum(q, n[link_of] - 1)
    rep = order[start[link_of] + q]
    return rep, n, p_link * deltan


def _world(network: Network, *, deltan: int, reaction_time_s: float, tmax_s: float,
           effective_vehicle_length_m: float, seed: int, cpp: bool) -> tuple[Any, list[Any], list[Any]]:
    """The UXsim world: one node per network node, one link per directed link.

    Each link's triangular fundamental diagram has the link's free-flow speed, a jam
    density of 1 / ``effective_vehicle_length_m`` per lane and the reaction time's
    backward wave; its outflow capacity is the link's ``capacity_veh_per_h``.
    """
    import uxsim

    W = uxsim.World(
        name="uavcover",
        deltan=int(deltan),
        reaction_time=reaction_time_s,
        tmax=float(tmax_s),
        print_mode=0,
        save_mode=0,
        show_mode=0,
        random_seed=int(seed),
        hard_deterministic_mode=True,
        vehicle_logging_timestep_interval=-1,  # no per-vehicle trajectory logs (memory)
        reduce_memory_delete_vehicle_route_pref=True,
        cpp=cpp,
    )
    nodes = [W.addNode(f"n{i}", float(i), 0.0) for i in range(network.n_nodes)]
    kappa = 1.0 / effective_vehicle_length_m
    links = [
        W.addLink(
            f"l{l}",
            nodes[network.u[l]],
            nodes[network.v[l]],
            length=float(network.length_m[l]),
            free_flow_speed=float(network.freespeed_mps[l]),
            jam_density_per_lane=kappa,
            number_of_lanes=max(int(round(network.lanes[l])), 1),
            capacity_out=float(network.capacity_veh_per_h[l]) / 3600.0,
        )
        for l in range(network.n_links)
    ]
    return W, nodes, links


def _add_platoons(W: Any, nodes: list[Any], links: list[Any], network: Network, demand: Demand,
                  rep: np.ndarray) -> list[Any]:
    """One UXsim vehicle (a platoon) per representative vehicle, on that vehicle's route
    (``enforce_route``: the demand's routes, not UXsim's dynamic user optimum), from the
    tail node of its origin link to the head node of its last link."""
    rptr = demand.route_ptr
    vehs = []
    for j, vi in enumerate(rep):
        route = demand.route_links[rptr[vi] : rptr[vi + 1]]
        veh = W.addVehicle(
            nodes[network.u[route[0]]],
            nodes[network.v[route[-1]]],
            float(demand.depart_s[vi]),
            name=f"p{j}",
        )
        veh.enforce_route([links[l] for l in route])
        vehs.append(veh)
    return vehs


def _run(W: Any, vehs: list[Any], t_end: float, record_step_s: float, progress: ProgressCallback | None) -> float:
    """Simulate in chunks of at least 600 s until ``t_end`` or every platoon has ended;
    returns the time simulated to."""
    chunk = max(record_step_s, 600.0)
    t = 0.0
    while t < t_end:
        t = min(t + chunk, t_end)
        W.exec_simulation(until_t=t)
        if progress is not None:
            progress(t / t_end)
        if not W.check_simulation_ongoing():
            break
        if all(v.state in ("end", "abort") for v in vehs):
            break
    return t


@dataclass(frozen=True)
class _Grid:
    """UXsim's time grid (steps of ``dT`` s) against the recording steps."""

    dT: float
    n_ts: int  # UXsim time steps in the horizon
    ts_rec: np.ndarray  # recording step of each UXsim time step
    per_rec: np.ndarray  # UXsim time steps per recording step
    step_end_ts: np.ndarray  # UXsim time-step index at the end of each recording step

    @classmethod
    def of(cls, dT: float, t_end: float, record_step_s: float, K: int) -> _Grid:
        n_ts = int(round(t_end / dT))
        ts_rec = np.minimum((np.arange(n_ts) * dT // record_step_s).astype(np.int64), K - 1)
        return cls(dT=dT, n_ts=n_ts, ts_rec=ts_rec, per_rec=np.bincount(ts_rec, minlength=K).astype(np.float64),
                   step_end_ts=(np.arange(1, K + 1) * record_step_s) / dT)

    def step_mean(self, per_ts: np.ndarray) -> np.ndarray:
        """Mean over each recording step of a value per UXsim time step."""
        return np.bincount(self.ts_rec, weights=per_ts, minlength=len(self.per_rec)) / self.per_rec


def _link_occupancy(links: list[Any], grid: _Grid) -> tuple[np.ndarray, np.ndarray]:
    """Vehicles on each link at each UXsim time step (cumulative arrivals − departures,
    held at its last value past the end of UXsim's arrays), averaged per recording step;
    and the network total per time step."""
    link_vehicles = np.zeros((len(links), len(grid.per_rec)))
    on_ts = np.zeros(grid.n_ts)
    for l, lk in enumerate(links):
        occ = np.asarray(lk.cum_arrival, dtype=np.float64) - np.asarray(lk.cum_departure, dtype=np.float64)
        full = np.zeros(grid.n_ts)
        m = min(len(occ), grid.n_ts)
        full[:m] = occ[:m]
        if m < grid.n_ts and m:
            full[m:] = occ[m - 1]
        on_ts += full
        link_vehicles[l] = grid.step_mean(full)
    return link_vehicles, on_ts


def _platoon_counts(vehs: list[Any], on_ts: np.ndarray, grid: _Grid, deltan: int) -> dict[str, np.ndarray]:
    """Departed, arrived, on-network and waiting vehicles (platoons x ``deltan``) at the end of
    each recording step, and the time-averaged waiting and on-network counts; waiting =
    departed − arrived − on network, which must not be negative."""
    dep_ts = np.array([v.departure_time for v in vehs], dtype=np.float64)  # time steps
    arr_ts = np.array([v.arrival_time if v.state == "end" else np.inf for v in vehs], dtype=np.float64)
    departed = np.array([(dep_ts < e).sum() for e in grid.step_end_ts], dtype=np.int64) * deltan
    arrived = np.array([(arr_ts < e).sum() for e in grid.step_end_ts], dtype=np.int64) * deltan
    end_idx = np.minimum(np.round(grid.step_end_ts).astype(np.int64) - 1, grid.n_ts - 1)
    on_net = np.round(on_ts[end_idx]).astype(np.int64)
    waiting = departed - arrived - on_net
    if np.any(waiting < 0):
        k = int(np.flatnonzero(waiting < 0)[0])
        raise ConservationError(
            f"uxsim step {k}: on_network {on_net[k]} + arrived {arrived[k]} > departed {departed[k]}"
        )
    ts = np.arange(grid.n_ts) + 1
    dep_curve = np.searchsorted(np.sort(dep_ts), ts, side="left") * deltan
    arr_curve = np.searchsorted(np.sort(arr_ts), ts, side="left") * deltan
    return {
        "departed": departed,
        "arrived": arrived,
        "on_network": on_net,
        "waiting": waiting,
        "on_network_mean": grid.step_mean(on_ts),
        "waiting_mean": grid.step_mean(dep_curve - arr_curve - on_ts),
        "aborted": np.array(sum(v.state == "abort" for v in vehs)),
    }


def simulate_uxsim(
    network: Network,
    demand: Demand,
    *,
    horizon_s: float,
    record_step_s: float = 600.0,
    deltan: int = 5,
    reaction_time_s: float = 1.0,
    effective_vehicle_length_m: float = 7.5,
    seed: int = 0,
    cpp: bool = True,
    progress: ProgressCallback | None = None,
) -> TrafficResult:
    """Run UXsim on our network and demand; return the same :class:`TrafficResult`.

    ``link_vehicles[l, k]`` is the mean over UXsim's time steps (width
    reaction_time_s x deltan) within recording step k of the link's vehicles
    (cumulative arrivals - departures, in vehicles). ``waiting`` = departed - arrived -
    on_network (platoons that departed but have not entered their first link), checked
    non-negative. ``cpp`` uses UXsim's C++ core (same model, much faster).

    Memory: UXsim keeps per-link arrays over the whole horizon (L x horizon / DELTAT
    values each), so a 10,000-link city over 25 h needs several GB; simulate a shorter
    horizon (the evacuation's own duration) for big networks.
    """
    import uxsim

    t_wall = time.perf_counter()
    if deltan < 1 or not horizon_s > 0 or not record_step_s > 0:
        raise InputError(
            f"deltan={deltan}, horizon_s={horizon_s}, record_step_s={record_step_s}: expected "
            "deltan >= 1 and times > 0",
            field="simulate_uxsim",
        )
    K = int(np.ceil(horizon_s / record_step_s - 1e-9))
    t_end = K * record_step_s
    W, nodes, links = _world(network, deltan=deltan, reaction_time_s=reaction_time_s, tmax_s=t_end,
                             effective_vehicle_length_m=effective_vehicle_length_m, seed=seed, cpp=cpp)
    rep, req_link, sim_link = platoons(demand, int(deltan))
    vehs = _add_platoons(W, nodes, links, network, demand, rep)
    W.finalize_scenario()
    sim_until = _run(W, vehs, t_end, record_step_s, progress)
    grid = _Grid.of(float(W.DELTAT), t_end, record_step_s, K)
    link_vehicles, on_ts = _link_occupancy(links, grid)
    c = _platoon_counts(vehs, on_ts, grid, int(deltan))
    result = TrafficResult(
        link_vehicles=link_vehicles,
        step_s=float(record_step_s),
        departed=c["departed"],
        waiting=c["waiting"],
        on_network=c["on_network"],
        arrived=c["arrived"],
        waiting_mean=c["waiting_mean"],
        on_network_mean=c["on_network_mean"],
        max_occupancy_ratio=np.full(network.n_links, np.nan),
        max_outflow_ratio=np.full(network.n_links, np.nan),
        arrive_time_s=None,
    )
    result.check_conservation()
    requested = int(demand.n_vehicles)
    simulated = int(sim_link.sum())
    dn = int(deltan)
    report: dict[str, Any] = {
        "engine": "uxsim",
        "uxsim_version": getattr(uxsim, "__version__", "unknown"),
        "route_choice": "enforced routes (the demand's routes), not UXsim's DUO",
        "deltan": dn,
        "uxsim_time_step_s": grid.dT,
        "vehicles_requested": requested,
        "platoons": int(len(rep)),
        "vehicles_simulated": simulated,
        "rounding_difference": simulated - requested,
        "origin_links_rounded_up": int((sim_link > req_link).sum()),
        "origin_links_rounded_down": int((sim_link < req_link).sum()),
        "vehicles_dropped_by_rounding": int(np.clip(req_link - sim_link, 0, None).sum()),
        "vehicles_added_by_rounding": int(np.clip(sim_link - req_link, 0, None).sum()),
        "arrived": int(c["arrived"][-1]),
        "aborted_vehicles": int(c["aborted"]) * dn,
        "simulated_until_s": float(sim_until),
        "horizon_s": float(horizon_s),
        "cpp": bool(cpp),
        "wall_s": time.perf_counter() - t_wall,
    }
    result.report = report
    return result
