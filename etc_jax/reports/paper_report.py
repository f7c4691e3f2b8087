"""The text of REPORT.md, from the measurements of `benchmarks.paper` and the claims.

Nothing is simulated here; the verdicts come from `claims`.
"""

from __future__ import annotations

import numpy as np

from .claims import (AHEAD_OF_OPEN_LOOP, FORMS, GRAPHS, READINGS, RESOLVED_STEPS, burst_analysis,
                     claims, consensus, floats, runs_of, verdict_rules)
from .figures import mechanism_label
from .markdown import fmt, percent, table
from .stats import rate

__all__ = ["render"]


# -- the report -------------------------------------------------------------------------------


def _setting_section(m):
    s, p = m["setting"], m["parameters"]
    a, pend = p["adaptive"], p["pendulum"]
    first = s["mc_baselines"][0]
    gains = {g: m["seed_runs"][f"{g}/baseline_{first[0]}_{first[1]:g}"]["gain"] for g in GRAPHS}
    def matrix(rows):
        return "[" + "; ".join(" ".join(fmt(x) for x in row) for row in rows) + "]"

    graphs = "; ".join(f"{g}: L = {matrix(p['graphs'][g]['laplacian'])}, k = "
                       f"({', '.join(fmt(x) for x in p['graphs'][g]['pinning'])})" for g in GRAPHS)
    rows = [
        ("graphs", "the paper's G1 and G2 (G2 with entry (5,5) = 4: the printed 5 makes row 5 sum "
                   f"to 1); {graphs}"),
        ("self-dynamics", f"damped pendulum f(x, v) = -(g/l) sin x - (k/m) v, g = {fmt(pend['g'])}, "
                          f"l = {fmt(pend['l'])}, k = {fmt(pend['k'])}, m = {fmt(pend['m'])}"),
        ("adaptive ETM", f"alpha = {fmt(a['alpha'])}, beta = {fmt(a['beta'])}, gamma = {fmt(a['gamma'])}, "
                         f"delta = {fmt(a['delta'], 4)}, xi = ({', '.join(fmt(x) for x in a['xi'])}); "
                         f"not in the paper: c_i(0) = {fmt(a['c0'])}, d_i(0) = {fmt(a['d0'])}, "
                         f"w_i(0) = {fmt(a['w0'])}; both readings of x~_i in c_i': held "
                         "(xhat_i - x_0) and current (x_i - x_0)"),
        ("baseline (reconstruction)", "u_i = -a sum_j L_ij (xhat_j + vhat_j) - a k_i ((x_i - x_0) + (v_i - v_0)); "
                                      f"rho_1 = {fmt(p['baseline']['position_weight'])} rho, rho_2 = "
                                      f"{fmt(p['baseline']['velocity_weight'])} rho; forms relative and "
                                      f"degree-normalised; a = {fmt(p['baseline']['margin'])} x 2 (g/l) / "
                                      f"lambda_min(H + H^T) = {fmt(gains['G1'], 4)} (G1), {fmt(gains['G2'], 4)} (G2)"),
        ("initial states", f"uniform in [-1, 1] for leader and followers; the paper's example uses seed "
                           f"{s['seed']} (`ej.paper_scenario(graph, seed={s['seed']})`, the same state on "
                           "both graphs)"),
        ("simulation", f"T = {fmt(s['T'])} s, dt = {fmt(s['dt'])} s, classic RK4 with held values constant "
                       f"over a step, float64; Zeno check at dt = {', '.join(fmt(d) for d in s['dts'])} s; "
                       f"settling tolerance {fmt(p['tolerance'])}, divergence bound {fmt(p['divergence_bound'])}"),
        ("rho grid (baseline)", ", ".join(fmt(r) for r in s["rho_grid"])),
        ("Monte Carlo", f"{s['replicates']} initial states per graph, replicate r drawn from "
                        f"`jax.random.fold_in(jax.random.key({s['seed']}), r)`; the first "
                        f"{s['halving_replicates']} rerun at dt = {', '.join(fmt(d) for d in s['dts'][1:])} s; baselines "
                        f"{', '.join(f'{f} rho = {fmt(r)}' for f, r in s['mc_baselines'])}; float64"),
        ("Theorem 1", f"Pi of eq. (5-a) at the paper's point; Adam search, {s['lmi_starts']} starts x "
                      f"{s['lmi_steps']} steps, learning rate 0.05, soft-max temperature "
                      f"{fmt(p['lmi_search']['temperature'])}, each parameter within a factor "
                      f"{fmt(p['lmi_search']['box'])} of its start"),
    ]
    return table(("what", "value"), rows)


