"""The edge-list Laplacian product alone, and degree-bucketed variants of it.

    python -m benchmarks.sparse_apply FAMILY N B ITERATIONS   # e.g. erdos_renyi 4096 128 50

One graph of `benchmarks.perf.sparse_workload`, one host device, B scenarios in the
last axis (`vmap_last`, as in the simulator), ITERATIONS products y <- y - 0.01 L y in
a loop. Variants, timed alternately (fastest of 5 kept): the padded list of
`EdgeLaplacian.apply` (every agent D slots) and degree buckets (agents sorted by
degree, each bucket padded to its own largest degree, put back in agent order by
one more gather). Prints ms per product and the ratio to the padded one.
"""
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import etc_jax as ej
from benchmarks.perf import sparse_workload
from etc_jax.execution.batch_last import vmap_last

fam, n, b, iters = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
arr = sparse_workload(1, n, fam)
sc = ej.Scenario.from_edges(**arr)
lap = jax.tree_util.tree_map(lambda a: a[0], sc.laplacian)
nb, w, diag = (np.asarray(a) for a in (lap.neighbours, lap.weights, lap.diagonal))
deg = (w > 0).sum(1)
print("N", n, "D", nb.shape[1], "mean degree", deg.mean())
dims = lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))


def g(r, idx):
    return lax.gather(r, idx[:, None], dims, slice_sizes=(1,), mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def padded(x):
    out = diag * x
    for d in range(nb.shape[1]):
        out = out - w[:, d] * g(x, nb[:, d])
    return out


def make_bucketed(widths):
    order = np.argsort(-deg, kind="stable")
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    sd, snb, sw = deg[order], nb[order], w[order]
    # Sorted by descending degree; bucket k: the positions whose degree exceeds the next width.
    ws = sorted(set(widths) | {int(sd[0])}, reverse=True)
    pos, buckets = 0, []
    for i, wd in enumerate(ws):
        nxt = ws[i + 1] if i + 1 < len(ws) else 0
        end = int(np.sum(sd > nxt))
        if end > pos:
            buckets.append((pos, end, wd))
        pos = end
    work = sum((e - s) * wd for s, e, wd in buckets)
    print("buckets", buckets, "slots/agent", work / n)

    def f(x):
        parts = []
        for s, e, wd in buckets:
            acc = None
            for d in range(wd):
                t = sw[s:e, d] * g(x, snb[s:e, d])
                acc = t if acc is None else acc + t
            parts.append(acc)
        neigh = jnp.concatenate(parts)
        return diag * x - g(neigh, rank)
    return f


variants = {"padded": padded, "bucket3": make_bucketed([4, 8]), "bucket5": make_bucketed([3, 5, 7, 10]),
            "bucket_all": make_bucketed(list(range(1, nb.shape[1] + 1)))}
x0 = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (n, b)), jnp.float32)
ref = np.asarray(jax.jit(vmap_last(padded, b))(x0))
fns = {}
for k, f in variants.items():
    one = vmap_last(f, b)
    fns[k] = jax.jit(lambda x, one=one: lax.fori_loop(0, iters, lambda i, y: y - 0.01 * one(y), x))
    out = np.asarray(jax.jit(one)(x0))
    print(k, "max diff vs padded", np.abs(out - ref).max())
    fns[k](x0).block_until_ready()
ts = {k: [] for k in fns}
for rep in range(5):
    for k, f in fns.items():
        t0 = time.perf_counter()
        f(x0).block_until_ready()
        ts[k].append(time.perf_counter() - t0)
for k in fns:
    m = min(ts[k])
    print(f"{k:12s} {m / iters * 1e3:.2f} ms/apply  {n * b * iters / m:.3g} agent-applies/s  "
          f"ratio {min(ts['padded']) / m:.2f}")
print("load", os.getloadavg())
