"""Reproduce the paper's numerical example and check its claims.

    etc-jax paper [--out DIR] [--replicates N] [--T SECONDS]
    python -m benchmarks.paper ...        (the same, from a source checkout)

Writes REPORT.md, the figures (PNG) and measurements.json to DIR
(results/paper/ by default). Everything is float64 and every random draw comes
from a seed. The run has three parts, all in this module:

1. the paper's example (seed 0, T = 30 s, dt = 1e-3) on G1 and G2, with
   trajectories, for the figures; the same at dt / 2 and dt / 4 for the Zeno
   check; a grid over rho for the baseline; the unstated initial values c0, d0;
2. Monte Carlo: the same claims over random initial states on each graph;
   with located events (`--no-located` skips it): the example, the rho grid and
   the first `--located-replicates` draws again over `--located-T` seconds,
   triggers located in continuous time, beside grid runs of the same horizon; and the conditioning of the counts (count spread under
   a 1-ulp perturbation of the initial state, `etc-jax conditioning`);
3. Theorem 1: lambda_max(Pi) at the paper's point and an optax search.

The verdicts come from `etc_jax.reports.claims`, the report text from
`etc_jax.reports.paper_report`, the figures from `etc_jax.reports.figures`: none
of them simulates anything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import etc_jax as ej  # noqa: E402
from etc_jax.theory import lmi  # noqa: E402
from etc_jax.simulation.simulator import grid_steps  # noqa: E402
from etc_jax.reports import claims, figures, paper_report  # noqa: E402

GRAPHS = ("G1", "G2")
READINGS = ("held", "current")  # AdaptiveETM(gain_error=...): the paper's x~_i, two readings
FORMS = ("relative", "degree_normalised")  # the baseline's reconstructed forms
DEFAULT_OUT = Path("results/paper")
# The seed runs keep their event logs (Fig. "Comm" is drawn from them): more events
# than a seed run of 30 s has, so none is dropped (a full log would warn).
SEED_RUN_EVENTS = 200_000


@dataclasses.dataclass(frozen=True)
class Setting:
    """Everything the run depends on; the report prints it."""

    seed: int = 0
    T: float = 30.0
    dt: float = 1e-3
    halvings: int = 2  # dt, dt/2, dt/4 for the Zeno check
    replicates: int = 1000  # Monte Carlo initial states per graph
    halving_replicates: int = 100  # of those, how many are rerun at dt/2 and dt/4
    rho_grid: tuple = tuple(np.round(np.arange(0.0, 1.0001, 0.05), 2).tolist())
    # The baselines run over the replicates (and drawn beside the adaptive ETM): the
    # relative form at a rho where it settles on G1 for seed 0 (it diverges from 0.2
    # on), the degree-normalised form at the middle of the paper's range [0, 1].
    mc_baselines: tuple = (("relative", 0.1), ("degree_normalised", 0.5))
    c0_grid: tuple = (0.1, 1.0, 10.0, 100.0)  # unstated by the paper: sensitivity
    d0_grid: tuple = (0.01, 0.1, 1.0)
    burst_window: float = 0.1  # seconds of G2 examined for accumulating events
    lmi_starts: int = 8
    lmi_steps: int = 2000
    # Located events (continuous-time triggering) beside the grid: the paper's
    # example, the rho grid and the first `located_replicates` Monte Carlo draws,
    # and the count conditioning (`etc-jax conditioning`). False: grid only.
    located: bool = True
    located_replicates: int = 100
    # The located reruns' horizon (grid runs beside them use the same): a located
    # step costs what its events cost, so the paper's 30 s would take long on a CPU.
    located_T: float = 5.0
    max_events_per_step: int = ej.simulation.simulator.MAX_EVENTS_PER_STEP

    @property
    def dts(self):
        return tuple(self.dt / 2**k for k in range(self.halvings + 1))

    @property
    def burst_dts(self):
        """Finer grids for the event bursts: dt, dt/4, dt/16 (for two halvings)."""
        return tuple(self.dt / 4**k for k in range(self.halvings + 1))


# -- building blocks --------------------------------------------------------------------


def adaptive(reading="held", **kw):
    return ej.AdaptiveETM(gain_error=reading, **kw)


def baseline(form, rho):
    return ej.ConstantThresholdETM(rho=rho, form=form)


def summary(res, index=None):
    """The scalar metrics of one scenario (or of scenario `index` of a batch)."""
    pick = (lambda a: np.asarray(a)) if index is None else (lambda a: np.asarray(a)[index])
    out = {
        "triggers": pick(res.triggers).tolist(),
        "final_error": float(pick(res.final_error)),
        "settled": bool(pick(res.settled)),
        "settling_time": float(pick(res.settling_time)),
        "diverged": bool(pick(res.diverged)),
        "min_inter_event": float(pick(res.min_inter_event)),
        "resolution_limited": pick(res.resolution_limited).tolist(),
        "control_energy": float(pick(res.control_energy)),
        "gain": float(pick(res.gain)),
    }
    for name, value in res.extra.items():
        out[name] = pick(value).tolist()
    return out


def trace(res):
    """The trajectory arrays the figures need (kept in memory, not written)."""
    tr = res.trajectory
    out = {
        "time": np.asarray(tr.time),
        "x": np.asarray(tr.x),
        "v": np.asarray(tr.v),
        "leader_x": np.asarray(tr.leader_x),
        "leader_v": np.asarray(tr.leader_v),
        "error": np.asarray(tr.error),
        "broadcasts": np.asarray(tr.broadcasts),
    }
    if hasattr(tr.mechanism, "c"):
        out["c"] = np.asarray(tr.mechanism.c)
        out["d"] = np.asarray(tr.mechanism.d)
    if res.event_log is not None:
        out["event_times"] = event_times(res)
    return out


def event_times(res):
    """Each agent's broadcast times, from the run's event log."""
    table = res.events
    broadcasts = table[table["kind"] == "broadcast"]
    return [broadcasts.loc[broadcasts["agent"] == i, "time"].to_numpy() for i in range(len(res.triggers))]


def mc_scenarios(graph, seed, replicates):
    """Replicate r draws its initial state from fold_in(key(seed), r)."""
    laplacian, pinning = ej.paper_graph(graph)
    key = jax.random.key(seed)
    draw = jax.vmap(lambda r: ej.draw_initial_state(jax.random.fold_in(key, r), laplacian.shape[0]))
    x, v, x0, v0 = (np.asarray(a) for a in draw(jnp.arange(replicates)))
    return ej.Scenario.from_arrays(laplacian=laplacian, pinning=pinning, x=x, v=v,
                                   leader_x=x0, leader_v=v0)


def log(message):
    print(message, file=sys.stderr, flush=True)


# -- part 1: the paper's example -------------------------------------------------------------


def seed_runs(s: Setting):
    """Trajectories (for figures) and summaries of the paper's example on each graph."""
    mechanisms = {f"adaptive_{r}": adaptive(r) for r in READINGS}
    mechanisms["open_loop"] = ej.OpenLoop()
    for form, rho in s.mc_baselines:
        mechanisms[f"baseline_{form}_{rho:g}"] = baseline(form, rho)
    traces, summaries = {}, {}
    for graph in GRAPHS:
        sc = ej.paper_scenario(graph, seed=s.seed)
        for name, mech in mechanisms.items():
            res = ej.simulate(sc, mech, T=s.T, dt=s.dt, record_every=1, record_events=SEED_RUN_EVENTS)
            traces[graph, name] = tr = trace(res)
            summaries[f"{graph}/{name}"] = summary(res)
            if "c" in tr:
                summaries[f"{graph}/{name}"].update(gain_history(tr, s.T / 6))
    return traces, summaries