FIGURE_CAPTIONS = {
    "fig1_positions.png": "The paper's Fig. 'Positions': leader (dashed) and followers under G1 and G2.",
    "fig2_velocities.png": "The paper's Fig. 'Velocities' under G1 and G2.",
    "fig3_tracking_errors_G1.png": "The paper's Fig. '3D' as two panels: x_i - x_0 and v_i - v_0 under G1.",
    "fig4_coupling_gains_G1.png": "The paper's Fig. 'C-Gains': c_i(t) under G1, both readings, first seconds and whole run.",
    "fig5_events_G1.png": "The paper's Fig. 'Comm': broadcast events per agent under G1, beside the baseline.",
    "fig6_rho_vs_events.png": "The paper's Fig. 'VAR-R': rho vs broadcasts R of agent 1 (baseline), the adaptive ETM's R as lines.",
    "fig7_threshold_d1.png": "The paper's Fig. 'thre-gains-in2': d_1(t) under G1 and G2.",
    "fig8_error_vs_open_loop.png": "Ours: e(t) of each mechanism against the uncontrolled pendulum.",
    "fig9_event_accumulation_G2.png": "Ours: gaps between broadcasts of one agent in a burst, at three grid steps.",
    "fig10_monte_carlo_final_error.png": "Ours: Monte Carlo e(T) / e_open(T) per mechanism.",
}


def _mc_section(m):
    s = m["setting"]
    keys = [f"adaptive_{r}" for r in READINGS] + [f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]
    rows = []
    for graph in GRAPHS:
        open_runs = runs_of(m, graph, "open_loop")
        rows.append((graph, "open loop", percent(rate(open_runs["settled"])), percent(rate(open_runs["diverged"])),
                     fmt(np.median(floats(open_runs["final_error"]))), "1", "-", "0", "-", "-"))
        for key in keys:
            runs = runs_of(m, graph, key)
            c = consensus(m, graph, key)
            rl = rate(floats(runs["resolution_limited_total"]) > 0)
            rows.append((graph, mechanism_label(key), percent(c["rate"]), percent(c["diverged"]),
                         fmt(c["median_error"]), fmt(c["median_ratio"]), percent(c["ahead"]),
                         fmt(np.median(floats(runs["triggers_total"]))), percent(rl),
                         fmt(np.median(floats(runs["min_inter_event"])))))
    main = table(("graph", "mechanism", "consensus", "diverged", "median e(T)", "median e(T)/e_open(T)",
                   f"e(T) < {AHEAD_OF_OPEN_LOOP:g} e_open(T)", "median broadcasts (all agents)",
                   "has a one-step gap", "median min gap [s]"), rows)
    rows = []
    for graph in GRAPHS:
        for key in ("adaptive_held",):
            n = s["halving_replicates"]
            cells = []
            for d in s["dts"]:
                runs = runs_of(m, graph, key if d == s["dt"] else f"{key}/dt={d:g}")
                tot = floats(runs["triggers_total"])[:n]
                rl = rate(floats(runs["resolution_limited_total"])[:n] > 0)
                cells.append(f"{fmt(np.median(tot))} ({percent(rl)})")
            rows.append((graph, mechanism_label(key), *cells))
    halving = table(("graph", "mechanism", *[f"dt = {fmt(d)} s" for d in s["dts"]]), rows)
    return main, halving


def _seed_section(m):
    s = m["setting"]
    rows = []
    for graph in GRAPHS:
        for key in ["open_loop", "adaptive_held", "adaptive_current"] + [
                f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]:
            r = m["seed_runs"][f"{graph}/{key}"]
            rows.append((graph, mechanism_label(key), fmt(r["final_error"]), fmt(r["settling_time"]),
                         " ".join(str(c) for c in r["triggers"]), fmt(r["min_inter_event"]),
                         fmt(sum(r["resolution_limited"])), fmt(r["control_energy"]),
                         " ".join(fmt(c, 2) for c in r["c"]) if "c" in r else "-",
                         " ".join(fmt(d, 3) for d in r["d"]) if "d" in r else "-"))
    return table(("graph", "mechanism", "e(T)", "settling time [s]", "broadcasts per agent",
                   "min gap [s]", "one-step gaps", "control energy", "c_i(T)", "d_i(T)"), rows)


