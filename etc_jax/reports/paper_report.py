"""The seed's claims, their verdicts, and the text of REPORT.md.

Input: the measurements of `python -m benchmarks.paper` (plain dicts, lists and
numbers); output: Markdown. Nothing is simulated here. Every verdict comes from
a stated rule on measured numbers (see `verdict_rules`), so a rerun with other
settings gives verdicts that follow its own numbers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .figures import mechanism_label
from .stats import rate

__all__ = ["Claim", "claims", "render", "burst_analysis", "monte_carlo_summary", "VERDICTS"]

VERDICTS = ("holds", "does not hold", "cannot be decided")
GRAPHS = ("G1", "G2")
READINGS = ("held", "current")
FORMS = ("relative", "degree_normalised")
# A Monte Carlo claim holds when the 95 % interval of its rate lies above this,
# and does not hold when it lies below 1 minus this.
CLEAR_RATE = 0.95
# Measured inter-event gap ratios must be this close (relatively) to the predicted
# geometric factor to count as the accumulation the analysis predicts.
RATIO_TOLERANCE = 0.2
RESOLVED_STEPS = 8
AHEAD_OF_OPEN_LOOP = 0.1  # "well ahead": e(T) below this fraction of the open loop's e(T)


class Claim(NamedTuple):
    claim: str  # what the seed says
    measured: str  # what we measured (Markdown, <br> between lines)
    verdict: str  # one of VERDICTS, or one per reading when the readings differ
    why: str


# -- formatting ---------------------------------------------------------------------------


def _f(x, digits=3):
    """A number for a table: inf, n/a for NaN, integers as such, else `digits` significant."""
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == int(x) and abs(x) < 1e7:
        return str(int(x))
    return f"{x:.{digits}g}"


def _table(header, rows):
    """A Markdown table; a "|" inside a cell (as in |d_i|) is escaped."""

    def cell(c):
        return str(c).replace("|", "\\|")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _pct(r):
    return f"{100 * r.value:.1f} % [{100 * r.low:.1f}, {100 * r.high:.1f}]"


def _combine(verdicts: dict) -> str:
    """One verdict if every reading agrees, else one per reading."""
    values = set(verdicts.values())
    if len(values) == 1:
        return values.pop()
    return "; ".join(f"{k}: {v}" for k, v in verdicts.items())


# -- derived quantities ---------------------------------------------------------------------


def _mc(m, graph, key):
    return m["monte_carlo"][f"{graph}/{key}"]


def _arr(values):
    return np.asarray(values, dtype=float)


def consensus(m, graph, key):
    """Consensus rate (settled within T at the tolerance) and the open-loop comparison."""
    runs = _mc(m, graph, key)
    open_e = _arr(_mc(m, graph, "open_loop")["final_error"])
    e = _arr(runs["final_error"])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = e / open_e
    return {
        "rate": rate(runs["settled"]),
        "diverged": rate(runs["diverged"]),
        "ahead": rate(ratio < AHEAD_OF_OPEN_LOOP),
        "median_ratio": float(np.median(ratio)),
        "median_error": float(np.median(e)),
    }


def monte_carlo_summary(m) -> dict:
    """The Monte Carlo rates and medians the report uses, per graph and mechanism."""
    out = {}
    for key, runs in m["monte_carlo"].items():
        graph, mech = key.split("/", 1)
        entry = {
            "replicates": len(runs["settled"]),
            "consensus": list(rate(runs["settled"])),
            "diverged": list(rate(runs["diverged"])),
            "median_final_error": float(np.median(_arr(runs["final_error"]))),
            "median_broadcasts": float(np.median(_arr(runs["triggers_total"]))),
            "has_one_step_gap": list(rate(_arr(runs["resolution_limited_total"]) > 0)),
        }
        if "/dt=" not in mech and mech != "open_loop":
            c = consensus(m, graph, mech)
            entry["median_error_over_open_loop"] = c["median_ratio"]
            entry["well_ahead_of_open_loop"] = list(c["ahead"])
        if "c_final" in runs:
            cf = _arr(runs["c_final"])
            entry["all_c_positive"] = list(rate(np.all(cf > 0, axis=1)))
            entry["median_max_abs_c_final"] = float(np.median(np.abs(cf).max(axis=1)))
        out[key] = entry
    return out


def burst_analysis(m):
    """Does the G2 burst accumulate geometrically, as the analysis predicts?

    Agent i fires when (xhat_i - x_i)^2 >= |d_i| q_i^2. For an uninformed agent
    q_i = L_ii xhat_i - sum_j w_ij xhat_j stays fixed between its own broadcasts
    (while its neighbours are silent), so if x_i crosses the point g where q_i
    would vanish, at speed s, a broadcast at distance s * tau from the crossing is
    followed by the next one after L_ii sqrt|d_i| tau: the gaps shrink by the
    factor 1 - L_ii sqrt|d_i| and, when that is in (0, 1), accumulate at the
    crossing (infinitely many events in finite time); past it they grow by
    1 + L_ii sqrt|d_i|. (L_ii + k_i for an informed agent, whose q_i also moves
    with x_0.)
    """
    b = m["burst"]
    agent, a_ii = b["agent"], b["degree_plus_pinning"]
    out = {"agent": agent, "runs": []}
    for run in b["runs"].values():
        times = np.asarray(run["times"][agent])
        gaps = np.diff(times)
        d = run["d_at_events"][agent]
        entry = {"dt": run["dt"], "events": len(times), "min_gap": float(gaps.min()) if gaps.size else math.inf}
        if gaps.size >= 2 and len(d) >= 2:
            factor = a_ii * math.sqrt(abs(d[1]))
            i = int(np.argmin(gaps))
            shrinking = gaps[: i + 1]
            ratios = shrinking[1:] / shrinking[:-1]
            # Only gaps of several grid steps: a gap of k steps carries a rounding error ~ 1/k.
            resolved = shrinking[1:] >= RESOLVED_STEPS * run["dt"]
            entry.update(predicted_in=1 - factor, predicted_out=1 + factor,
                         ratios=ratios[resolved].tolist())
        out["runs"].append(entry)
    finest = out["runs"][-1]
    predicted = finest.get("predicted_in")
    ratios = np.asarray(finest.get("ratios", []))
    out["predicted_in"] = predicted
    out["accumulates"] = bool(
        predicted is not None and 0 < predicted < 1 and ratios.size >= 3
        and np.all(np.abs(ratios / predicted - 1) <= RATIO_TOLERANCE)
        and all(math.isclose(r["min_gap"], r["dt"], rel_tol=1e-6) for r in out["runs"])
    )
    return out


def rho_trend(runs):
    """Counts of agent 1 over the rho grid: (increases among converging runs, diverged rhos)."""
    counts = [r["triggers"][0] for r in runs]
    diverged = [r["diverged"] for r in runs]
    kept = [c for c, dv in zip(counts, diverged) if not dv]
    increases = sum(1 for a, b in zip(kept, kept[1:]) if b > a)
    return counts, diverged, increases


# -- the claims -------------------------------------------------------------------------------


def claims(m) -> list[Claim]:
    s = m["setting"]
    T, dt = s["T"], s["dt"]
    seed = m["seed_runs"]
    out = []

    # 1, 2. Consensus on each graph, without retuning.
    for graph, said in (("G1", "Consensus of positions and velocities under G1 (Figs. 1-3)"),
                        ("G2", "Consensus under G2 without retuning the parameters (Figs. 1-2)")):
        verdicts, lines = {}, []
        open_e = seed[f"{graph}/open_loop"]["final_error"]
        for r in READINGS:
            run = seed[f"{graph}/adaptive_{r}"]
            c = consensus(m, graph, f"adaptive_{r}")
            lines.append(
                f"{r}: seed run e({T:g}) = {_f(run['final_error'])} (open loop {_f(open_e)}), "
                f"settled: {_f(run['settled'])}; MC consensus {_pct(c['rate'])}, "
                f"median e(T)/e_open(T) = {_f(c['median_ratio'])}")
            if run["settled"] and c["rate"].low >= CLEAR_RATE:
                verdicts[r] = "holds"
            elif not run["settled"] and c["rate"].high <= 1 - CLEAR_RATE:
                verdicts[r] = "does not hold"
            else:
                verdicts[r] = "cannot be decided"
        ratios = [consensus(m, graph, f"adaptive_{r}")["median_ratio"] for r in READINGS]
        why = (f"its error decays about as the uncontrolled pendulum's does (median e(T)/e_open(T) "
               f"{' and '.join(_f(x, 2) for x in ratios)})"
               if set(verdicts.values()) == {"does not hold"} else
               f"consensus = e(t) <= {m['parameters']['tolerance']:g} from some t on, up to T")
        out.append(Claim(said, "<br>".join(lines), _combine(verdicts), why))

    # 3. The coupling gains converge to proper values.
    verdicts, lines, fell = {}, [], []
    for r in READINGS:
        run = seed[f"G1/adaptive_{r}"]
        fell.append(run["c_below_0.1_from"])
        c_final = np.asarray(run["c"])
        parts = [f"{r}: G1 seed run: max_i |c_i| < 0.1 from t = {_f(run['c_below_0.1_from'])} s on; "
                 f"c(T) in [{_f(c_final.min())}, {_f(c_final.max())}]"]
        no_consensus = True
        for graph in GRAPHS:
            runs = _mc(m, graph, f"adaptive_{r}")
            cf = _arr(runs["c_final"])
            positive = rate(np.all(cf > 0, axis=1))
            parts.append(f"MC {graph}: all c_i(T) > 0 in {_pct(positive)}, median max_i |c_i(T)| = "
                         f"{_f(np.median(np.abs(cf).max(axis=1)))}")
            no_consensus &= consensus(m, graph, f"adaptive_{r}")["rate"].high <= 1 - CLEAR_RATE
        lines.append("; ".join(parts))
        if no_consensus:
            verdicts[r] = "does not hold"
        else:
            ok = all(consensus(m, g, f"adaptive_{r}")["rate"].low >= CLEAR_RATE
                     and rate(np.all(_arr(_mc(m, g, f"adaptive_{r}")["c_final"]) > 0, axis=1)).low >= CLEAR_RATE
                     for g in GRAPHS)
            verdicts[r] = "holds" if ok else "cannot be decided"
    out.append(Claim(
        "The gains c_i converge adaptively to proper values (Fig. 4)", "<br>".join(lines),
        _combine(verdicts),
        f"the c_i fall from c_i(0) = 1 below 0.1 within {_f(max(fell), 2)} s (G1, seed run) "
        "and hover near 0: gains that give no consensus are not proper"
        if set(verdicts.values()) == {"does not hold"} else
        "proper = positive and giving consensus"))

    # 4. No Zeno behaviour.
    burst = burst_analysis(m)
    lines = []
    for graph in GRAPHS:
        for r in READINGS:
            per_dt = [m["adaptive_dt"][f"{graph}/{r}/{d:g}"] for d in s["dts"]]
            lines.append(
                f"{graph} {r}: broadcasts {' / '.join(_f(sum(p['triggers'])) for p in per_dt)}, "
                f"min gap {' / '.join(_f(p['min_inter_event']) for p in per_dt)} s, "
                f"one-step gaps {' / '.join(_f(sum(p['resolution_limited'])) for p in per_dt)} "
                f"(dt = {' / '.join(_f(d) for d in s['dts'])} s)")
    for graph in GRAPHS:
        rl = rate(_arr(_mc(m, graph, "adaptive_held")["resolution_limited_total"]) > 0)
        lines.append(f"MC {graph} (held): replicates with a one-step gap: {_pct(rl)}")
    if burst["predicted_in"] is not None:
        finest = burst["runs"][-1]
        lines.append(
            f"G2 agent {burst['agent'] + 1}: gaps shrink by {', '.join(_f(x, 2) for x in finest['ratios'])} "
            f"per event (predicted {_f(burst['predicted_in'], 3)}); events in the burst window: "
            f"{' / '.join(str(r['events']) for r in burst['runs'])} at dt = "
            f"{' / '.join(_f(r['dt']) for r in burst['runs'])} s")
    if burst["accumulates"]:
        verdict = "does not hold"
        why = ("inter-event gaps shrink geometrically at the rate the analysis predicts, down to the "
               "grid step at every dt: in continuous time the events accumulate (Zeno) where an "
               "agent's held relative error q_i crosses zero, which Theorem 2's proof assumes away")
    else:
        gaps_ok = all(m["adaptive_dt"][f"{g}/{r}/{d:g}"]["min_inter_event"] >= 10 * d
                      for g in GRAPHS for r in READINGS for d in s["dts"])
        verdict = "holds" if gaps_ok else "cannot be decided"
        why = ("every gap is at least 10 grid steps at every dt" if gaps_ok else
               "gaps reach the grid step but no accumulation was resolved")
    out.append(Claim("No Zeno behaviour: inter-event times are bounded below (Theorem 2)",
                     "<br>".join(lines), verdict, why))

    # 5. Fewer broadcasts than the baseline.
    lines, verdicts, per_graph = [], {}, {}
    for graph in GRAPHS:
        ada = {r: sum(seed[f"{graph}/adaptive_{r}"]["triggers"]) for r in READINGS}
        base = ", ".join(f"{sum(seed[f'{graph}/baseline_{f}_{r:g}']['triggers'])} ({f}, rho = {r:g})"
                         for f, r in s["mc_baselines"])
        lines.append(f"{graph} seed run: adaptive {ada['held']} (held) / {ada['current']} (current) "
                     f"broadcasts in all vs baseline {base}")
    for form, rho in s["mc_baselines"]:
        key = f"baseline_{form}_{rho:g}"
        for graph in GRAPHS:
            base_c = consensus(m, graph, key)["rate"]
            less = []
            for r in READINGS:
                fewer = rate(_arr(_mc(m, graph, f"adaptive_{r}")["triggers_total"])
                             < _arr(_mc(m, graph, key)["triggers_total"]))
                less.append(f"{_pct(fewer)} ({r})")
                ada_c = consensus(m, graph, f"adaptive_{r}")["rate"]
                if fewer.low >= CLEAR_RATE and ada_c.low >= CLEAR_RATE:
                    found = "holds"
                elif ada_c.high <= 1 - CLEAR_RATE:
                    found = "does not hold"
                else:
                    found = "cannot be decided"
                per_graph.setdefault(f"{r}, {form}", []).append(found)
            lines.append(f"MC {graph} vs {form} rho = {rho:g}: the adaptive ETM broadcasts less in "
                         f"{' and '.join(less)}; baseline consensus {_pct(base_c)}")
    for form, found in per_graph.items():  # a claim about both graphs: the weakest graph decides
        verdicts[form] = ("does not hold" if "does not hold" in found else
                          "holds" if set(found) == {"holds"} else "cannot be decided")
    out.append(Claim(
        "The adaptive ETM reduces inter-agent broadcasts compared with the constant-threshold ETM "
        "(Figs. 5, 6)", "<br>".join(lines), _combine(verdicts),
        "it broadcasts far less, but reaches no consensus (its thresholds |d_i| keep growing), and "
        "the open loop, with no broadcast at all, ends about as close to the leader" if
        set(verdicts.values()) == {"does not hold"} else "a saving counts only with consensus"))

    # 6. The baseline's R falls as rho grows (our reconstruction of it).
    lines = []
    for graph in GRAPHS:
        for form in FORMS:
            runs = m["rho_grid"][f"{graph}/{form}/{dt:g}"]["runs"]
            rhos = m["rho_grid"][f"{graph}/{form}/{dt:g}"]["rho"]
            counts, diverged, increases = rho_trend(runs)
            div = [_f(r) for r, d in zip(rhos, diverged) if d]
            lines.append(f"{graph} {form}: R = {counts[0]} at rho = {_f(rhos[0])} to {counts[-1]} at "
                         f"rho = {_f(rhos[-1])}, {increases} increase(s) along the grid; diverged at "
                         f"rho = {', '.join(div) if div else 'none'}")
    out.append(Claim(
        "Zhao 2017's rule: broadcasts R of agent 1 fall as rho grows (Fig. 6)", "<br>".join(lines),
        "cannot be decided",
        "the rule's text is not available; these are our reconstruction's numbers, not the reference's"))

    # 7-9. Theorem 1.
    t = m["lmi"]
    lam = {g: t["graphs"][g]["lambda_max"] for g in GRAPHS}
    out.append(Claim(
        "Theorem 1: Pi < 0 for the stated parameters (mu = 2, varpi = 1.5, eta = 20.5, omega = 40, "
        "Delta_D = 0.5 I, varsigma = -0.5, rho = -2, C_hat = H^-1/20)",
        "<br>".join(f"{g}: lambda_max(Pi) = {_f(lam[g], 4)}; A11 has eigenvalue "
                    f"{_f(t['graphs'][g]['A11_max_eig'], 4)} = 8.075 - 20 lambda_min(H)^2" for g in GRAPHS),
        "holds" if all(v < 0 for v in lam.values()) else "does not hold",
        "the (1,1) block kappa I + varpi (alpha - beta) / 20 I - 20 H^2 is not negative definite "
        "when lambda_min(H) < 0.635"))
    name = "seed constants, seed gains"
    found = {g: t["graphs"][g]["search"][name] for g in GRAPHS}
    out.append(Claim(
        "Theorem 1 is feasible for the seed's gains (alpha, beta, gamma = 1, 30, 35), "
        "with its varsigma = -0.5, rho = -2",
        "<br>".join(f"{g}: best lambda_max = {_f(found[g]['lambda_max'], 4)} "
                    f"({found[g]['starts_feasible']}/{found[g]['starts']} starts feasible)" for g in GRAPHS),
        "holds" if all(f["success"] for f in found.values()) else "cannot be decided",
        "other Lyapunov parameters than the seed's make Pi < 0; but these varsigma, rho do not "
        "describe the pendulum (next row)" if all(f["success"] for f in found.values()) else
        "a local search that fails proves nothing"))
    pc = t["pendulum_constants"]
    bound_positive = pc["rho"] >= 1 and pc["varsigma"] + pc["rho"] / 2 > 0
    best = {g: min(t["graphs"][g]["search"][k]["lambda_max"] for k in
                   ("pendulum constants, seed gains", "pendulum constants, gains free")) for g in GRAPHS}
    out.append(Claim(
        "Theorem 1 is feasible for the example's pendulum (Assumption 1: varsigma = -k/m = "
        f"{_f(pc['varsigma'])}, rho = g/l = {_f(pc['rho'])})",
        f"(2,2) entry >= (rho - 1) varpi + (varsigma + rho/2) eta + rho alpha/(2 beta) > 0 for all "
        f"positive parameters and gains<br>search, gains free too: best lambda_max = "
        f"{', '.join(f'{_f(best[g], 4)} ({g})' for g in GRAPHS)}",
        "does not hold" if bound_positive else "cannot be decided",
        "a positive diagonal entry rules out Pi < 0, whatever the Lyapunov parameters and gains"
        if bound_positive else "no algebraic bound applies"))

    # 10. Fully distributed.
    out.append(Claim(
        "Fully distributed: only local information of neighbouring agents is used",
        "c_i' = (beta - alpha)(xhat_i - x_0) q_i + ... contains x_0(t) for every agent, also those with "
        "k_i = 0 (no leader link); whether given parameters satisfy Pi < 0 depends on the spectrum "
        "of H (the seed's point needs lambda_min(H) > 0.635, row 7)",
        "does not hold",
        "read off the equations of paper-notes.md; no simulation can change it"))
    return out


def verdict_rules() -> str:
    return "\n".join([
        f"- Monte Carlo rates come with 95 % Wilson score intervals. A rate-based claim **holds** "
        f"when the seed's run agrees and the interval lies above {CLEAR_RATE:.0%}, **does not "
        f"hold** when the seed's run disagrees and the interval lies below {1 - CLEAR_RATE:.0%}, "
        f"and **cannot be decided** otherwise.",
        "- Consensus: e(t) <= tol from some grid time on, up to T (the simulator's `settled`); the "
        f"open loop is the comparison, and \"well ahead\" means e(T) < {AHEAD_OF_OPEN_LOOP:g} e_open(T) "
        "on the same initial state.",
        "- Zeno: on a grid no event can follow another in less than dt. The claim **does not hold** "
        "when a burst's gaps shrink geometrically at the rate the analysis below predicts (within "
        f"{RATIO_TOLERANCE:.0%}, at least three ratios of gaps of at least {RESOLVED_STEPS} grid steps at the finest dt) and reach the "
        "grid step at every dt; it **holds** when every gap is at least 10 grid steps at every dt.",
        "- Where the two readings of paper-notes.md (`gain_error` held / current; the baseline's "
        "relative / degree-normalised form) give different verdicts, both are shown.",
    ])


# -- the report -------------------------------------------------------------------------------


def _setting_section(m):
    s, p = m["setting"], m["parameters"]
    a, pend = p["adaptive"], p["pendulum"]
    first = s["mc_baselines"][0]
    gains = {g: m["seed_runs"][f"{g}/baseline_{first[0]}_{first[1]:g}"]["gain"] for g in GRAPHS}
    def matrix(rows):
        return "[" + "; ".join(" ".join(_f(x) for x in row) for row in rows) + "]"

    graphs = "; ".join(f"{g}: L = {matrix(p['graphs'][g]['laplacian'])}, k = "
                       f"({', '.join(_f(x) for x in p['graphs'][g]['pinning'])})" for g in GRAPHS)
    rows = [
        ("graphs", "the seed's G1 and G2 (G2 with entry (5,5) = 4: the printed 5 makes row 5 sum "
                   f"to 1); {graphs}"),
        ("self-dynamics", f"damped pendulum f(x, v) = -(g/l) sin x - (k/m) v, g = {_f(pend['g'])}, "
                          f"l = {_f(pend['l'])}, k = {_f(pend['k'])}, m = {_f(pend['m'])}"),
        ("adaptive ETM", f"alpha = {_f(a['alpha'])}, beta = {_f(a['beta'])}, gamma = {_f(a['gamma'])}, "
                         f"delta = {_f(a['delta'], 4)}, xi = ({', '.join(_f(x) for x in a['xi'])}); "
                         f"not in the seed: c_i(0) = {_f(a['c0'])}, d_i(0) = {_f(a['d0'])}, "
                         f"w_i(0) = {_f(a['w0'])}; both readings of x~_i in c_i': held "
                         "(xhat_i - x_0) and current (x_i - x_0)"),
        ("baseline (reconstruction)", "u_i = -a sum_j L_ij (xhat_j + vhat_j) - a k_i ((x_i - x_0) + (v_i - v_0)); "
                                      f"rho_1 = {_f(p['baseline']['position_weight'])} rho, rho_2 = "
                                      f"{_f(p['baseline']['velocity_weight'])} rho; forms relative and "
                                      f"degree-normalised; a = {_f(p['baseline']['margin'])} x 2 (g/l) / "
                                      f"lambda_min(H + H^T) = {_f(gains['G1'], 4)} (G1), {_f(gains['G2'], 4)} (G2)"),
        ("initial states", f"uniform in [-1, 1] for leader and followers; the seed's example uses seed "
                           f"{s['seed']} (`ej.paper_scenario(graph, seed={s['seed']})`, the same state on "
                           "both graphs)"),
        ("simulation", f"T = {_f(s['T'])} s, dt = {_f(s['dt'])} s, classic RK4 with held values constant "
                       f"over a step, float64; Zeno check at dt = {', '.join(_f(d) for d in s['dts'])} s; "
                       f"settling tolerance {_f(p['tolerance'])}, divergence bound {_f(p['divergence_bound'])}"),
        ("rho grid (baseline)", ", ".join(_f(r) for r in s["rho_grid"])),
        ("Monte Carlo", f"{s['replicates']} initial states per graph, replicate r drawn from "
                        f"`jax.random.fold_in(jax.random.key({s['seed']}), r)`; the first "
                        f"{s['halving_replicates']} rerun at dt = {', '.join(_f(d) for d in s['dts'][1:])} s; baselines "
                        f"{', '.join(f'{f} rho = {_f(r)}' for f, r in s['mc_baselines'])}; float64"),
        ("Theorem 1", f"Pi of eq. (5-a) at the seed's point; Adam search, {s['lmi_starts']} starts x "
                      f"{s['lmi_steps']} steps, learning rate 0.05, soft-max temperature "
                      f"{_f(p['lmi_search']['temperature'])}, each parameter within a factor "
                      f"{_f(p['lmi_search']['box'])} of its start"),
    ]
    return _table(("what", "value"), rows)


FIGURE_CAPTIONS = {
    "fig1_positions.png": "Seed Fig. 'Positions': leader (dashed) and followers under G1 and G2.",
    "fig2_velocities.png": "Seed Fig. 'Velocities' under G1 and G2.",
    "fig3_tracking_errors_G1.png": "Seed Fig. '3D' as two panels: x_i - x_0 and v_i - v_0 under G1.",
    "fig4_coupling_gains_G1.png": "Seed Fig. 'C-Gains': c_i(t) under G1, both readings, first seconds and whole run.",
    "fig5_events_G1.png": "Seed Fig. 'Comm': broadcast events per agent under G1, beside the baseline.",
    "fig6_rho_vs_events.png": "Seed Fig. 'VAR-R': rho vs broadcasts R of agent 1 (baseline), the adaptive ETM's R as lines.",
    "fig7_threshold_d1.png": "Seed Fig. 'thre-gains-in2': d_1(t) under G1 and G2.",
    "fig8_error_vs_open_loop.png": "Ours: e(t) of each mechanism against the uncontrolled pendulum.",
    "fig9_event_accumulation_G2.png": "Ours: gaps between broadcasts of one agent in a burst, at three grid steps.",
    "fig10_monte_carlo_final_error.png": "Ours: Monte Carlo e(T) / e_open(T) per mechanism.",
}


def _mc_section(m):
    s = m["setting"]
    keys = [f"adaptive_{r}" for r in READINGS] + [f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]
    rows = []
    for graph in GRAPHS:
        open_runs = _mc(m, graph, "open_loop")
        rows.append((graph, "open loop", _pct(rate(open_runs["settled"])), _pct(rate(open_runs["diverged"])),
                     _f(np.median(_arr(open_runs["final_error"]))), "1", "-", "0", "-", "-"))
        for key in keys:
            runs = _mc(m, graph, key)
            c = consensus(m, graph, key)
            rl = rate(_arr(runs["resolution_limited_total"]) > 0)
            rows.append((graph, mechanism_label(key), _pct(c["rate"]), _pct(c["diverged"]),
                         _f(c["median_error"]), _f(c["median_ratio"]), _pct(c["ahead"]),
                         _f(np.median(_arr(runs["triggers_total"]))), _pct(rl),
                         _f(np.median(_arr(runs["min_inter_event"])))))
    main = _table(("graph", "mechanism", "consensus", "diverged", "median e(T)", "median e(T)/e_open(T)",
                   f"e(T) < {AHEAD_OF_OPEN_LOOP:g} e_open(T)", "median broadcasts (all agents)",
                   "has a one-step gap", "median min gap [s]"), rows)
    rows = []
    for graph in GRAPHS:
        for key in ("adaptive_held",):
            n = s["halving_replicates"]
            cells = []
            for d in s["dts"]:
                runs = _mc(m, graph, key if d == s["dt"] else f"{key}/dt={d:g}")
                tot = _arr(runs["triggers_total"])[:n]
                rl = rate(_arr(runs["resolution_limited_total"])[:n] > 0)
                cells.append(f"{_f(np.median(tot))} ({_pct(rl)})")
            rows.append((graph, mechanism_label(key), *cells))
    halving = _table(("graph", "mechanism", *[f"dt = {_f(d)} s" for d in s["dts"]]), rows)
    return main, halving


def _seed_section(m):
    s = m["setting"]
    rows = []
    for graph in GRAPHS:
        for key in ["open_loop", "adaptive_held", "adaptive_current"] + [
                f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]:
            r = m["seed_runs"][f"{graph}/{key}"]
            rows.append((graph, mechanism_label(key), _f(r["final_error"]), _f(r["settling_time"]),
                         " ".join(str(c) for c in r["triggers"]), _f(r["min_inter_event"]),
                         _f(sum(r["resolution_limited"])), _f(r["control_energy"]),
                         " ".join(_f(c, 2) for c in r["c"]) if "c" in r else "-",
                         " ".join(_f(d, 3) for d in r["d"]) if "d" in r else "-"))
    return _table(("graph", "mechanism", f"e(T)", "settling time [s]", "broadcasts per agent",
                   "min gap [s]", "one-step gaps", "control energy", "c_i(T)", "d_i(T)"), rows)


def _dt_section(m):
    s = m["setting"]
    rows = []
    for graph in GRAPHS:
        for r in READINGS:
            for d in s["dts"]:
                p = m["adaptive_dt"][f"{graph}/{r}/{d:g}"]
                rows.append((graph, r, _f(d), " ".join(str(c) for c in p["triggers"]),
                             _f(p["min_inter_event"]), " ".join(str(c) for c in p["resolution_limited"]),
                             _f(p["final_error"])))
    return _table(("graph", "reading", "dt [s]", "broadcasts per agent", "min gap [s]",
                   "one-step gaps per agent", "e(T)"), rows)


def _rho_section(m):
    s = m["setting"]
    tables = []
    for graph in GRAPHS:
        rows = []
        rhos = m["rho_grid"][f"{graph}/relative/{s['dt']:g}"]["rho"]
        for i, rho in enumerate(rhos):
            cells = [_f(rho)]
            for form in FORMS:
                per_dt = [m["rho_grid"][f"{graph}/{form}/{d:g}"]["runs"][i] for d in s["dts"]]
                state = ("diverged" if per_dt[0]["diverged"] else
                         "settled" if per_dt[0]["settled"] else "not settled")
                cells.append(" / ".join(str(p["triggers"][0]) for p in per_dt) + f" ({state})")
            rows.append(cells)
        tables.append(f"**{graph}** (R of agent 1 at dt = {' / '.join(_f(d) for d in s['dts'])} s; "
                      f"state at dt = {_f(s['dt'])} s)\n\n" +
                      _table(("rho", "relative form", "degree-normalised form"), rows))
    return "\n\n".join(tables)


def _sensitivity_section(m):
    rows = []
    for graph in GRAPHS:
        for r in m["sensitivity"][graph]:
            rows.append((graph, _f(r["c0"]), _f(r["d0"]), _f(r["final_error"]), _f(r["settled"]),
                         _f(sum(r["triggers"])), _f(max(abs(c) for c in r["c"]), 2)))
    return _table(("graph", "c_i(0)", "d_i(0)", "e(T)", "settled", "broadcasts (all)",
                   "max_i |c_i(T)|"), rows)


def _lmi_section(m):
    t = m["lmi"]
    pc = t["pendulum_constants"]
    rows = [(g, _f(e["lambda_min_H"], 4), _f(e["kappa"], 4), _f(e["A11_max_eig"], 4), _f(e["A22"], 4),
             _f(e["A33"], 5), _f(e["lambda_max"], 5), _f(e["lambda_max_pendulum_constants"], 5))
            for g, e in t["graphs"].items()]
    point = _table(("graph", "lambda_min(H)", "kappa", "lambda_max(A11)", "A22", "A33",
                    "lambda_max(Pi)", f"lambda_max(Pi), varsigma = {_f(pc['varsigma'])}, rho = {_f(pc['rho'])}"),
                   rows)
    rows = []
    for g, e in t["graphs"].items():
        for name, r in e["search"].items():
            p = r["params"]
            shown = ", ".join(
                f"{k} = {_f(p[k], 4)}" if not isinstance(p[k], list) else
                f"{k} = diag({', '.join(_f(x, 3) for x in p[k])})"
                for k in ("mu", "varpi", "eta", "omega", "c_hat", "delta_d", "alpha", "beta", "gamma"))
            rows.append((g, name, _f(r["lambda_max"], 4), "yes" if r["success"] else "no",
                         f"{r['starts_feasible']}/{r['starts']}", shown))
    search = _table(("graph", "variant", "best lambda_max(Pi)", "Pi < 0", "starts feasible",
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
            f"{f.replace('_', '-')} rho = {_f(r)}: " + (
                f"settles at t = {_f(seed[f'{g}/baseline_{f}_{r:g}']['settling_time'], 3)} s"
                if seed[f"{g}/baseline_{f}_{r:g}"]["settled"] else "does not settle")
            for f, r in s["mc_baselines"])
        lines.append(f"- {g}: e(T) = {_f(ada['final_error'])} with the adaptive ETM (held), "
                     f"{_f(open_e)} with no control at all (ratio {_f(ada['final_error'] / open_e, 3)}); "
                     f"baseline {settle}; the adaptive ETM's c_i(T) are at most "
                     f"{_f(max(abs(c) for c in ada['c']), 2)} and its |d_i(T)| reach "
                     f"{_f(max(abs(d) for d in ada['d']), 3)}.")
    text = [
        "The open loop is the pendulum with no control at all. It is damped (time constant about "
        "20 s), so its error falls too (Fig. 8):", "", *lines]
    if any(seed[f"{g}/adaptive_{r}"]["settled"] for g in GRAPHS for r in READINGS):
        return "\n".join(text)
    return "\n".join(text + [
        "",
        "Why the adaptive ETM does not act: with w_i near its quasi-steady value "
        "-(beta/gamma) c_i q_i, the second term of c_i' is about -delta (beta^2 - alpha^2)/gamma "
        f"c_i q_i^2 = -{_f(13.67 * 899 / 35, 4)} c_i q_i^2 at the seed's gains, so c_i decays at a "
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
            parts.append(f"{form.replace('_', '-')} form: R(dt/2) / R(dt) from {_f(min(ratios), 3)} "
                         f"to {_f(max(ratios), 3)} over the {len(ratios)} grid pairs where it settles")
    if not parts:
        return ""
    return ("The baseline (our reconstruction) chatters instead: once the error is small its "
            "relative threshold is met at almost every step (one-step gaps in the table of the "
            "seed's example), so its counts scale like 1/dt: " + "; ".join(parts) + ".")


def _search_text(m):
    t = m["lmi"]["graphs"]
    seed = {g: t[g]["search"]["seed constants, seed gains"] for g in GRAPHS}
    pend = {g: min(t[g]["search"][k]["lambda_max"] for k in t[g]["search"] if k.startswith("pendulum"))
            for g in GRAPHS}
    varpi = m["parameters"]["lmi_paper_point"]["varpi"]
    out = []
    if all(r["success"] for r in seed.values()):
        out.append(
            "With the seed's varsigma and rho the search finds Pi < 0 for the seed's gains on both "
            f"graphs (best lambda_max {', '.join(_f(seed[g]['lambda_max'], 4) for g in GRAPHS)}), "
            f"close to the bound -varpi = {_f(-varpi)} that the (2,2) block sets: with these "
            "constants the seed's claim of feasibility survives, its printed point does not.")
    else:
        out.append("With the seed's varsigma and rho the search found no point with Pi < 0 for the "
                   "seed's gains (a local search that fails proves nothing).")
    out.append(
        f"With the pendulum's constants the best lambda_max stays positive ({', '.join(_f(pend[g], 4) for g in GRAPHS)}), "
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
                     f"{_f(min(ratios), 3)} to {_f(max(ratios), 3)}")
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
        diverged[form] = f"diverges (seed's example) at rho = {', '.join(_f(r) for r in rhos)}" if rhos \
            else "never diverges on the grid"
    return "\n".join([
        "- `AdaptiveETM(gain_error=\"held\")` (x~_i = xhat_i - x_0, the seed's own definition) and "
        "`\"current\"` (x_i - x_0): every adaptive row above shows both. "
        + ("They give different verdicts on: " + "; ".join(split) + "." if split else
           "They differ in detail (e.g. how often all c_i(T) stay positive: "
           + ", ".join(f"{g} {_pct(positive[g]['held'])} held vs {_pct(positive[g]['current'])} current"
                       for g in GRAPHS) + ") but in no verdict."),
        "- The baseline's `form=\"relative\"` and `\"degree_normalised\"`: both are in the rho grid, "
        f"the seed's example and the Monte Carlo above. The relative form {diverged['relative']}; "
        f"the degree-normalised form {diverged['degree_normalised']} (Fig. 6).",
    ])


def _positive_gain_rates(m, graph):
    """The share of replicates whose c_i(T) are all positive, per reading."""
    return {r: rate(np.all(_arr(_mc(m, graph, f"adaptive_{r}")["c_final"]) > 0, axis=1))
            for r in READINGS}


def render(m, figure_names) -> str:
    s = m["setting"]
    cl = claims(m)
    verdict_table = _table(("#", "claim of the seed", "what we measured", "verdict", "why"),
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
    burst_rows = [(_f(r["dt"]), r["events"], _f(r["min_gap"]),
                   ", ".join(_f(x, 3) for x in r.get("ratios", [])) or "-",
                   _f(r.get("predicted_in"), 3)) for r in burst["runs"]]

    return f"""# Paper reproduction: Li, Qiu, Zhao, "A fully distributed event-triggered communication strategy for second-order multi-agent systems consensus"