def gain_history(tr, lookback):
    """When the c_i fell below 0.1 for good, and how much they moved over the last `lookback` s."""
    big = np.flatnonzero(np.max(np.abs(tr["c"]), axis=1) >= 0.1)
    if not big.size:
        below = float(tr["time"][0])
    elif big[-1] + 1 < len(tr["time"]):
        below = float(tr["time"][big[-1] + 1])
    else:
        below = float("nan")  # still >= 0.1 at T
    earlier = np.searchsorted(tr["time"], tr["time"][-1] - lookback)
    return {
        "c_below_0.1_from": below,
        "c_drift": float(np.max(np.abs(tr["c"][-1] - tr["c"][earlier]))),
        "c_drift_since": float(tr["time"][earlier]),
    }


def halving_runs(s: Setting, seed_summaries):
    """The adaptive ETM and the baseline's rho grid at dt, dt/2, dt/4 (the paper's example).

    At dt itself the adaptive ETM's summaries are those of the paper runs.
    """
    adaptive_out, grid_out = {}, {}
    for graph in GRAPHS:
        sc = ej.paper_scenario(graph, seed=s.seed)
        for dt in s.dts:
            for reading in READINGS:
                if dt == s.dt:
                    adaptive_out[f"{graph}/{reading}/{dt:g}"] = seed_summaries[f"{graph}/adaptive_{reading}"]
                    continue
                res = ej.simulate(sc, adaptive(reading), T=s.T, dt=dt)
                adaptive_out[f"{graph}/{reading}/{dt:g}"] = summary(res)
            for form in FORMS:
                res = ej.simulate(sc, baseline(form, list(s.rho_grid)), T=s.T, dt=dt)
                grid_out[f"{graph}/{form}/{dt:g}"] = {
                    "rho": list(s.rho_grid),
                    "runs": [summary(res, i) for i in range(len(s.rho_grid))],
                }
    return adaptive_out, grid_out