def _dt_section(m):
    s = m["setting"]
    rows = []
    for graph in GRAPHS:
        for r in READINGS:
            for d in s["dts"]:
                p = m["adaptive_dt"][f"{graph}/{r}/{d:g}"]
                rows.append((graph, r, fmt(d), " ".join(str(c) for c in p["triggers"]),
                             fmt(p["min_inter_event"]), " ".join(str(c) for c in p["resolution_limited"]),
                             fmt(p["final_error"])))
    return table(("graph", "reading", "dt [s]", "broadcasts per agent", "min gap [s]",
                   "one-step gaps per agent", "e(T)"), rows)


def _rho_section(m):
    s = m["setting"]
    tables = []
    for graph in GRAPHS:
        rows = []
        rhos = m["rho_grid"][f"{graph}/relative/{s['dt']:g}"]["rho"]
        for i, rho in enumerate(rhos):
            cells = [fmt(rho)]
            for form in FORMS:
                per_dt = [m["rho_grid"][f"{graph}/{form}/{d:g}"]["runs"][i] for d in s["dts"]]
                state = ("diverged" if per_dt[0]["diverged"] else
                         "settled" if per_dt[0]["settled"] else "not settled")
                cells.append(" / ".join(str(p["triggers"][0]) for p in per_dt) + f" ({state})")
            rows.append(cells)
        tables.append(f"**{graph}** (R of agent 1 at dt = {' / '.join(fmt(d) for d in s['dts'])} s; "
                      f"state at dt = {fmt(s['dt'])} s)\n\n" +
                      table(("rho", "relative form", "degree-normalised form"), rows))
    return "\n\n".join(tables)


def _f(x):
    """A measurement as a float ("inf" and "nan" are strings in measurements.json)."""
    return float(x)


def _located_zeno_verdict(m):
    """The Zeno verdict from located inter-event times: what the cap did, and the
    smallest true gap between two broadcasts of one agent."""
    loc = m["located"]
    cap = m["setting"].get("max_events_per_step")
    lines, flagged = [], []
    for graph in GRAPHS:
        for r in READINGS:
            run = loc["seed_runs"][f"{graph}/adaptive_{r}"]
            lines.append(f"{graph} {r}: {sum(run['triggers'])} broadcasts, smallest gap "
                         f"{fmt(_f(run['min_inter_event']))} s, cap reached in {run['event_overflow']} grid steps")
            if run["zeno_suspected"]:
                flagged.append(f"{graph} {r}")
        mc = loc["monte_carlo"][f"{graph}/located"]
        z = rate(mc["zeno_suspected"])
        gaps = np.asarray([_f(g) for g in mc["min_inter_event"]])
        lines.append(f"MC {graph} (held, {z.n} draws): cap reached in {percent(z)} of the draws; median smallest "
                     f"gap {fmt(float(np.median(gaps)))} s, smallest {fmt(float(gaps.min()))} s")
    if flagged:
        verdict = ("does not hold: with events located in continuous time the adaptive ETM reaches the cap of "
                   f"{cap} events in one grid step ({', '.join(flagged)}), i.e. events accumulate; the counts of "
                   "those runs are a lower bound of a continuous-time count that has no finite value")
    else:
        verdict = ("no accumulation reached the cap of located events here; the smallest located gaps above "
                   "bound the inter-event times of these runs from below")
    return lines, verdict


