"""Run a per-scenario function on a batch held in the *last* axis of every array.

`vmap_last(fun, size)(*args)` means `jax.vmap(fun, in_axes=-1, out_axes=-1)`,
except that every intermediate keeps the batch axis last as well. It traces `fun`
on one scenario and evaluates the jaxpr primitive by primitive on batched values.

Why not `jax.vmap`. The simulator's arrays are tiny per scenario (N = 6 agents),
and XLA:CPU vectorises along the minor (last, contiguous) axis. `jax.vmap` puts
the batch axis first, so the minor axis is the agent axis of 6 entries: vector
lanes go half empty and every sum over agents is a horizontal reduction; asking
vmap for a trailing batch axis only adds transposes, since its batching rules
move the batch axis to the front. Evaluating the per-scenario jaxpr with the
batch axis kept last makes every operation of the step an elementwise operation
over the batch. These rewrites are made on the way (all measured, see
`benchmarks/perf.py`):

- `dot_general` (a Laplacian times held values) with a small contraction
  (<= `unroll_contraction`, default `DEFAULT_UNROLL_CONTRACTION`) becomes an unrolled sum of products in index order,
  whichever operand is batched, so a shared and a per-scenario Laplacian give the
  same numbers. A larger contraction becomes a loop over blocks of
  `unroll_contraction` indices, each block written out (`product_loop`; see
  `_dot_general` for why).
- Reductions (sums over agents) are written out the same way, and loop over
  blocks when longer.
- So every sum runs in index order, and a scenario's numbers do not depend on the
  batch it runs in. XLA's own reduction and matrix-product kernels block their
  sums by the array sizes, which include the batch (`product_loop=False` uses
  them: faster for a large shared Laplacian, but the numbers then move with the
  chunk size).
- `sin` and `cos` become `vector_sin` / `vector_cos` below when `vector_math` is
  on: XLA:CPU lowers them to one scalar libm call per element, which makes them
  ~20 times dearer than a multiply and stops the fused step from vectorising.
- Nested `jit` and custom-derivative calls are inlined (their custom derivative
  rules are not kept: this path is for forward simulation).

Any other primitive with a batched operand falls back to `jax.vmap` of that one
primitive (correct, just with transposes around it), so every JAX program runs.
A fallback is where the speed goes, silently: with `strict=True` it raises
`BatchLastFallback` (naming the primitive) instead, which is how the tests check
that the simulator's programs never take it (a JAX release that renames or adds a
primitive would otherwise only show as a slower benchmark).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.custom_batching import custom_vmap
from jax.extend import core as jcore
from jax.extend.core import primitives as P

__all__ = ["vmap_last", "any_in_batch", "per_scenario", "vector_sin", "vector_cos", "BatchLastFallback",
           "DEFAULT_UNROLL_CONTRACTION"]

# Default for the largest contraction (of a dot_general) or reduction written out
# as elementwise sums (`vmap_last(unroll_contraction=...)`). Written out, a
# Laplacian product or a sum over agents fuses with its neighbours, but the
# operations per fused kernel grow as N^2. 16 is a guess: written out was measured
# faster at N = 6 only; larger N were not measured with it.
DEFAULT_UNROLL_CONTRACTION = 16


class BatchLastFallback(NotImplementedError):
    """A primitive with a batched operand had no batch-last rule (strict mode)."""

# `jax.extend.core.DropVar` is missing in JAX 0.8.0 and older (it is there in 0.10.2);
# there only the type's name tells.
_DROP_VAR = getattr(jcore, "DropVar", None)


def _is_drop_var(var) -> bool:
    return isinstance(var, _DROP_VAR) if _DROP_VAR is not None else type(var).__name__ == "DropVar"


_ELEMENTWISE = {
    getattr(P, name + "_p")
    for name in (
        "abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type "
        "copy cos cosh div eq erf erf_inv erfc exp exp2 expm1 floor ge gt imag integer_pow "
        "is_finite le lgamma digamma log log1p logistic lt max min mul ne neg nextafter not or "
        "pow real reduce_precision rem round rsqrt select_n shift_left shift_right_arithmetic "
        "shift_right_logical sign sin sinh sqrt square sub tan tanh xor"
    ).split()
    if hasattr(P, name + "_p")
}
_REDUCTIONS = {
    P.reduce_sum_p, P.reduce_max_p, P.reduce_min_p, P.reduce_prod_p, P.reduce_and_p,
    P.reduce_or_p, P.reduce_xor_p, P.argmax_p, P.argmin_p,
}
_INLINE = {P.jit_p: "jaxpr", P.closed_call_p: "call_jaxpr", P.custom_jvp_call_p: "call_jaxpr",
           P.custom_vjp_call_p: "call_jaxpr"}


def vmap_last(fun, size: int, in_batched=True, *, vector_math: bool = True,
              unroll_contraction: int = DEFAULT_UNROLL_CONTRACTION, product_loop: bool = True,
              strict: bool = False):
    """`fun` over a batch of `size` scenarios stored in the last axis of each leaf.

    `in_batched` says which arguments carry the batch axis: one bool for all, or a
    tuple with one entry per argument, each a bool or a pytree of bools matching
    that argument. Unbatched leaves are shared by every scenario. Every output is
    batched (shape per scenario + (size,)). `vector_math`: sin/cos by `vector_sin`;
    `unroll_contraction`: the largest contraction or reduction written out;
    `product_loop`: a larger contraction with both operands batched (a Laplacian
    per scenario) as a loop over written-out blocks (False: one reduction);
    `strict`: raise `BatchLastFallback` where a primitive would fall back to
    `jax.vmap` (see the module docstring).
    """

    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        flags = _flags(in_batched, args)
        for leaf, batched in zip(flat, flags):
            if batched and (jnp.ndim(leaf) == 0 or jnp.shape(leaf)[-1] != size):
                raise ValueError(f"a batched leaf needs a last axis of {size}, got {jnp.shape(leaf)}")
        per = [jax.ShapeDtypeStruct(jnp.shape(a)[:-1] if b else jnp.shape(a), jnp.result_type(a))
               for a, b in zip(flat, flags)]
        closed, out_shape = jax.make_jaxpr(lambda *f: fun(*jax.tree_util.tree_unflatten(tree, f)),
                                           return_shape=True)(*per)
        ev = _Evaluator(size, vector_math, unroll_contraction, strict, product_loop)
        outs = ev.run(closed.jaxpr, closed.consts, list(zip(flat, flags)))
        outs = [ev.batched(v, b, o.aval.shape) for (v, b), o in zip(outs, closed.jaxpr.outvars)]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


def _flags(in_batched, args):
    if isinstance(in_batched, bool):
        in_batched = (in_batched,) * len(args)
    if len(in_batched) != len(args):
        raise ValueError(f"in_batched has {len(in_batched)} entries for {len(args)} arguments")
    flags = []
    for spec, arg in zip(in_batched, args):
        n = len(jax.tree_util.tree_leaves(arg))
        if isinstance(spec, bool):
            flags += [spec] * n
        else:
            leaves = jax.tree_util.tree_structure(arg).flatten_up_to(spec)
            flags += [bool(f) for f in leaves]
    return flags


class _Evaluator:
    def __init__(self, size, vector_math, unroll_contraction=DEFAULT_UNROLL_CONTRACTION, strict=False,
                 product_loop=True):
        self.size = size
        self.vector_math = vector_math
        self.unroll_contraction = unroll_contraction
        self.product_loop = product_loop
        self.strict = strict

    # -- helpers ------------------------------------------------------------------------
    def batched(self, value, is_batched, shape):
        """`value` (per-scenario shape `shape`) as a batched array of shape + (size,)."""
        if is_batched:
            if jnp.ndim(value) - 1 < len(shape):  # a batched scalar against a larger shape
                return lax.broadcast_in_dim(value, tuple(shape) + (self.size,), (len(shape),))
            return value
        value = jnp.asarray(value)
        dims = tuple(range(len(shape) - value.ndim, len(shape)))
        return lax.broadcast_in_dim(value, tuple(shape) + (self.size,), dims)

    def run(self, jaxpr, consts, args):
        env = {}

        def read(var):
            if isinstance(var, jcore.Literal):
                return var.val, False
            return env[var]

        for var, const in zip(jaxpr.constvars, consts):
            env[var] = (const, False)
        for var, arg in zip(jaxpr.invars, args):
            env[var] = arg
        for eqn in jaxpr.eqns:
            ins = [read(v) for v in eqn.invars]
            if any(b for _, b in ins):
                outs = self.eqn(eqn, ins)
            else:
                outs = eqn.primitive.bind(*[v for v, _ in ins], **eqn.params)
                outs = [(o, False) for o in (outs if eqn.primitive.multiple_results else [outs])]
            for var, out in zip(eqn.outvars, outs):
                if not _is_drop_var(var):
                    env[var] = out
        return [read(v) for v in jaxpr.outvars]

    # -- one equation with at least one batched operand -----------------------------------
    def eqn(self, eqn, ins):
        prim, params = eqn.primitive, eqn.params
        if prim in _ELEMENTWISE:
            shape = eqn.outvars[0].aval.shape
            vals = [self.batched(v, b, shape) for v, b in ins]
            if self.vector_math and prim in (P.sin_p, P.cos_p):
                fn = vector_sin if prim is P.sin_p else vector_cos
                if jnp.result_type(vals[0]) in (jnp.float32, jnp.float64):
                    return [(fn(vals[0]), True)]
            return [(prim.bind(*vals, **params), True)]
        if prim in _INLINE:
            closed = params[_INLINE[prim]]
            return self.run(closed.jaxpr, closed.consts, ins)
        rule = _RULES.get(prim) or _RULES_BY_NAME.get(prim.name)
        if rule is not None:
            out = rule(self, eqn, ins)
            if out is not None:
                return out
        return self.fallback(eqn, ins)

    def fallback(self, eqn, ins):
        """`jax.vmap` of this one primitive, batch axis moved to the front and back."""
        if self.strict:
            raise BatchLastFallback(
                f"vmap_last has no batch-last rule for the primitive {eqn.primitive.name!r} "
                f"(params {sorted(eqn.params)}); it would fall back to jax.vmap")
        vals = [jnp.moveaxis(v, -1, 0) if b else v for v, b in ins]
        axes = [0 if b else None for _, b in ins]
        prim = eqn.primitive
        fn = jax.vmap(lambda *a: prim.bind(*a, **eqn.params), in_axes=axes, out_axes=-1,
                      axis_size=self.size)
        outs = fn(*vals)
        return [(o, True) for o in (outs if prim.multiple_results else [outs])]


@custom_vmap
def any_in_batch(x):
    """Whether the bool `x` holds for some scenario of the batch that this call runs
    in (under `jax.vmap` or `vmap_last`: one value shared by the batch, not batched;
    outside a batch: `x`).

    For a loop condition that the batch shares: a `lax.while_loop` whose condition
    is batched runs while some scenario's holds and masks every scenario's carry in
    every iteration (a select of the whole carry per step: 1.6-4.5x the cost of the
    6-agent grid step, measured); with a shared condition the body runs unmasked.
    A scenario's numbers then depend on its batch only if the body is not a no-op
    for the scenarios whose own condition is false: the caller's contract.
    """
    return x


@any_in_batch.def_vmap
def _any_in_batch_vmap(axis_size, in_batched, x):
    (batched,) = in_batched
    return (jnp.any(x) if batched else x), False


@custom_vmap
def per_scenario(tree, like):
    """`tree` with every leaf batched wherever `like` is (a value of the scenario,
    e.g. its state): under `jax.vmap` or `vmap_last` a leaf that the batch shares
    is broadcast to one copy per scenario; outside a batch, or with `like` shared
    too, `tree` as it is. (`like` is what puts the call under the batch: a
    `custom_vmap` rule runs only where some argument is batched.)

    For the initial carry of a loop whose body makes those leaves batched anyway
    (zeros that become per-scenario counts or sums): `jax.vmap`'s rule for a
    while loop or scan batches its body once more for each round of its fixed
    point over which carries are batched, and once again for the final program,
    so with the carry batched from the start its body is batched twice, not three
    times; `vmap_last`'s rules (`_while`, `_scan`) evaluate it once per round as
    well. The loop itself is the same; under `jax.vmap` the optimized program was
    the same instruction for instruction (a located run), under `vmap_last` the
    broadcasts before the loop fuse differently with what computes the initial
    carry (the numbers bit for bit the same). Tracing is where it matters, most
    where the body holds a `custom_vmap` rule, which traces Python each time, as
    the located step's queue does (`etc_jax.simulation.events._instants`)."""
    del like
    return tree