def burst_runs(s: Setting):
    """Inter-event gaps of the G2 agent that fires most in the first `burst_window`."""
    sc = ej.paper_scenario("G2", seed=s.seed)
    window = min(s.burst_window, s.T)
    out = {"window": window, "runs": {}}
    for dt in s.burst_dts:
        res = ej.simulate(sc, adaptive("held"), T=window, dt=dt, record_every=1)
        tr = trace(res)
        fired = tr["broadcasts"][1:] > 0  # row j: broadcasts at grid times in [t_{j-1}, t_j)
        at = [np.flatnonzero(fired[:, i]) for i in range(fired.shape[1])]
        out["runs"][f"{dt:g}"] = {
            "dt": dt,
            "times": [tr["time"][k].tolist() for k in at],
            "d_at_events": [tr["d"][k, i].tolist() for i, k in enumerate(at)],
        }
    finest = out["runs"][f"{s.burst_dts[-1]:g}"]
    agent = int(np.argmax([len(t) for t in finest["times"]]))
    laplacian, pinning = ej.paper_graph("G2")
    out["agent"] = agent
    out["degree_plus_pinning"] = float(laplacian[agent, agent] + pinning[agent])
    return out


def sensitivity_runs(s: Setting):
    """The unstated c0, d0 over a grid, paper's example, held reading."""
    c0 = np.tile(s.c0_grid, len(s.d0_grid))
    d0 = np.repeat(s.d0_grid, len(s.c0_grid))
    out = {}
    for graph in GRAPHS:
        sc = ej.paper_scenario(graph, seed=s.seed)
        res = ej.simulate(sc, adaptive("held", c0=c0, d0=d0), T=s.T, dt=s.dt)
        out[graph] = [dict(c0=float(c0[i]), d0=float(d0[i]), **summary(res, i)) for i in range(len(c0))]
    return out