def _located_section(m):
    """Grid beside located events: broadcasts, smallest gaps, the cap, on the paper's
    example, the rho grid and the Monte Carlo draws; where the two modes differ."""
    loc = m.get("located")
    if not loc:
        return "Not run (`--no-located`)."
    s = m["setting"]
    cap = s.get("max_events_per_step")
    rows = []
    for graph in GRAPHS:
        keys = [f"adaptive_{r}" for r in READINGS] + [f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]
        for key in keys:
            g, lo = loc["seed_runs_grid"][f"{graph}/{key}"], loc["seed_runs"][f"{graph}/{key}"]
            state = lambda r: "diverged" if r["diverged"] else "settled" if r["settled"] else "not settled"  # noqa: E731
            rows.append((graph, key.replace("_", " "), sum(g["triggers"]), sum(lo["triggers"]),
                         fmt(_f(g["min_inter_event"])), fmt(_f(lo["min_inter_event"])),
                         sum(g["resolution_limited"]), sum(lo["resolution_limited"]),
                         f"{lo['event_overflow']}" + (" (zeno_suspected)" if lo["zeno_suspected"] else ""),
                         f"{state(g)} / {state(lo)}"))
    example = table(("graph", "mechanism", "broadcasts, grid", "broadcasts, located", "smallest gap, grid [s]",
                     "smallest gap, located [s]", "one-step gaps, grid", "gaps < dt, located",
                     "steps at the cap", "outcome grid / located"), rows)
    rho_tables = []
    for graph in GRAPHS:
        rows = []
        rhos = loc["rho_grid"][f"{graph}/relative"]["rho"]
        for i, rho in enumerate(rhos):
            cells = [fmt(rho)]
            for form in FORMS:
                g = loc["rho_grid_grid"][f"{graph}/{form}"]["runs"][i]
                lo = loc["rho_grid"][f"{graph}/{form}"]["runs"][i]
                flag = " Z" if lo["zeno_suspected"] else ""
                cells.append(f"{g['triggers'][0]} / {lo['triggers'][0]}{flag}")
            rows.append(cells)
        rho_tables.append(f"**{graph}** (R of agent 1, grid / located; Z: the located run reached the cap)\n\n"
                          + table(("rho", "relative form", "degree-normalised form"), rows))
    mc_rows = []
    for graph in GRAPHS:
        for mode in ("grid", "located"):
            mc = loc["monte_carlo"][f"{graph}/{mode}"]
            trig = np.asarray(mc["triggers_total"], float)
            gaps = np.asarray([_f(g) for g in mc["min_inter_event"]])
            mc_rows.append((graph, mode, len(trig), fmt(float(np.median(trig))), percent(rate(mc["settled"])),
                            percent(rate(mc["diverged"])), fmt(float(np.median(gaps))),
                            percent(rate(np.asarray(mc["resolution_limited_total"]) > 0)),
                            percent(rate(mc["zeno_suspected"]))))
        g = np.asarray(loc["monte_carlo"][f"{graph}/grid"]["triggers_total"], float)
        lo = np.asarray(loc["monte_carlo"][f"{graph}/located"]["triggers_total"], float)
        mc_rows.append((graph, "located - grid (paired)", len(g), fmt(float(np.median(lo - g))), "", "", "", "", ""))
    mc_table = table(("graph", "events", "draws", "median broadcasts", "settled", "diverged", "median smallest gap [s]",
                      "has a gap < dt", "cap reached"), mc_rows)
    lines, verdict = _located_zeno_verdict(m)
    draws = len(loc["monte_carlo"][f"{GRAPHS[0]}/located"]["triggers_total"])
    return f"""With `events="located"` each trigger is located in continuous time inside the grid step (at
most {cap} located events per grid step and scenario; at the cap the rest of the step falls back
to the grid rule and the run is flagged `zeno_suspected`). On the grid a broadcast can follow
the previous one no sooner than dt later, so gaps below dt, and any accumulation, are invisible
there; located, the smallest gap is a true time. Same initial states, grid and located
runs both over T = {fmt(loc['T'])} s (shorter than the paper's horizon: a located step costs
what its events cost), dt = {fmt(s['dt'])} s, float64.

The paper's example:

{example}

The rho grid (the paper's Fig. VAR-R):

{chr(10).join(rho_tables)}

The adaptive ETM (held reading) over the first {draws} Monte Carlo draws, both modes on the
same draws:

{mc_table}

**Zeno, from located inter-event times.** {verdict}.

{chr(10).join('- ' + line for line in lines)}

Where the modes differ: the grid's counts of rules whose continuous-time gaps fall below dt
(one-step gaps on the grid) measure dt, not the rule; located counts do not depend on dt (up to
the cap). The grid verdict on Zeno behaviour above rests on gap ratios down to dt; the located
one on the gaps themselves and on the cap."""


def _conditioning_section(m):
    rows_in = m.get("conditioning") or []
    if not rows_in:
        return "Not run."
    rows = [(r["ulps"], r["events"], fmt(r["T"]), r["count_seed"], f"{r['count_min']} - {r['count_max']}",
             fmt(r["count_std"]), f"{100 * _f(r['spread_relative']):.2f} %", r["distinct_counts"],
             fmt(_f(r["state_diff_max"]), 2)) for r in rows_in if _f(r["T"]) in (1.0, 3.0, 10.0)]
    copies = rows_in[0]["copies"]
    return f"""How much a count means: the relative baseline (rho = 0.1, a rule that chatters) on G1, seed
{m['setting']['seed']}, float64, dt = {fmt(m['setting']['dt'])} s, in {copies} copies whose initial positions
and velocities differ by -k, 0 or +k units in the last place (copy 0 unmoved); counts at T = 1, 3
and 10 s from one run each (`python -m benchmarks.conditioning` writes every second).

{table(("k [ulp]", "events", "T [s]", "count, unmoved", "count range", "std", "(max - min) / median", "distinct counts", "max state difference"), rows)}"""