@per_scenario.def_vmap
def _per_scenario_vmap(axis_size, in_batched, tree, like):
    flags, like_batched = in_batched
    if not like_batched:
        return tree, flags
    out = jax.tree_util.tree_map(lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)),
                                 tree, flags)
    return out, jax.tree_util.tree_map(lambda _: True, out)


def _custom_vmap(ev, eqn, ins):
    """A `jax.custom_batching.custom_vmap` function (e.g. `any_in_batch`): its own
    vmap rule, with the batch axis moved to the front and back; an output the rule
    leaves unbatched stays unbatched."""
    vals = [jnp.moveaxis(v, -1, 0) if b else v for v, b in ins]
    axes = [0 if b else None for _, b in ins]

    def bind(*a):
        return eqn.primitive.bind(*a, **eqn.params)

    try:
        outs = jax.vmap(bind, in_axes=axes, out_axes=None, axis_size=ev.size)(*vals)
        return [(o, False) for o in outs]
    except ValueError:  # some output is batched
        outs = jax.vmap(bind, in_axes=axes, out_axes=-1, axis_size=ev.size)(*vals)
        return [(o, True) for o in outs]


# -- structural rules: the batch axis is appended, per-scenario axes keep their numbers ----
def _broadcast_in_dim(ev, eqn, ins):
    (x, _), *dyn = ins
    if dyn:
        return None
    p = eqn.params
    shape = tuple(p["shape"]) + (ev.size,)
    dims = tuple(p["broadcast_dimensions"]) + (len(p["shape"]),)
    return [(lax.broadcast_in_dim(x, shape, dims), True)]