def parameters():
    """The model parameters as the objects used here hold them (for the report)."""
    ada = ej.AdaptiveETM().for_agents(6)
    base = ej.ConstantThresholdETM()
    pend = ej.Pendulum()
    graphs = {}
    for graph in GRAPHS:
        laplacian, pinning = ej.paper_graph(graph)
        graphs[graph] = {"laplacian": laplacian.tolist(), "pinning": pinning.tolist()}
    return {
        "pendulum": {k: float(getattr(pend, k)) for k in ("g", "l", "k", "m")},
        "adaptive": {k: np.asarray(getattr(ada, k)).tolist() for k in
                     ("alpha", "beta", "gamma", "delta", "xi", "c0", "d0", "w0")},
        "baseline": {"margin": float(base.margin), "position_weight": float(base.position_weight),
                     "velocity_weight": float(base.velocity_weight)},
        "graphs": graphs,
        "lmi_paper_point": {k: v for k, v in lmi.PAPER_PARAMS.items() if k != "c_hat"},
        "lmi_search": {"box": lmi.SEARCH_BOX, "temperature": lmi.SOFT_MAX_TEMPERATURE,
                       "free": list(lmi.SEARCH_FREE)},
        "tolerance": ej.simulation.simulator.SETTLING_TOLERANCE,
        "divergence_bound": ej.simulation.simulator.DIVERGENCE_BOUND,
    }


# -- part 2: Monte Carlo -------------------------------------------------------------------


def mc_metrics(res, has_gain_trace=False):
    """Per-replicate arrays of one batched run (what the report's rates are made of)."""
    triggers = np.asarray(res.triggers)
    out = {
        "settled": np.asarray(res.settled).tolist(),
        "diverged": np.asarray(res.diverged).tolist(),
        "final_error": np.asarray(res.final_error).tolist(),
        "triggers_total": triggers.sum(axis=1).tolist(),
        "triggers_agent1": triggers[:, 0].tolist(),
        "resolution_limited_total": np.asarray(res.resolution_limited).sum(axis=1).tolist(),
        "min_inter_event": np.asarray(res.min_inter_event).tolist(),
    }
    if has_gain_trace:
        c = np.asarray(res.trajectory.mechanism.c)  # (B, samples, N)
        out["c_final"] = c[:, -1].tolist()
        out["c_before"] = c[:, -2].tolist()  # one recording interval (T/6) earlier
        out["c_before_time"] = float(np.asarray(res.trajectory.time)[0, -2])
    return out