def _sensitivity_section(m):
    rows = []
    for graph in GRAPHS:
        for r in m["sensitivity"][graph]:
            rows.append((graph, fmt(r["c0"]), fmt(r["d0"]), fmt(r["final_error"]), fmt(r["settled"]),
                         fmt(sum(r["triggers"])), fmt(max(abs(c) for c in r["c"]), 2)))
    return table(("graph", "c_i(0)", "d_i(0)", "e(T)", "settled", "broadcasts (all)",
                   "max_i |c_i(T)|"), rows)


def _lmi_section(m):
    t = m["lmi"]
    pc = t["pendulum_constants"]
    rows = [(g, fmt(e["lambda_min_H"], 4), fmt(e["kappa"], 4), fmt(e["A11_max_eig"], 4), fmt(e["A22"], 4),
             fmt(e["A33"], 5), fmt(e["lambda_max"], 5), fmt(e["lambda_max_pendulum_constants"], 5))
            for g, e in t["graphs"].items()]
    point = table(("graph", "lambda_min(H)", "kappa", "lambda_max(A11)", "A22", "A33",
                    "lambda_max(Pi)", f"lambda_max(Pi), varsigma = {fmt(pc['varsigma'])}, rho = {fmt(pc['rho'])}"),
                   rows)
    rows = []
    for g, e in t["graphs"].items():
        for name, r in e["search"].items():
            p = r["params"]
            shown = ", ".join(
                f"{k} = {fmt(p[k], 4)}" if not isinstance(p[k], list) else
                f"{k} = diag({', '.join(fmt(x, 3) for x in p[k])})"
                for k in ("mu", "varpi", "eta", "omega", "c_hat", "delta_d", "alpha", "beta", "gamma"))
            rows.append((g, name, fmt(r["lambda_max"], 4), "yes" if r["success"] else "no",
                         f"{r['starts_feasible']}/{r['starts']}", shown))
    search = table(("graph", "variant", "best lambda_max(Pi)", "Pi < 0", "starts feasible",
                     "parameters at the best point"), rows)
    return point, search


def _open_loop_text(m):
    seed = m["seed_runs"]
    s = m["setting"]
    lines = []
    for g in GRAPHS:
        open_e = seed[f"{g}/open_loop"]["final_error"]
        ada = seed[f"{g}/adaptive_held"]
        settle = ", ".join(
            f"{f.replace('_', '-')} rho = {fmt(r)}: " + (
                f"settles at t = {fmt(seed[f'{g}/baseline_{f}_{r:g}']['settling_time'], 3)} s"
                if seed[f"{g}/baseline_{f}_{r:g}"]["settled"] else "does not settle")
            for f, r in s["mc_baselines"])
        lines.append(f"- {g}: e(T) = {fmt(ada['final_error'])} with the adaptive ETM (held), "
                     f"{fmt(open_e)} with no control at all (ratio {fmt(ada['final_error'] / open_e, 3)}); "
                     f"baseline {settle}; the adaptive ETM's c_i(T) are at most "
                     f"{fmt(max(abs(c) for c in ada['c']), 2)} and its |d_i(T)| reach "
                     f"{fmt(max(abs(d) for d in ada['d']), 3)}.")
    text = [
        "The open loop is the pendulum with no control at all. It is damped (time constant about "
        "20 s), so its error falls too (Fig. 8):", "", *lines]
    if any(seed[f"{g}/adaptive_{r}"]["settled"] for g in GRAPHS for r in READINGS):
        return "\n".join(text)
    return "\n".join(text + [
        "",
        "Why the adaptive ETM does not act: with w_i near its quasi-steady value "
        "-(beta/gamma) c_i q_i, the second term of c_i' is about -delta (beta^2 - alpha^2)/gamma "
        f"c_i q_i^2 = -{fmt(13.67 * 899 / 35, 4)} c_i q_i^2 at the paper's gains, so c_i decays at a "
        "rate of hundreds per second while q_i is of order one (Fig. 4); meanwhile d_i' = -xi_i "
        "q_i^2 < 0 drives d_i through 0 and |d_i| to large values (Fig. 7), so the trigger "
        "(xhat_i - x_i)^2 >= |d_i| q_i^2 rarely fires again (Fig. 5). With c_i near 0 the control "
        "is near 0: the closed loop is nearly the open loop.",
    ])