def _reshape(ev, eqn, ins):
    (x, _), *dyn = ins
    if dyn or eqn.params.get("dimensions") is not None:
        return None
    return [(lax.reshape(x, tuple(eqn.params["new_sizes"]) + (ev.size,)), True)]


def _same_params(ev, eqn, ins):
    # Reductions, squeeze, rev, cumulative ops: their axes refer to per-scenario axes,
    # which keep their numbers when the batch axis is appended.
    (x, _), = ins
    return [(eqn.primitive.bind(x, **eqn.params), True)]


_REDUCE_OPS = {P.reduce_sum_p: lax.add, P.reduce_max_p: lax.max, P.reduce_min_p: lax.min,
               P.reduce_prod_p: lax.mul, P.reduce_and_p: lax.bitwise_and, P.reduce_or_p: lax.bitwise_or}


def _reduce(ev, eqn, ins):
    """A reduction (e.g. a sum over agents) in index order, as elementwise operations:
    written out over few entries (<= unroll_contraction), else with `product_loop` a
    loop over blocks of unroll_contraction entries, each written out.

    Why: XLA:CPU gives a reduction a kernel of its own (and the one it uses for a
    short axis that is not the minor one is slow); written out, it fuses with its
    neighbours like any elementwise operation. And the order: XLA's reduction
    kernel for a longer axis groups the sum differently for different batch sizes
    (measured at N = 25 and 50: e(T) and the control energy of a scenario moved in
    the last bits between chunks of 512 and 128 scenarios per device); in index
    order, every scenario gets the same operations whatever the batch.
    """
    (x, _), = ins
    axes = tuple(eqn.params["axes"])
    shape = eqn.invars[0].aval.shape
    count = math.prod(shape[a] for a in axes)
    written_out = count <= ev.unroll_contraction
    if count == 0 or eqn.primitive not in _REDUCE_OPS or not (
            written_out or (ev.product_loop and ev.unroll_contraction > 0)):
        return _same_params(ev, eqn, ins)
    kept = [d for d in range(len(shape)) if d not in axes]
    xt = lax.transpose(x, tuple(axes) + tuple(kept) + (len(shape),))
    xt = xt.reshape((count,) + tuple(shape[d] for d in kept) + (ev.size,))
    op = _REDUCE_OPS[eqn.primitive]
    if written_out:
        acc = xt[0]
        for i in range(1, count):
            acc = op(acc, xt[i])
        return [(acc, True)]
    block = ev.unroll_contraction

    def reduce_block(i, acc):
        # Entries 1 + i * block onwards; the last block is shifted back to end where
        # the axis ends, and the entries it shares with the block before are
        # skipped, so each entry is taken once, in order.
        own = 1 + i * block
        first = jnp.minimum(own, count - block)
        part = lax.dynamic_slice_in_dim(xt, first, block, 0)
        for k in range(block):
            acc = jnp.where(first + k >= own, op(acc, part[k]), acc)
        return acc

    return [(lax.fori_loop(0, -(-(count - 1) // block), reduce_block, xt[0]), True)]


def _transpose(ev, eqn, ins):
    (x, _), = ins
    perm = tuple(eqn.params["permutation"])
    return [(lax.transpose(x, perm + (len(perm),)), True)]


def _slice(ev, eqn, ins):
    (x, _), = ins
    p = eqn.params
    strides = None if p["strides"] is None else tuple(p["strides"]) + (1,)
    return [(lax.slice(x, tuple(p["start_indices"]) + (0,), tuple(p["limit_indices"]) + (ev.size,),
                       strides), True)]


def _concatenate(ev, eqn, ins):
    vals = [ev.batched(v, b, var.aval.shape) for (v, b), var in zip(ins, eqn.invars)]
    return [(lax.concatenate(vals, eqn.params["dimension"]), True)]


def _stack(ev, eqn, ins):
    axis = eqn.params.get("axis")
    if set(eqn.params) != {"axis"}:
        return None
    vals = [ev.batched(v, b, var.aval.shape) for (v, b), var in zip(ins, eqn.invars)]
    shape = eqn.outvars[0].aval.shape
    parts = [lax.broadcast_in_dim(
        v, shape[:axis] + (1,) + shape[axis + 1:] + (ev.size,),
        tuple(d for d in range(len(shape) + 1) if d != axis)) for v in vals]
    return [(lax.concatenate(parts, axis), True)]


def _cond(ev, eqn, ins):
    """A cond on an unbatched index (e.g. a platform switch) with batched operands."""
    (index, index_batched), *ops = ins
    if index_batched:
        return None
    batched_ops = [ev.batched(v, b, var.aval.shape) for (v, b), var in zip(ops, eqn.invars[1:])]

    def branch(closed):
        def run(*vals):
            outs = ev.run(closed.jaxpr, closed.consts, [(v, True) for v in vals])
            return [ev.batched(v, b, var.aval.shape) for (v, b), var in zip(outs, closed.jaxpr.outvars)]
        return jax.make_jaxpr(run)(*batched_ops)

    branches = tuple(branch(b) for b in eqn.params["branches"])
    params = dict(eqn.params, branches=branches)
    outs = eqn.primitive.bind(index, *batched_ops, **params)
    return [(o, True) for o in outs]


def _scan(ev, eqn, ins):
    """A scan inside the function: its body is evaluated batch-last too.

    A carry is batched if its initial value is, or if the body makes it so (found
    by iterating to a fixed point, as `jax.vmap` does); the step counter of the
    simulator stays one shared scalar.
    """
    p = eqn.params
    if set(p) - {"reverse", "length", "num_consts", "num_carry", "unroll", "jaxpr", "linear",
                 "_split_transpose"}:
        return None
    nc, nk = p["num_consts"], p["num_carry"]
    consts, init, xs = ins[:nc], ins[nc:nc + nk], ins[nc + nk:]
    body = p["jaxpr"]
    carry_flags = [b for _, b in init]
    x_flags = [b for _, b in xs]
    carry_vars = eqn.invars[nc:nc + nk]

    def make_body(carry_flags, found):
        def step(carry, x):
            outs = ev.run(body.jaxpr, body.consts,
                          consts + list(zip(carry, carry_flags)) + list(zip(x, x_flags)))
            found[:] = [b for _, b in outs]
            new = [ev.batched(v, b, var.aval.shape) if f else v
                   for (v, b), f, var in zip(outs[:nk], carry_flags, carry_vars)]
            return new, [v for v, _ in outs[nk:]]
        return step

    def init_values(flags):
        return [ev.batched(v, b, var.aval.shape) if f else v
                for (v, b), f, var in zip(init, flags, carry_vars)]

    x_avals = [jax.ShapeDtypeStruct(jnp.shape(v)[1:], jnp.result_type(v)) for v, _ in xs]
    for _ in range(nk + 1):
        found = []
        jax.make_jaxpr(make_body(carry_flags, found))(init_values(carry_flags), x_avals)
        grown = [a or b for a, b in zip(carry_flags, found[:nk])]
        if grown == carry_flags:
            break
        carry_flags = grown
    found = []
    carry, ys = lax.scan(make_body(carry_flags, found), init_values(carry_flags),
                         [v for v, _ in xs], length=p["length"], reverse=p["reverse"],
                         unroll=p["unroll"])
    return list(zip(carry, carry_flags)) + list(zip(ys, found[nk:]))


def _while(ev, eqn, ins):
    """A while loop inside the function: its condition and body are evaluated
    batch-last too.

    With a predicate that is shared by the batch it stays one loop with a
    batch-last body. With a batched predicate (each scenario loops for its own
    number of iterations) every carry is batched and the loop runs while some
    scenario's predicate holds, each scenario's carry updated only where its own
    predicate held, as `jax.vmap` does. The predicate of each iteration is
    computed at the end of the previous one (or before the loop) and carried in
    the loop state, not recomputed inside the body from the same carry: XLA
    fuses the two evaluations differently, and a mask from the body's own copy
    was seen to disagree with the loop's condition after fusion.
    """
    p = eqn.params
    if set(p) - {"cond_jaxpr", "body_jaxpr", "cond_nconsts", "body_nconsts"}:
        return None
    cn, bn = p["cond_nconsts"], p["body_nconsts"]
    cond_consts, body_consts, init = ins[:cn], ins[cn:cn + bn], ins[cn + bn:]
    cond, body = p["cond_jaxpr"], p["body_jaxpr"]
    carry_vars = eqn.invars[cn + bn:]
    nk = len(init)

    def values(carry, flags):
        return [ev.batched(v, b, var.aval.shape) if f else v
                for (v, b), f, var in zip(carry, flags, carry_vars)]

    def predicate(carry, flags):
        (pred, batched), = ev.run(cond.jaxpr, cond.consts, cond_consts + list(zip(carry, flags)))
        return pred, batched

    def step(carry, flags, found):
        outs = ev.run(body.jaxpr, body.consts, body_consts + list(zip(carry, flags)))
        found[:] = [b for _, b in outs]
        return values(outs, flags)

    # Which carries are batched: those batched initially or made so by the body
    # (a fixed point, as for `_scan`); all of them under a batched predicate.
    flags = [b for _, b in init]
    for _ in range(nk + 2):
        found, pred_flag = [], []

        def trace(c):
            pred_flag.append(predicate(c, flags)[1])
            return step(c, flags, found)

        jax.make_jaxpr(trace)(values(init, flags))
        grown = [a or b or pred_flag[0] for a, b in zip(flags, found)]
        if grown == flags:
            break
        flags = grown
    batched_pred = pred_flag[0]
    start = values(init, flags)
    if not batched_pred:
        out = lax.while_loop(lambda c: predicate(c, flags)[0], lambda c: step(c, flags, []), start)
        return [(v, f) for v, f in zip(out, flags)]

    def loop_cond(state):
        _, pred = state
        return jnp.any(pred)

    def loop_body(state):
        carry, pred = state
        new = step(carry, flags, [])
        carry = [jnp.where(pred, a, b) for a, b in zip(new, carry)]
        return carry, predicate(carry, flags)[0]

    out, _ = lax.while_loop(loop_cond, loop_body, (start, predicate(start, flags)[0]))
    return [(v, True) for v in out]


def _dot_general(ev, eqn, ins):
    (lhs, lhs_batched), (rhs, rhs_batched) = ins
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs_shape = eqn.invars[0].aval.shape
    rhs_shape = eqn.invars[1].aval.shape
    dtype = eqn.outvars[0].aval.dtype
    contraction = math.prod(lhs_shape[d] for d in lc)
    small = contraction <= ev.unroll_contraction
    if small or (ev.product_loop and ev.unroll_contraction > 0):
        # A sum of products in index order. Small contraction (N <= 16 agents):
        # written out, the same whichever operand is shared, so shared and
        # per-scenario Laplacians give the same numbers. Larger: a loop over blocks
        # of `unroll_contraction` indices, each block written out. Why a loop:
        # written out whole, XLA:CPU copies the product into every fusion that
        # reads it (eight copies in a 50-agent step: the RK4 stages, the trigger),
        # while a loop's result is computed once; one reduction over the contracted
        # axis instead was 3-4x slower than the loop at N = 24 to 200 (the product
        # alone, B = 512; README, "Larger dense networks"). With a shared Laplacian
        # too, not a dot_general: XLA:CPU's matrix product blocks the sum by the
        # matrix sizes, so a scenario's numbers moved with the batch size (N = 25:
        # most final states differed between chunks of 512 and 128 per device).
        lhs_t, lhs_free = _canonical(lhs, lhs_shape, lb, lc, lhs_batched)
        rhs_t, rhs_free = _canonical(rhs, rhs_shape, rb, rc, rhs_batched)
        batch_shape = tuple(lhs_shape[d] for d in lb)
        nb, nl, nr = len(lb), len(lhs_free), len(rhs_free)
        full = batch_shape + lhs_free + rhs_free + (ev.size,)
        last = (len(full) - 1,)
        lhs_dims = tuple(range(nb + nl)) + (last if lhs_batched else ())
        rhs_dims = tuple(range(nb)) + tuple(range(nb + nl, nb + nl + nr)) + (last if rhs_batched else ())

        def product(lhs_part, rhs_part, k):
            a = lax.broadcast_in_dim(_take(lhs_part, nb + nl, k).astype(dtype), full, lhs_dims)
            b = lax.broadcast_in_dim(_take(rhs_part, nb + nr, k).astype(dtype), full, rhs_dims)
            return a * b

        if small:
            acc = jnp.zeros(full, dtype) if contraction == 0 else product(lhs_t, rhs_t, 0)
            for k in range(1, contraction):
                acc = acc + product(lhs_t, rhs_t, k)
            return [(acc, True)]
        block = ev.unroll_contraction

        def add_block(i, acc):
            # The last block is shifted back to end where the contraction ends
            # (the start is clamped); the indices it shares with the block before
            # add exact zeros, so every index is summed once, in order.
            first = jnp.minimum(i * block, contraction - block)
            lhs_part = lax.dynamic_slice_in_dim(lhs_t, first, block, nb + nl)
            rhs_part = lax.dynamic_slice_in_dim(rhs_t, first, block, nb + nr)
            for k in range(block):
                acc = acc + jnp.where(first + k >= i * block, product(lhs_part, rhs_part, k), 0)
            return acc

        # From 0: 0 + p = p exactly, so the sum is the written-out one up to the
        # sign of a zero.
        return [(lax.fori_loop(0, -(-contraction // block), add_block, jnp.zeros(full, dtype)), True)]
    common = dict(precision=eqn.params.get("precision"),
                  preferred_element_type=eqn.params.get("preferred_element_type"))
    if lhs_batched and rhs_batched:
        # product_loop=False (or unroll_contraction = 0): products and one sum over
        # the contracted axis.
        lhs_t, lhs_free = _canonical(lhs, lhs_shape, lb, lc, True)
        rhs_t, rhs_free = _canonical(rhs, rhs_shape, rb, rc, True)
        batch_shape = tuple(lhs_shape[d] for d in lb)
        nb, nl, nr = len(lb), len(lhs_free), len(rhs_free)
        kk = lhs_t.shape[nb + nl]
        full = batch_shape + lhs_free + rhs_free + (kk, ev.size)
        tail = (nb + nl + nr, nb + nl + nr + 1)
        a = lax.broadcast_in_dim(lhs_t.astype(dtype), full, tuple(range(nb + nl)) + tail)
        b = lax.broadcast_in_dim(rhs_t.astype(dtype), full,
                                 tuple(range(nb)) + tuple(range(nb + nl, nb + nl + nr)) + tail)
        return [(jnp.sum(a * b, axis=nb + nl + nr), True)]
    if rhs_batched:
        # A shared left operand: the batch axis is a free axis of the right one,
        # and dot_general puts the right operand's free axes last.
        return [(lax.dot_general(lhs, rhs, ((lc, rc), (lb, rb)), **common), True)]
    out = lax.dot_general(rhs, lhs, ((rc, lc), (rb, lb)), **common)
    nb = len(lb)
    n_rfree = len(rhs_shape) - len(rc) - nb
    n_lfree = len(lhs_shape) - len(lc) - nb
    # out axes: batch, rhs free, lhs free, size -> batch, lhs free, rhs free, size
    perm = (tuple(range(nb)) + tuple(range(nb + n_rfree, nb + n_rfree + n_lfree))
            + tuple(range(nb, nb + n_rfree)) + (nb + n_rfree + n_lfree,))
    return [(lax.transpose(out, perm), True)]


def _gather(ev, eqn, ins):
    """A gather (e.g. an edge-list Laplacian's `received[neighbours]`), batch axis last.

    Batched operand, shared indices (one graph for the whole batch): the batch axis
    becomes one more offset (slice) axis of full length, placed last in the output,
    so each index fetches a contiguous row of `size` values. Batched indices (a graph
    per scenario): the batch axis becomes a batching axis of both operands (moved in
    front of the indices' index-vector axis, which jax requires last), then last in
    the output. An unbatched operand with batched indices is broadcast first.
    """
    (operand, op_batched), (indices, idx_batched) = ins
    p = eqn.params
    dn = p["dimension_numbers"]
    rank_op = len(eqn.invars[0].aval.shape)
    rank_idx = len(eqn.invars[1].aval.shape)
    rank_out = len(eqn.outvars[0].aval.shape)
    if rank_idx == 0:
        return None
    if not idx_batched:
        new = lax.GatherDimensionNumbers(
            offset_dims=tuple(dn.offset_dims) + (rank_out,),
            collapsed_slice_dims=dn.collapsed_slice_dims, start_index_map=dn.start_index_map,
            operand_batching_dims=dn.operand_batching_dims,
            start_indices_batching_dims=dn.start_indices_batching_dims)
        out = lax.gather(operand, indices, new, tuple(p["slice_sizes"]) + (ev.size,),
                         indices_are_sorted=p["indices_are_sorted"], unique_indices=p["unique_indices"],
                         mode=p["mode"], fill_value=p["fill_value"])
        return [(out, True)]
    operand = ev.batched(operand, op_batched, eqn.invars[0].aval.shape)
    indices = jnp.moveaxis(indices, -1, rank_idx - 1)  # (..., size, index vector)
    new = lax.GatherDimensionNumbers(
        offset_dims=dn.offset_dims, collapsed_slice_dims=dn.collapsed_slice_dims,
        start_index_map=dn.start_index_map,
        operand_batching_dims=tuple(dn.operand_batching_dims) + (rank_op,),
        start_indices_batching_dims=tuple(dn.start_indices_batching_dims) + (rank_idx - 1,))
    out = lax.gather(operand, indices, new, tuple(p["slice_sizes"]) + (1,),
                     indices_are_sorted=p["indices_are_sorted"], unique_indices=p["unique_indices"],
                     mode=p["mode"], fill_value=p["fill_value"])
    # The batch axis is the last of the output's non-offset (index batch) axes.
    position = max(d for d in range(rank_out + 1) if d not in dn.offset_dims)
    return [(jnp.moveaxis(out, position, -1), True)]


def _scatter(ev, eqn, ins):
    """A scatter that sets rows of a per-scenario buffer (the event log's write at
    a per-scenario index, `etc_jax.simulation.event_log.append`), batch axis last, on the
    buffer seen as one flat array (row, rest, scenario in row-major order): the
    updates that land (in range) are written one by one, each a
    dynamic_update_slice of one element, in a loop of as many iterations. Both a
    scatter with batching dimensions and one flat scatter of every update made a
    grid step's time grow with the buffer's length (our reading: XLA:CPU's
    scatter copied the buffer each step); this way it hardly does
    (`python -m benchmarks.perf --only event_log`). Other scatters fall back."""
    (operand, op_b), (indices, idx_b), (updates, up_b) = ins
    p = eqn.params
    dn = p["dimension_numbers"]
    op_shape = tuple(eqn.invars[0].aval.shape)
    idx_shape = tuple(eqn.invars[1].aval.shape)
    rows, rest = op_shape[0] if op_shape else 0, math.prod(op_shape[1:])
    if (len(idx_shape) != 2 or idx_shape[1] != 1 or tuple(dn.inserted_window_dims) != (0,)
            or tuple(dn.scatter_dims_to_operand_dims) != (0,)
            or tuple(dn.update_window_dims) != tuple(range(1, len(op_shape))) or dn.operand_batching_dims
            or p["mode"] != lax.GatherScatterMode.FILL_OR_DROP or rows * rest * ev.size >= 2**31):
        return None
    operand = ev.batched(operand, op_b, op_shape)  # (rows, *rest, size)
    index = ev.batched(indices, idx_b, idx_shape)[:, 0, :].astype(jnp.int32)  # (M, size)
    updates = ev.batched(updates, up_b, eqn.invars[2].aval.shape)  # (M, *rest, size)
    m = idx_shape[0]
    index = jnp.where((index >= 0) & (index < rows), index, rows)  # out of range stays out of range
    flat = ((index[:, None, :] * rest + jnp.arange(rest, dtype=jnp.int32)[None, :, None]) * ev.size
            + jnp.arange(ev.size, dtype=jnp.int32))
    flat, values = flat.reshape(-1), updates.reshape(m * rest * ev.size)
    inside = flat < rows * rest * ev.size
    # The updates that land, first (a stable sort of the flags), written one by one
    # with dynamic_update_slice in a loop of as many iterations.
    order = jnp.argsort(jnp.where(inside, 0, 1).astype(jnp.int32), stable=True)

    def put(j, buffer):
        k = order[j]
        return lax.dynamic_update_slice(buffer, values[k][None], (flat[k],))

    out = lax.fori_loop(0, jnp.sum(inside, dtype=jnp.int32), put, operand.reshape(-1))
    return [(out.reshape(operand.shape), True)]


def _canonical(x, shape, batch_dims, contract_dims, batched):
    """x transposed to (batch..., free..., contracted (flattened)[, size])."""
    n = len(shape)
    free = [d for d in range(n) if d not in batch_dims and d not in contract_dims]
    perm = tuple(batch_dims) + tuple(free) + tuple(contract_dims) + ((n,) if batched else ())
    xt = lax.transpose(x, perm)
    nb, nf = len(batch_dims), len(free)
    k = math.prod(shape[d] for d in contract_dims)
    new = tuple(xt.shape[:nb + nf]) + (k,) + ((xt.shape[-1],) if batched else ())
    return xt.reshape(new), tuple(shape[d] for d in free)


def _take(x, axis, k):
    return lax.squeeze(lax.slice_in_dim(x, k, k + 1, axis=axis), (axis,))


_RULES = {
    P.broadcast_in_dim_p: _broadcast_in_dim,
    P.reshape_p: _reshape,
    P.squeeze_p: _same_params,
    P.rev_p: _same_params,
    P.transpose_p: _transpose,
    P.slice_p: _slice,
    P.concatenate_p: _concatenate,
    P.cond_p: _cond,
    P.scan_p: _scan,
    P.while_p: _while,
    P.dot_general_p: _dot_general,
    P.gather_p: _gather,
    P.scatter_p: _scatter,
    **{p: _same_params for p in _REDUCTIONS},
    **{p: _reduce for p in _REDUCE_OPS},
}
for _name in ("cumsum", "cumprod", "cummax", "cummin", "cumlogsumexp"):
    if hasattr(P, _name + "_p"):
        _RULES[getattr(P, _name + "_p")] = _same_params


def _barrier(ev, eqn, ins):
    # Values pass through unchanged, each keeping its batch axis (or none).
    outs = eqn.primitive.bind(*[v for v, _ in ins], **eqn.params)
    return [(o, b) for o, (_, b) in zip(outs, ins)]


# Primitives that `jax.extend` does not export (`jnp.stack` binds a `stack`
# primitive in recent JAX), found by name rather than by tracing at import.
_RULES_BY_NAME = {"stack": _stack, "optimization_barrier": _barrier, "custom_vmap_call": _custom_vmap}


# -- sin and cos that vectorise --------------------------------------------------------------
# Cephes' sinf/cosf (float32) and sin/cos (float64): reduction by n = round(x 2/pi)
# with pi/2 split in three parts (Cody-Waite), then minimax polynomials on
# [-pi/4, pi/4]. Measured (tests/test_batch_last.py): within 2 ulp away from the
# zeros of sin and cos, and within one machine epsilon in absolute terms (libm's
# exact reduction keeps relative accuracy near the zeros too; this one does not).
# Beyond |x| ~ 2^13 (float32) or 2^30 (float64) the reduction loses digits; a
# float32 argument that large is uncertain by more than sin's period / 1000.
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_SIN_F32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS_F32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_PIO2_F64 = (1.57079625129699707031e0, 7.54978941586159635335e-8, 5.39030285815811905290e-15)
_SIN_F64 = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
            -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_F64 = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
            2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _sin_cos_reduced(x, quadrant_shift):
    wide = jnp.result_type(x) == jnp.float64
    pio2, sc, cc = (_PIO2_F64, _SIN_F64, _COS_F64) if wide else (_PIO2_F32, _SIN_F32, _COS_F32)
    n = jnp.round(x * (2 / np.pi))
    r = ((x - n * pio2[0]) - n * pio2[1]) - n * pio2[2]
    z = r * r
    ps = sc[0]
    for c in sc[1:]:
        ps = ps * z + c
    pc = cc[0]
    for c in cc[1:]:
        pc = pc * z + c
    sin_r = r + r * z * ps
    cos_r = 1 - 0.5 * z + z * z * pc
    q = (n.astype(jnp.int32) + quadrant_shift) & 3
    value = jnp.where((q & 1) == 0, sin_r, cos_r)
    return jnp.where(q >= 2, -value, value)


def vector_sin(x):
    """sin(x) from elementwise arithmetic only (vectorises on CPU); see above."""
    return _sin_cos_reduced(x, 0)


def vector_cos(x):
    """cos(x) = sin(x + pi/2), by shifting the quadrant."""
    return _sin_cos_reduced(x, 1)