def mc_runs(s: Setting):
    out = {}
    n_steps = grid_steps(s.T, s.dt)
    record = max(1, n_steps // 6)
    for graph in GRAPHS:
        sc = mc_scenarios(graph, s.seed, s.replicates)
        t0 = time.perf_counter()
        out[f"{graph}/open_loop"] = mc_metrics(ej.simulate(sc, ej.OpenLoop(), T=s.T, dt=s.dt))
        for reading in READINGS:
            res = ej.simulate(sc, adaptive(reading), T=s.T, dt=s.dt, record_every=record)
            out[f"{graph}/adaptive_{reading}"] = mc_metrics(res, has_gain_trace=True)
        for form in FORMS:  # one batched run per form, over its rho values
            rhos = [rho for f, rho in s.mc_baselines if f == form]
            if not rhos:
                continue
            tiled = jax.tree_util.tree_map(lambda a: jnp.concatenate([a] * len(rhos)), sc)
            res = ej.simulate(tiled, baseline(form, np.repeat(rhos, s.replicates)), T=s.T, dt=s.dt)
            for k, rho in enumerate(rhos):
                part = jax.tree_util.tree_map(
                    lambda a: a[k * s.replicates:(k + 1) * s.replicates]
                    if np.ndim(a) and np.shape(a)[0] == len(rhos) * s.replicates else a, res)
                out[f"{graph}/baseline_{form}_{rho:g}"] = mc_metrics(part)
        log(f"  Monte Carlo {graph}: {s.replicates} replicates in {time.perf_counter() - t0:.0f} s")
        # The Zeno check over replicates: the first `halving_replicates`, at dt/2 and dt/4.
        # (The baseline's counts under halving are in the rho grid of the paper's example.)
        sub = jax.tree_util.tree_map(lambda a: a[: s.halving_replicates], sc)
        for dt in s.dts[1:]:
            res = ej.simulate(sub, adaptive("held"), T=s.T, dt=dt)
            out[f"{graph}/adaptive_held/dt={dt:g}"] = mc_metrics(res)
    return out


# -- part 2b: located events beside the grid --------------------------------------------------


def _located(s: Setting, sc, mech, events="located"):
    return ej.simulate(sc, mech, T=min(s.located_T, s.T), dt=s.dt, events=events,
                       max_events_per_step=s.max_events_per_step)


def located_summary(res, index=None):
    pick = (lambda a: np.asarray(a)) if index is None else (lambda a: np.asarray(a)[index])
    return dict(summary(res, index), zeno_suspected=bool(pick(res.zeno_suspected)),
                event_overflow=int(pick(res.event_overflow)))


def located_runs(s: Setting):
    """The claims that depend on event timing, rerun with located events beside the
    grid, both over `located_T`: the paper's example (adaptive ETM, both readings,
    and the baselines), the rho grid of both forms, and the adaptive ETM (held
    reading) over the first `located_replicates` Monte Carlo draws."""
    out = {"T": min(s.located_T, s.T), "seed_runs": {}, "seed_runs_grid": {}, "rho_grid": {},
           "rho_grid_grid": {}, "monte_carlo": {}}
    for graph in GRAPHS:
        sc = ej.paper_scenario(graph, seed=s.seed)
        mechs = {f"adaptive_{r}": adaptive(r) for r in READINGS}
        mechs.update({f"baseline_{form}_{rho:g}": baseline(form, rho) for form, rho in s.mc_baselines})
        for key, mech in mechs.items():
            for mode, where in (("located", "seed_runs"), ("grid", "seed_runs_grid")):
                out[where][f"{graph}/{key}"] = located_summary(_located(s, sc, mech, mode))
        for form in FORMS:
            for mode, where in (("located", "rho_grid"), ("grid", "rho_grid_grid")):
                res = _located(s, sc, baseline(form, list(s.rho_grid)), mode)
                out[where][f"{graph}/{form}"] = {
                    "rho": list(s.rho_grid), "runs": [located_summary(res, i) for i in range(len(s.rho_grid))]}
        sub = mc_scenarios(graph, s.seed, min(s.located_replicates, s.replicates))
        for mode in ("grid", "located"):
            res = _located(s, sub, adaptive("held"), mode)
            out["monte_carlo"][f"{graph}/{mode}"] = {
                "triggers_total": np.asarray(res.triggers).sum(axis=1).tolist(),
                "min_inter_event": np.asarray(res.min_inter_event).tolist(),
                "resolution_limited_total": np.asarray(res.resolution_limited).sum(axis=1).tolist(),
                "settled": np.asarray(res.settled).tolist(),
                "diverged": np.asarray(res.diverged).tolist(),
                "zeno_suspected": np.asarray(res.zeno_suspected).tolist(),
                "event_overflow": np.asarray(res.event_overflow).tolist(),
            }
    return out


def conditioning_runs(s: Setting):
    """Count spread under 1-ulp and 1000-ulp perturbations of the initial state
    (`etc-jax conditioning`): relative baseline rho = 0.1 on G1, T = 10 s on
    the grid, `located_T` located."""
    from . import conditioning

    rows = conditioning.measure(("grid",), copies=64, T=min(10.0, s.T), dt=s.dt, ulps=(1, 1000), log=log)
    if s.located:
        # Located over the located reruns' horizon (a located step costs its events).
        rows += conditioning.measure(("located",), copies=64, T=min(10.0, s.T, s.located_T), dt=s.dt,
                                     ulps=(1, 1000), log=log)
    return rows


# -- part 3: Theorem 1 ------------------------------------------------------------------------


def lmi_runs(s: Setting):
    pendulum = lmi.pendulum_constants(ej.Pendulum())
    variants = {
        "paper's constants, paper's gains": dict(),
        "paper's constants, paper's gains, eta = delta varpi": dict(eta_over_varpi=float(ej.AdaptiveETM().delta)),
        "paper's constants, gains free": dict(free=lmi.SEARCH_FREE + lmi.GAIN_NAMES),
        "pendulum constants, paper's gains": dict(fixed=pendulum),
        "pendulum constants, gains free": dict(fixed=pendulum, free=lmi.SEARCH_FREE + lmi.GAIN_NAMES),
    }
    out = {"pendulum_constants": pendulum, "graphs": {}}
    for graph in GRAPHS:
        laplacian, pinning = ej.paper_graph(graph)
        H = laplacian + np.diag(pinning)
        blocks = lmi.pi_blocks(H)
        entry = {
            "lambda_min_H": float(np.linalg.eigvalsh(H)[0]),
            "lambda_max": lmi.lambda_max(H),
            "lambda_max_pendulum_constants": lmi.lambda_max(H, **pendulum),
            "kappa": float(blocks["kappa"]),
            "A11_max_eig": float(np.linalg.eigvalsh(blocks["A11"])[-1]),
            "A22": float(blocks["A22"][0, 0]),
            "A33": float(blocks["A33"][0, 0]),
            "search": {},
        }
        for name, kw in variants.items():
            r = lmi.search(H, starts=s.lmi_starts, steps=s.lmi_steps, seed=s.seed, **kw)
            entry["search"][name] = {
                "lambda_max": r.lambda_max,
                "success": r.success,
                "starts_feasible": int(np.sum(np.asarray(r.start_lambda_max) < 0)),
                "starts": len(r.start_lambda_max),
                "free": list(r.free),
                "params": _jsonable(r.params),
            }
        out["graphs"][graph] = entry
    return out


# -- the command ------------------------------------------------------------------------------


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else str(v)  # JSON has no inf / nan
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    return value


def measure(s: Setting):
    """Run every experiment; returns (measurements, traces for the figures)."""
    steps = []

    def timed(label, fn):
        t0 = time.perf_counter()
        log(f"{label} ...")
        result = fn()
        steps.append((label, time.perf_counter() - t0))
        log(f"{label}: {steps[-1][1]:.0f} s")
        return result

    traces, seed = timed("paper's example", lambda: seed_runs(s))
    adaptive_dt, grid = timed("dt halving and rho grid", lambda: halving_runs(s, seed))
    burst = timed("event bursts on G2", lambda: burst_runs(s))
    sensitivity = timed("unstated c0, d0", lambda: sensitivity_runs(s))
    mc = timed("Monte Carlo", lambda: mc_runs(s))
    theorem = timed("Theorem 1", lambda: lmi_runs(s))
    located = None
    if s.located:
        try:
            located = timed("located events", lambda: located_runs(s))
        except NotImplementedError as err:  # a build without located events
            log(f"located events skipped: {err}")
    conditioning = timed("count conditioning", lambda: conditioning_runs(s))
    measurements = {
        "setting": dataclasses.asdict(s) | {"dts": list(s.dts), "burst_dts": list(s.burst_dts)},
        "parameters": parameters(),
        "dtype": "float64",
        "seed_runs": seed,
        "adaptive_dt": adaptive_dt,
        "rho_grid": grid,
        "burst": burst,
        "sensitivity": sensitivity,
        "monte_carlo": mc,
        "lmi": theorem,
        "located": located,
        "conditioning": conditioning,
        "timings": dict(steps),
    }
    return measurements, traces


def write(measurements, traces, out: Path):
    out.mkdir(parents=True, exist_ok=True)
    made = figures.paper_figures(measurements, traces)
    for name, fig in made.items():
        figures.save(fig, out / name)
    (out / "REPORT.md").write_text(paper_report.render(measurements, list(made)))
    # Per-replicate Monte Carlo arrays are summarised, not kept: the file stays small.
    kept = {k: v for k, v in measurements.items() if k != "monte_carlo"}
    kept["monte_carlo_summary"] = claims.monte_carlo_summary(measurements)
    (out / "measurements.json").write_text(json.dumps(_jsonable(kept), indent=1))
    return sorted(made)


def parse(argv=None, prog="etc-jax paper"):
    defaults = Setting()
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="output folder, relative to the working directory")
    p.add_argument("--seed", type=int, default=defaults.seed, help="seed of every initial state")
    p.add_argument("--T", type=float, default=defaults.T, help="horizon in seconds")
    p.add_argument("--replicates", type=int, default=defaults.replicates,
                   help="Monte Carlo initial states per graph")
    p.add_argument("--halving-replicates", type=int, default=defaults.halving_replicates,
                   help="replicates rerun at dt/2 and dt/4")
    p.add_argument("--rho-grid", type=float, nargs="+", default=list(defaults.rho_grid),
                   help="rho values of the baseline grid")
    p.add_argument("--halvings", type=int, default=defaults.halvings,
                   help="how many times dt is halved for the Zeno check")
    p.add_argument("--lmi-steps", type=int, default=defaults.lmi_steps,
                   help="Adam steps of the search for a point where Theorem 1's matrix is negative definite")
    p.add_argument("--no-located", action="store_true",
                   help="grid events only: skip the located-events reruns")
    p.add_argument("--located-T", type=float, default=defaults.located_T,
                   help="horizon in seconds of the located reruns and of the grid runs beside them (capped at T)")
    p.add_argument("--located-replicates", type=int, default=defaults.located_replicates,
                   help="Monte Carlo replicates rerun with located events (and on the grid beside them)")
    p.add_argument("--lmi-starts", type=int, default=defaults.lmi_starts,
                   help="random starts of that search, run at once (start 0 is the paper's point)")
    a = p.parse_args(argv)
    # Every option is checked here, before minutes of simulation: a bad --lmi-steps
    # failed in the Theorem 1 search after the Monte Carlo, a bad --T deep in simulate.
    if not (math.isfinite(a.T) and a.T >= defaults.dt):
        p.error(f"--T must be at least the step dt = {defaults.dt:g} s, got {a.T}")
    try:  # the finest step of the Zeno check too
        grid_steps(a.T, defaults.dt / 2 ** max(a.halvings, 0))
    except ValueError as err:
        p.error(f"--T: {err}")
    if a.seed < 0:
        p.error(f"--seed must be a nonnegative integer, got {a.seed}")
    bad_rho = [r for r in a.rho_grid if not (math.isfinite(r) and r >= 0)]
    if bad_rho:
        p.error(f"--rho-grid values must be nonnegative, got {bad_rho[0]}")
    if a.lmi_steps < 1 or a.lmi_starts < 1:
        p.error("--lmi-steps and --lmi-starts must be positive")
    if a.replicates < 1 or a.halving_replicates < 1 or a.located_replicates < 1:
        p.error("--replicates, --halving-replicates and --located-replicates must be positive")
    if a.halvings < 1:
        p.error("--halvings must be at least 1")
    if not a.located_T > 0:
        p.error(f"--located-T must be positive, got {a.located_T}")
    return a.out, Setting(
        seed=a.seed, T=a.T, replicates=a.replicates, halvings=a.halvings,
        halving_replicates=min(a.halving_replicates, a.replicates),
        rho_grid=tuple(a.rho_grid), lmi_steps=a.lmi_steps, lmi_starts=a.lmi_starts,
        located=not a.no_located, located_replicates=max(1, min(a.located_replicates, a.replicates)),
        located_T=a.located_T,
    )


def main(argv=None, prog="etc-jax paper"):
    out, setting = parse(argv, prog)
    ej.use_host_devices()  # one host device per core, before JAX's first computation
    ej.use_loop_kernels()  # each simulation loop one XLA:CPU kernel (etc_jax.execution.sharding)
    t0 = time.perf_counter()
    measurements, traces = measure(setting)
    measurements["timings"]["total"] = time.perf_counter() - t0
    made = write(measurements, traces, out)
    log(f"wrote {out / 'REPORT.md'} and {len(made)} figures in {time.perf_counter() - t0:.0f} s")