def _baseline_chatter_text(m):
    """How the baseline's counts scale with dt where it settles (chattering near consensus)."""
    s = m["setting"]
    parts = []
    for form in FORMS:
        ratios = []
        for g in GRAPHS:
            grids = [m["rho_grid"][f"{g}/{form}/{d:g}"]["runs"] for d in s["dts"]]
            for i in range(len(grids[0])):
                runs = [grid[i] for grid in grids]
                if all(r["settled"] for r in runs):
                    ratios += [b["triggers"][0] / a["triggers"][0] for a, b in zip(runs, runs[1:])]
        if ratios:
            parts.append(f"{form.replace('_', '-')} form: R(dt/2) / R(dt) from {fmt(min(ratios), 3)} "
                         f"to {fmt(max(ratios), 3)} over the {len(ratios)} grid pairs where it settles")
    if not parts:
        return ""
    return ("The baseline (our reconstruction) chatters instead: once the error is small its "
            "relative threshold is met at almost every step (one-step gaps in the table of the "
            "paper's example), so its counts scale like 1/dt: " + "; ".join(parts) + ".")


def _search_text(m):
    t = m["lmi"]["graphs"]
    seed = {g: t[g]["search"]["paper's constants, paper's gains"] for g in GRAPHS}
    pend = {g: min(t[g]["search"][k]["lambda_max"] for k in t[g]["search"] if k.startswith("pendulum"))
            for g in GRAPHS}
    varpi = m["parameters"]["lmi_paper_point"]["varpi"]
    out = []
    if all(r["success"] for r in seed.values()):
        out.append(
            "With the paper's varsigma and rho the search finds Pi < 0 for the paper's gains on both "
            f"graphs (best lambda_max {', '.join(fmt(seed[g]['lambda_max'], 4) for g in GRAPHS)}), "
            f"close to the bound -varpi = {fmt(-varpi)} that the (2,2) block sets: with these "
            "constants the paper's claim of feasibility survives, its printed point does not.")
    else:
        out.append("With the paper's varsigma and rho the search found no point with Pi < 0 for the "
                   "paper's gains (a local search that fails proves nothing).")
    out.append(
        f"With the pendulum's constants the best lambda_max stays positive ({', '.join(fmt(pend[g], 4) for g in GRAPHS)}), "
        "as the algebra says it must, even with alpha, beta, gamma free. eta = delta varpi is the "
        "tie the proof imposes (\"let eta/varpi = delta\"), with the simulation's delta = 13.67.")
    return " ".join(out)


def _sensitivity_text(m):
    seed = m["seed_runs"]
    parts = []
    for g in GRAPHS:
        rows = m["sensitivity"][g]
        open_e = seed[f"{g}/open_loop"]["final_error"]
        ratios = [r["final_error"] / open_e for r in rows]
        settled = sum(r["settled"] for r in rows)
        parts.append(f"{g}: {settled} of {len(rows)} settings settle; e(T)/e_open(T) from "
                     f"{fmt(min(ratios), 3)} to {fmt(max(ratios), 3)}")
    return ("The unstated initial values do not rescue consensus (" if not any(
        r["settled"] for g in GRAPHS for r in m["sensitivity"][g]) else
        "Some unstated initial values change the outcome (") + "; ".join(parts) + ")."


def _readings_text(m, cl):
    split = [c.claim for c in cl if "held:" in c.verdict or "relative:" in c.verdict]
    positive = {g: _positive_gain_rates(m, g) for g in GRAPHS}
    dt = m["setting"]["dt"]
    diverged = {}
    for form in FORMS:
        grid = [m["rho_grid"][f"{g}/{form}/{dt:g}"] for g in GRAPHS]
        rhos = sorted({r for gr in grid for r, run in zip(gr["rho"], gr["runs"]) if run["diverged"]})
        diverged[form] = f"diverges (the paper's example) at rho = {', '.join(fmt(r) for r in rhos)}" if rhos \
            else "never diverges on the grid"
    return "\n".join([
        "- `AdaptiveETM(gain_error=\"held\")` (x~_i = xhat_i - x_0, the paper's own definition) and "
        "`\"current\"` (x_i - x_0): every adaptive row above shows both. "
        + ("They give different verdicts on: " + "; ".join(split) + "." if split else
           "They differ in detail (e.g. how often all c_i(T) stay positive: "
           + ", ".join(f"{g} {percent(positive[g]['held'])} held vs {percent(positive[g]['current'])} current"
                       for g in GRAPHS) + ") but in no verdict."),
        "- The baseline's `form=\"relative\"` and `\"degree_normalised\"`: both are in the rho grid, "
        f"the paper's example and the Monte Carlo above. The relative form {diverged['relative']}; "
        f"the degree-normalised form {diverged['degree_normalised']} (Fig. 6).",
    ])


