"""The paper's claims and their verdicts, from the measurements of `benchmarks.paper`.

Input: plain dicts, lists and numbers; output: `Claim` rows. Nothing is simulated
here. Every verdict comes from a stated rule on measured numbers (see
`verdict_rules`), so a rerun with other settings gives verdicts that follow its
own numbers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .markdown import fmt, percent
from .stats import rate

__all__ = ["Claim", "claims", "verdict_rules", "burst_analysis", "monte_carlo_summary", "consensus",
           "VERDICTS"]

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
    claim: str  # what the paper says
    measured: str  # what we measured (Markdown, <br> between lines)
    verdict: str  # one of VERDICTS, or one per reading when the readings differ
    why: str


def _combine(verdicts: dict) -> str:
    """One verdict if every reading agrees, else one per reading."""
    values = set(verdicts.values())
    if len(values) == 1:
        return values.pop()
    return "; ".join(f"{k}: {v}" for k, v in verdicts.items())


# -- derived quantities ---------------------------------------------------------------------


def runs_of(m, graph, key):
    """The Monte Carlo runs of one graph and mechanism key."""
    return m["monte_carlo"][f"{graph}/{key}"]


def floats(values):
    """A float array (a list of numbers from the measurements)."""
    return np.asarray(values, dtype=float)


def consensus(m, graph, key):
    """Consensus rate (settled within T at the tolerance) and the open-loop comparison."""
    runs = runs_of(m, graph, key)
    open_e = floats(runs_of(m, graph, "open_loop")["final_error"])
    e = floats(runs["final_error"])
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
            "median_final_error": float(np.median(floats(runs["final_error"]))),
            "median_broadcasts": float(np.median(floats(runs["triggers_total"]))),
            "has_one_step_gap": list(rate(floats(runs["resolution_limited_total"]) > 0)),
        }
        if "/dt=" not in mech and mech != "open_loop":
            c = consensus(m, graph, mech)
            entry["median_error_over_open_loop"] = c["median_ratio"]
            entry["well_ahead_of_open_loop"] = list(c["ahead"])
        if "c_final" in runs:
            cf = floats(runs["c_final"])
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
                f"{r}: paper run e({T:g}) = {fmt(run['final_error'])} (open loop {fmt(open_e)}), "
                f"settled: {fmt(run['settled'])}; MC consensus {percent(c['rate'])}, "
                f"median e(T)/e_open(T) = {fmt(c['median_ratio'])}")
            if run["settled"] and c["rate"].low >= CLEAR_RATE:
                verdicts[r] = "holds"
            elif not run["settled"] and c["rate"].high <= 1 - CLEAR_RATE:
                verdicts[r] = "does not hold"
            else:
                verdicts[r] = "cannot be decided"
        ratios = [consensus(m, graph, f"adaptive_{r}")["median_ratio"] for r in READINGS]
        why = (f"its error decays about as the uncontrolled pendulum's does (median e(T)/e_open(T) "
               f"{' and '.join(fmt(x, 2) for x in ratios)})"
               if set(verdicts.values()) == {"does not hold"} else
               f"consensus = e(t) <= {m['parameters']['tolerance']:g} from some t on, up to T")
        out.append(Claim(said, "<br>".join(lines), _combine(verdicts), why))

    # 3. The coupling gains converge to proper values.
    verdicts, lines, fell = {}, [], []
    for r in READINGS:
        run = seed[f"G1/adaptive_{r}"]
        fell.append(run["c_below_0.1_from"])
        c_final = np.asarray(run["c"])
        parts = [f"{r}: G1 paper run: max_i |c_i| < 0.1 from t = {fmt(run['c_below_0.1_from'])} s on; "
                 f"c(T) in [{fmt(c_final.min())}, {fmt(c_final.max())}]"]
        no_consensus = True
        for graph in GRAPHS:
            runs = runs_of(m, graph, f"adaptive_{r}")
            cf = floats(runs["c_final"])
            positive = rate(np.all(cf > 0, axis=1))
            parts.append(f"MC {graph}: all c_i(T) > 0 in {percent(positive)}, median max_i |c_i(T)| = "
                         f"{fmt(np.median(np.abs(cf).max(axis=1)))}")
            no_consensus &= consensus(m, graph, f"adaptive_{r}")["rate"].high <= 1 - CLEAR_RATE
        lines.append("; ".join(parts))
        if no_consensus:
            verdicts[r] = "does not hold"
        else:
            ok = all(consensus(m, g, f"adaptive_{r}")["rate"].low >= CLEAR_RATE
                     and rate(np.all(floats(runs_of(m, g, f"adaptive_{r}")["c_final"]) > 0, axis=1)).low >= CLEAR_RATE
                     for g in GRAPHS)
            verdicts[r] = "holds" if ok else "cannot be decided"
    out.append(Claim(
        "The gains c_i converge adaptively to proper values (Fig. 4)", "<br>".join(lines),
        _combine(verdicts),
        f"the c_i fall from c_i(0) = 1 below 0.1 within {fmt(max(fell), 2)} s (G1, paper run) "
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
                f"{graph} {r}: broadcasts {' / '.join(fmt(sum(p['triggers'])) for p in per_dt)}, "
                f"min gap {' / '.join(fmt(p['min_inter_event']) for p in per_dt)} s, "
                f"one-step gaps {' / '.join(fmt(sum(p['resolution_limited'])) for p in per_dt)} "
                f"(dt = {' / '.join(fmt(d) for d in s['dts'])} s)")
    for graph in GRAPHS:
        rl = rate(floats(runs_of(m, graph, "adaptive_held")["resolution_limited_total"]) > 0)
        lines.append(f"MC {graph} (held): replicates with a one-step gap: {percent(rl)}")
    if burst["predicted_in"] is not None:
        finest = burst["runs"][-1]
        lines.append(
            f"G2 agent {burst['agent'] + 1}: gaps shrink by {', '.join(fmt(x, 2) for x in finest['ratios'])} "
            f"per event (predicted {fmt(burst['predicted_in'], 3)}); events in the burst window: "
            f"{' / '.join(str(r['events']) for r in burst['runs'])} at dt = "
            f"{' / '.join(fmt(r['dt']) for r in burst['runs'])} s")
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
        lines.append(f"{graph} paper run: adaptive {ada['held']} (held) / {ada['current']} (current) "
                     f"broadcasts in all vs baseline {base}")
    for form, rho in s["mc_baselines"]:
        key = f"baseline_{form}_{rho:g}"
        for graph in GRAPHS:
            base_c = consensus(m, graph, key)["rate"]
            less = []
            for r in READINGS:
                fewer = rate(floats(runs_of(m, graph, f"adaptive_{r}")["triggers_total"])
                             < floats(runs_of(m, graph, key)["triggers_total"]))
                less.append(f"{percent(fewer)} ({r})")
                ada_c = consensus(m, graph, f"adaptive_{r}")["rate"]
                if fewer.low >= CLEAR_RATE and ada_c.low >= CLEAR_RATE:
                    found = "holds"
                elif ada_c.high <= 1 - CLEAR_RATE:
                    found = "does not hold"
                else:
                    found = "cannot be decided"
                per_graph.setdefault(f"{r}, {form}", []).append(found)
            lines.append(f"MC {graph} vs {form} rho = {rho:g}: the adaptive ETM broadcasts less in "
                         f"{' and '.join(less)}; baseline consensus {percent(base_c)}")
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
            div = [fmt(r) for r, d in zip(rhos, diverged) if d]
            lines.append(f"{graph} {form}: R = {counts[0]} at rho = {fmt(rhos[0])} to {counts[-1]} at "
                         f"rho = {fmt(rhos[-1])}, {increases} increase(s) along the grid; diverged at "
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
        "<br>".join(f"{g}: lambda_max(Pi) = {fmt(lam[g], 4)}; A11 has eigenvalue "
                    f"{fmt(t['graphs'][g]['A11_max_eig'], 4)} = 8.075 - 20 lambda_min(H)^2" for g in GRAPHS),
        "holds" if all(v < 0 for v in lam.values()) else "does not hold",
        "the (1,1) block kappa I + varpi (alpha - beta) / 20 I - 20 H^2 is not negative definite "
        "when lambda_min(H) < 0.635"))
    name = "paper's constants, paper's gains"
    found = {g: t["graphs"][g]["search"][name] for g in GRAPHS}
    out.append(Claim(
        "Theorem 1 is feasible for the paper's gains (alpha, beta, gamma = 1, 30, 35), "
        "with its varsigma = -0.5, rho = -2",
        "<br>".join(f"{g}: best lambda_max = {fmt(found[g]['lambda_max'], 4)} "
                    f"({found[g]['starts_feasible']}/{found[g]['starts']} starts feasible)" for g in GRAPHS),
        "holds" if all(f["success"] for f in found.values()) else "cannot be decided",
        "other Lyapunov parameters than the paper's make Pi < 0; but these varsigma, rho do not "
        "describe the pendulum (next row)" if all(f["success"] for f in found.values()) else
        "a local search that fails proves nothing"))
    pc = t["pendulum_constants"]
    bound_positive = pc["rho"] >= 1 and pc["varsigma"] + pc["rho"] / 2 > 0
    best = {g: min(t["graphs"][g]["search"][k]["lambda_max"] for k in
                   ("pendulum constants, paper's gains", "pendulum constants, gains free")) for g in GRAPHS}
    out.append(Claim(
        "Theorem 1 is feasible for the example's pendulum (Assumption 1: varsigma = -k/m = "
        f"{fmt(pc['varsigma'])}, rho = g/l = {fmt(pc['rho'])})",
        f"(2,2) entry >= (rho - 1) varpi + (varsigma + rho/2) eta + rho alpha/(2 beta) > 0 for all "
        f"positive parameters and gains<br>search, gains free too: best lambda_max = "
        f"{', '.join(f'{fmt(best[g], 4)} ({g})' for g in GRAPHS)}",
        "does not hold" if bound_positive else "cannot be decided",
        "a positive diagonal entry rules out Pi < 0, whatever the Lyapunov parameters and gains"
        if bound_positive else "no algebraic bound applies"))

    # 10. Fully distributed.
    out.append(Claim(
        "Fully distributed: only local information of neighbouring agents is used",
        "c_i' = (beta - alpha)(xhat_i - x_0) q_i + ... contains x_0(t) for every agent, also those with "
        "k_i = 0 (no leader link); whether given parameters satisfy Pi < 0 depends on the spectrum "
        "of H (the paper's point needs lambda_min(H) > 0.635, row 7)",
        "does not hold",
        "read off the equations of docs/model.md; no simulation can change it"))
    return out


def verdict_rules() -> str:
    return "\n".join([
        f"- Monte Carlo rates come with 95 % Wilson score intervals. A rate-based claim **holds** "
        f"when the paper's run agrees and the interval lies above {CLEAR_RATE:.0%}, **does not "
        f"hold** when the paper's run disagrees and the interval lies below {1 - CLEAR_RATE:.0%}, "
        f"and **cannot be decided** otherwise.",
        "- Consensus: e(t) <= tol from some grid time on, up to T (the simulator's `settled`); the "
        f"open loop is the comparison, and \"well ahead\" means e(T) < {AHEAD_OF_OPEN_LOOP:g} e_open(T) "
        "on the same initial state.",
        "- Zeno: on a grid no event can follow another in less than dt. The claim **does not hold** "
        "when a burst's gaps shrink geometrically at the rate the analysis below predicts (within "
        f"{RATIO_TOLERANCE:.0%}, at least three ratios of gaps of at least {RESOLVED_STEPS} grid steps at the finest dt) and reach the "
        "grid step at every dt; it **holds** when every gap is at least 10 grid steps at every dt.",
        "- Where the two readings of the paper (docs/model.md) (`gain_error` held / current; the baseline's "
        "relative / degree-normalised form) give different verdicts, both are shown.",
    ])
