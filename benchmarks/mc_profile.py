"""Where the Monte Carlo's time goes: compile against run, dense against edge list.

    python -m benchmarks.mc_profile [CONFIG] [--sizes 25,50] [--families erdos_renyi,small_world]
                                    [--mechanisms adaptive] [--batch 1024] [--T 2] [--widths 8,12,16]

For each (topology family, agent count, mechanism) of CONFIG (default
sweeps/monte_carlo.toml) it builds one chunk of `--batch` replicates of that one
family, drawn as the sweep draws them (`etc_jax.sweep.plan.sample_scenarios`,
`build_mechanism`; the sweep itself runs the chunks of the families of one size
and mechanism together, in calls of `chunk` scenarios, `plan.call_key`), and
times `simulate` over `--T` seconds, the first call compiling, then `--runs` more
calls (the fastest kept); once with
the Laplacian as the sweep would hold it (dense or edge list, `prefers_edge_list`)
and once in the other form (as edge lists with each of `--widths` slots, default
the sweep's `edge_list_width`). The layouts are measured side by side in one
process (a ratio under load is meaningful, an absolute time less so). `run_s`
leaves out the binding (`Mechanism.bind`: the spectral gain, an iterative estimate
on the host for edge lists, a fixed cost per call), timed apart as `bind_s`
(`etc_jax.bind_batch`, the binding `simulate` does first); a run
over the config's T costs about bind_s + run_s * T_config / T.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="sweeps/monte_carlo.toml")
    parser.add_argument("--sizes", default="6,12,25,50")
    parser.add_argument("--families", default="erdos_renyi,geometric,small_world,random_tree")
    parser.add_argument("--mechanisms", default="adaptive")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--T", type=float, default=2.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--widths", default=None, help="edge-list slot widths (default: the sweep's)")
    args = parser.parse_args(argv)

    import etc_jax as ej

    ej.use_host_devices()
    ej.use_loop_kernels()
    import jax

    from etc_jax.sweep import load_config
    from etc_jax.sweep.plan import build_mechanism, plan, sample_scenarios
    from etc_jax.problem.topologies import edge_list_width, prefers_edge_list

    config = load_config(args.config)
    sizes = {int(s) for s in args.sizes.split(",")}
    families = set(args.families.split(","))
    labels = set(args.mechanisms.split(","))
    print(f"{'family':12s} {'N':>3s} {'mechanism':12s} {'layout':9s} {'width':>5s} "
          f"{'compile_s':>9s} {'bind_s':>6s} {'run_s':>7s} {'ratio':>6s}  (T = {args.T:g}, B = {args.batch}, "
          f"load {os.getloadavg()[0]:.1f})", flush=True)
    for group in plan(config):
        if (group.agents not in sizes or group.topology.family not in families
                or group.mechanism.label not in labels):
            continue
        replicates = np.arange(args.batch) % config.replicates
        units = np.arange(args.batch)
        point, _, _ = group.unit_indices(units % group.units(config.replicates), config.replicates)
        sc, _ = sample_scenarios(config, group.topology, group.agents, replicates)
        mech, _ = build_mechanism(config, group, point, replicates)
        dense = dataclasses.replace(sc, laplacian=jax.numpy.asarray(sc.laplacian.dense(), sc.dtype)) \
            if sc.is_edge_list else sc
        lap = np.asarray(dense.laplacian)
        degree = int(((lap < 0) & ~np.eye(group.agents, dtype=bool)).sum(axis=2).max())
        widths = [edge_list_width(degree)] if args.widths is None else [int(w) for w in args.widths.split(",")]
        layouts = {"dense": dense, **{f"edges{w}": dense.with_edge_list(width=w) for w in widths}}
        chosen = f"edges{edge_list_width(degree)}" if prefers_edge_list(group.agents, degree) else "dense"

        def call(scenario):
            # The binding as `simulate` runs it first (`etc_jax.bind_batch`), timed on
            # its own, then left out of the whole call's time.
            t0 = time.perf_counter()
            jax.block_until_ready(ej.bind_batch(scenario, mech))
            bind_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            jax.block_until_ready(ej.simulate(scenario, mech, T=args.T, dt=group.dt, tol=config.tol))
            return time.perf_counter() - t0 - bind_s, bind_s

        first = {name: call(scenario) for name, scenario in layouts.items()}
        # The layouts alternate, `--runs` times; the fastest run of each is kept (the
        # least disturbed by other jobs).
        runs = {name: [] for name in layouts}
        for _ in range(args.runs):
            for name, scenario in layouts.items():
                runs[name].append(call(scenario))
        times = {name: (first[name][0] - min(r for r, _ in runs[name]), min(b for _, b in runs[name]),
                        min(r for r, _ in runs[name])) for name in layouts}
        for name, (compile_s, bind_s, run_s) in times.items():
            mark = "*" if name == chosen else " "
            width = layouts[name].laplacian.max_degree if layouts[name].is_edge_list else ""
            print(f"{group.topology.family:12s} {group.agents:3d} {group.mechanism.label:12s} "
                  f"{name + mark:9s} {width:>5} {compile_s:9.2f} {bind_s:6.2f} {run_s:7.2f} "
                  f"{times['dense'][2] / run_s:6.2f}", flush=True)


if __name__ == "__main__":
    main()