def _positive_gain_rates(m, graph):
    """The share of replicates whose c_i(T) are all positive, per reading."""
    return {r: rate(np.all(floats(runs_of(m, graph, f"adaptive_{r}")["c_final"]) > 0, axis=1))
            for r in READINGS}


def render(m, figure_names) -> str:
    s = m["setting"]
    cl = claims(m)
    verdict_table = table(("#", "claim of the paper", "what we measured", "verdict", "why"),
                           [(i + 1, c.claim, c.measured, f"**{c.verdict}**", c.why) for i, c in enumerate(cl)])
    mc_main, mc_halving = _mc_section(m)
    lmi_point, lmi_search = _lmi_section(m)
    burst = burst_analysis(m)
    figures = "\n\n".join(f"![{n}]({n})\n\n*{FIGURE_CAPTIONS.get(n, n)}*" for n in sorted(
        figure_names, key=lambda n: int(n.split("_")[0][3:]) if n[3:4].isdigit() else 99))
    timings = m.get("timings", {})
    timing_text = ", ".join(f"{k}: {v:.0f} s" for k, v in timings.items())
    pc = m["lmi"]["pendulum_constants"]
    b = m["burst"]
    burst_rows = [(fmt(r["dt"]), r["events"], fmt(r["min_gap"]),
                   ", ".join(fmt(x, 3) for x in r.get("ratios", [])) or "-",
                   fmt(r.get("predicted_in"), 3)) for r in burst["runs"]]

    return f"""# Paper reproduction: Li, Qiu, Zhao, "A fully distributed event-triggered communication strategy for second-order multi-agent systems consensus"

Generated by `python -m benchmarks.paper` (this folder is its default output; {timing_text}).
The models are those of `docs/model.md` as implemented in `etc_jax`; every modelling choice is
listed in the project README ("Modelling choices"). `measurements.json` in this folder holds
the numbers (the Monte Carlo ones as the summaries below; per-replicate arrays are not kept).

## Setting

{_setting_section(m)}

## Verdicts

{verdict_table}

How verdicts are decided:

{verdict_rules()}

## Figures

{figures}

## The paper's example, seed {s['seed']}

{_seed_section(m)}

{_open_loop_text(m)}

## Zeno behaviour

Broadcasts when dt is halved (the paper's example):

{_dt_section(m)}

A burst of events accumulates (Fig. 9). An agent fires when (xhat_i - x_i)^2 >= |d_i| q_i^2. For
an agent without a leader link, q_i = L_ii xhat_i - sum_j w_ij xhat_j is constant between its own
broadcasts while its neighbours are silent. If x_i moves at speed s through the point where q_i
would vanish, a broadcast at distance s tau before that point gives q_i = L_ii s tau, and the
next broadcast comes when s tau' = sqrt|d_i| L_ii s tau: the gaps shrink by the factor
1 - L_ii sqrt|d_i| (and grow by 1 + L_ii sqrt|d_i| after the crossing). For L_ii sqrt|d_i| < 1
the event times converge to the crossing time: infinitely many events in finite time, which is
Zeno behaviour. Theorem 2's proof assumes the threshold |d_i| q_i^2 stays above a positive
constant "before consensus", but q_i passes through 0 long before consensus. G2, agent
{burst['agent'] + 1} (L_ii + k_i = {fmt(b['degree_plus_pinning'])}), first {fmt(b['window'])} s:

{table(("dt [s]", "events in the window", "min gap [s]", f"measured gap ratios (gaps >= {RESOLVED_STEPS} dt)", "predicted 1 - L_ii sqrt|d_i|"), burst_rows)}

On the grid the burst is cut off at the grid step, so the number of events grows only slowly as
dt shrinks; the grid cannot show the accumulation itself, the gap ratios can.

{_baseline_chatter_text(m)}

## Broadcasts: adaptive ETM against the baseline

{_rho_section(m)}

## Monte Carlo

{s['replicates']} initial states per graph (uniform in [-1, 1], replicate r from
`fold_in(key({s['seed']}), r)`), float64, T = {fmt(s['T'])} s, dt = {fmt(s['dt'])} s. Rates with
95 % Wilson intervals. "has a one-step gap": some agent broadcast at two consecutive grid times.

{mc_main}

Zeno check over the first {s['halving_replicates']} replicates: median broadcasts (all agents)
and the share of replicates with a one-step gap, per dt:

{mc_halving}

## Located events beside the grid

{_located_section(m)}

## Conditioning of the counts

{_conditioning_section(m)}

## Theorem 1: is Pi < 0?

Pi is built by `etc_jax.theory.lmi.pi_matrix` from the printed blocks of eq. (5-a) (scalars times I_N;
"*" the transpose of the mirrored block; a diagonal block that is not symmetric replaced by its
symmetric part, which leaves the quadratic form unchanged). The construction was checked
against the printed blocks twice and against an entry-by-entry hand computation on two agents
(`tests/test_lmi.py`).

At the paper's point:

{lmi_point}

The algebra. A symmetric matrix is negative definite only if each diagonal entry is negative,
and only if each diagonal block is.

- kappa = max{{rho (varpi + eta/2 + alpha/(2 beta)), eta/2, alpha/(2 beta)}} >= eta/2 > 0 enters
  the three diagonal blocks of Pi_11. At the paper's point kappa = eta/2 = 10.25, and with the
  paper's C_hat = H^-1/20 the (1,1) block is A11 = (kappa + varpi (alpha - beta)/20) I -
  omega Delta_D H^2 = 8.075 I - 20 H^2, with eigenvalues 8.075 - 20 lambda_i(H)^2: positive for
  lambda_min(H) < 0.635, and lambda_min(H) is {fmt(m['lmi']['graphs']['G1']['lambda_min_H'], 3)} on G1,
  {fmt(m['lmi']['graphs']['G2']['lambda_min_H'], 3)} on G2. So the paper's point is not feasible on
  either graph. (C_hat = H^-1/20 is not diagonal, though the proof defines C_hat =
  diag(c_hat_i).)
- The (2,2) block is (-varpi + varsigma eta + kappa) I. With kappa >= eta/2 it is at least
  -varpi + (varsigma + 1/2) eta: the paper's varsigma = -0.5 is exactly where the eta terms
  cancel, leaving -varpi, so lambda_max(Pi) >= -varpi (= -1.5 at varpi = 1.5) whatever the other
  parameters. The (3,3) block (alpha^2 eta / beta - gamma eta + kappa) I needs
  gamma - alpha^2/beta > 1/2 when kappa = eta/2; the paper's gains satisfy it.
- But varsigma and rho are not free: Assumption 1 asks f(x, v) <= varsigma v + f(x) and a
  Lipschitz constant rho >= 0 of f(x). For the pendulum f(x, v) = -(g/l) sin x - (k/m) v the only
  varsigma that works for both signs of v is -k/m = {fmt(pc['varsigma'])}, and the smallest
  Lipschitz constant of (g/l) sin x is g/l = {fmt(pc['rho'])}. Then kappa >= rho (varpi + eta/2 +
  alpha/(2 beta)) and the (2,2) entry is at least (rho - 1) varpi + (varsigma + rho/2) eta +
  rho alpha/(2 beta) = {fmt(pc['rho'] - 1, 4)} varpi + {fmt(pc['varsigma'] + pc['rho'] / 2, 4)} eta
  + ... > 0 for every positive varpi, eta, alpha, beta: **no choice of Lyapunov parameters or of
  gains makes Pi negative definite for the paper's own example.** It would take at least
  varsigma < -rho/2, i.e. a damping k/m above {fmt(pc['rho'] / 2, 3)} (the example's is {fmt(-pc['varsigma'])}).

The search (Adam on a log-sum-exp bound of lambda_max, over positive parameters; varpi fixed
at 1.5 because Pi is positively homogeneous in (mu, varpi, eta, omega) and varpi only sets the
scale; C_hat and Delta_D positive diagonal; start 0 is the paper's point, the others random):

{lmi_search}

{_search_text(m)}

## Unstated initial values

The paper gives no c_i(0), d_i(0), w_i(0); we fix c_i(0) = 1, d_i(0) = 0.1,
w_i(0) = 0. A grid of c_i(0) and d_i(0) (held reading, paper's example):

{_sensitivity_section(m)}

{_sensitivity_text(m)}

## Interpretation choices shown both ways

{_readings_text(m, cl)}
"""