Generated by `python -m benchmarks.paper` (this folder is its default output; {timing_text}).
The models are those of `paper-notes.md` as implemented in `etc_jax`; every modelling choice is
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

## The seed's example, seed {s['seed']}

{_seed_section(m)}

{_open_loop_text(m)}

## Zeno behaviour

Broadcasts when dt is halved (seed's example):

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
{burst['agent'] + 1} (L_ii + k_i = {_f(b['degree_plus_pinning'])}), first {_f(b['window'])} s:

{_table(("dt [s]", "events in the window", "min gap [s]", f"measured gap ratios (gaps >= {RESOLVED_STEPS} dt)", "predicted 1 - L_ii sqrt|d_i|"), burst_rows)}

On the grid the burst is cut off at the grid step, so the number of events grows only slowly as
dt shrinks; the grid cannot show the accumulation itself, the gap ratios can.

{_baseline_chatter_text(m)}

## Broadcasts: adaptive ETM against the baseline

{_rho_section(m)}

## Monte Carlo

{s['replicates']} initial states per graph (uniform in [-1, 1], replicate r from
`fold_in(key({s['seed']}), r)`), float64, T = {_f(s['T'])} s, dt = {_f(s['dt'])} s. Rates with
95 % Wilson intervals. "has a one-step gap": some agent broadcast at two consecutive grid times.

{mc_main}

Zeno check over the first {s['halving_replicates']} replicates: median broadcasts (all agents)
and the share of replicates with a one-step gap, per dt:

{mc_halving}

## Theorem 1: is Pi < 0?

Pi is built by `etc_jax.lmi.pi_matrix` from the printed blocks of eq. (5-a) (scalars times I_N;
"*" the transpose of the mirrored block; a diagonal block that is not symmetric replaced by its
symmetric part, which leaves the quadratic form unchanged). The construction was checked
against the printed blocks twice and against an entry-by-entry hand computation on two agents
(`tests/test_lmi.py`).

At the seed's point:

{lmi_point}

The algebra. A symmetric matrix is negative definite only if each diagonal entry is negative,
and only if each diagonal block is.

- kappa = max{{rho (varpi + eta/2 + alpha/(2 beta)), eta/2, alpha/(2 beta)}} >= eta/2 > 0 enters
  the three diagonal blocks of Pi_11. At the seed's point kappa = eta/2 = 10.25, and with the
  seed's C_hat = H^-1/20 the (1,1) block is A11 = (kappa + varpi (alpha - beta)/20) I -
  omega Delta_D H^2 = 8.075 I - 20 H^2, with eigenvalues 8.075 - 20 lambda_i(H)^2: positive for
  lambda_min(H) < 0.635, and lambda_min(H) is {_f(m['lmi']['graphs']['G1']['lambda_min_H'], 3)} on G1,
  {_f(m['lmi']['graphs']['G2']['lambda_min_H'], 3)} on G2. So the seed's point is not feasible on
  either graph. (C_hat = H^-1/20 is not diagonal, though the proof defines C_hat =
  diag(c_hat_i).)
- The (2,2) block is (-varpi + varsigma eta + kappa) I. With kappa >= eta/2 it is at least
  -varpi + (varsigma + 1/2) eta: the seed's varsigma = -0.5 is exactly where the eta terms
  cancel, leaving -varpi, so lambda_max(Pi) >= -varpi (= -1.5 at varpi = 1.5) whatever the other
  parameters. The (3,3) block (alpha^2 eta / beta - gamma eta + kappa) I needs
  gamma - alpha^2/beta > 1/2 when kappa = eta/2; the seed's gains satisfy it.
- But varsigma and rho are not free: Assumption 1 asks f(x, v) <= varsigma v + f(x) and a
  Lipschitz constant rho >= 0 of f(x). For the pendulum f(x, v) = -(g/l) sin x - (k/m) v the only
  varsigma that works for both signs of v is -k/m = {_f(pc['varsigma'])}, and the smallest
  Lipschitz constant of (g/l) sin x is g/l = {_f(pc['rho'])}. Then kappa >= rho (varpi + eta/2 +
  alpha/(2 beta)) and the (2,2) entry is at least (rho - 1) varpi + (varsigma + rho/2) eta +
  rho alpha/(2 beta) = {_f(pc['rho'] - 1, 4)} varpi + {_f(pc['varsigma'] + pc['rho'] / 2, 4)} eta
  + ... > 0 for every positive varpi, eta, alpha, beta: **no choice of Lyapunov parameters or of
  gains makes Pi negative definite for the seed's own example.** It would take at least
  varsigma < -rho/2, i.e. a damping k/m above {_f(pc['rho'] / 2, 3)} (the example's is {_f(-pc['varsigma'])}).

The search (Adam on a log-sum-exp bound of lambda_max, over positive parameters; varpi fixed
at 1.5 because Pi is positively homogeneous in (mu, varpi, eta, omega) and varpi only sets the
scale; C_hat and Delta_D positive diagonal; start 0 is the seed's point, the others random):

{lmi_search}

{_search_text(m)}

## Unstated initial values

The seed gives no c_i(0), d_i(0), w_i(0); paper-notes.md fixes c_i(0) = 1, d_i(0) = 0.1,
w_i(0) = 0. A grid of c_i(0) and d_i(0) (held reading, seed's example):

{_sensitivity_section(m)}

{_sensitivity_text(m)}

## Interpretation choices shown both ways

{_readings_text(m, cl)}
"""
