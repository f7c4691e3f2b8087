"""Operations of one scenario-step, counted from the one-scenario jaxpr of a grid
step (`etc_jax.step_function`): float arithmetic, dot products and reductions as
flops, comparisons, selects and integer operations apart."""

from __future__ import annotations

import numpy as np

from .workloads import DT, MECHANISMS, RHO


# The float32 matrix-product peak quoted for this machine (flop/s); the
# benchmark measures its own as well (`matmul` row).
QUOTED_PEAK = 1.1e11


def count_flops(case):
    """Floating-point operations of one scenario-step (the one-scenario jaxpr)."""
    import jax
    import jax.numpy as jnp

    import etc_jax as ej
    from etc_jax.execution.batch_last import vector_sin

    sin_cost = count_jaxpr(jax.make_jaxpr(vector_sin)(jnp.float32(0.5)).jaxpr, 1.0)["flops"]
    out = dict(sin_flops=sin_cost)
    for kind in MECHANISMS:
        sc = ej.paper_scenario("G1", 0)
        mech = (ej.AdaptiveETM() if kind == "adaptive" else ej.ConstantThresholdETM(rho=RHO))
        dt, tol, bound = (jnp.float32(c) for c in (DT, 1e-2, 1e6))
        step, carry = ej.step_function(sc, mech, dt, tol, bound, method="rk4")
        jaxpr = jax.make_jaxpr(lambda c: step(c))(carry).jaxpr
        out[kind] = count_jaxpr(jaxpr, sin_cost)
    return out


_FLOP_PRIMS = {"add", "sub", "mul", "div", "neg", "max", "min", "abs", "sqrt", "rsqrt", "exp", "log",
               "tanh", "pow", "round", "floor", "ceil", "sign", "exp2", "log1p", "expm1", "logistic"}


def count_jaxpr(jaxpr, sin_cost):
    """flops: float arithmetic per element (integer_pow y: y - 1 products; sin/cos:
    `sin_cost`, the operations of the vectorised sin that runs), dot_general
    2 M N K, reductions n - 1; other: comparisons, selects, integer and logic ops."""
    import jax.extend.core as jc

    flops = other = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        subs = [p for p in eqn.params.values() if isinstance(p, (jc.ClosedJaxpr, jc.Jaxpr))]
        if name == "scan":
            body = eqn.params["jaxpr"].jaxpr
            c = count_jaxpr(body, sin_cost)
            flops += eqn.params["length"] * c["flops"]
            other += eqn.params["length"] * c["other"]
            continue
        if name == "cond":
            counts = [count_jaxpr(b.jaxpr, sin_cost) for b in eqn.params["branches"]]
            flops += max(c["flops"] for c in counts)
            other += max(c["other"] for c in counts)
            continue
        if subs:
            for s in subs:
                c = count_jaxpr(s.jaxpr if isinstance(s, jc.ClosedJaxpr) else s, sin_cost)
                flops += c["flops"]
                other += c["other"]
            continue
        out = eqn.outvars[0].aval
        size = float(np.prod(out.shape)) if out.shape else 1.0
        floating = np.issubdtype(np.dtype(out.dtype), np.floating)
        if name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            k = np.prod([eqn.invars[0].aval.shape[d] for d in lc])
            flops += 2 * size * k
        elif name in ("reduce_sum", "reduce_max", "reduce_min") and floating:
            inp = float(np.prod(eqn.invars[0].aval.shape))
            flops += inp - size
        elif name in ("sin", "cos") and floating:
            flops += sin_cost * size
        elif name == "integer_pow" and floating:
            flops += (abs(eqn.params["y"]) - 1) * size
        elif name in _FLOP_PRIMS and floating:
            flops += size
        elif name not in ("broadcast_in_dim", "reshape", "squeeze", "convert_element_type", "copy",
                          "slice", "concatenate", "transpose", "iota", "stack"):
            other += size
    return dict(flops=flops, other=other)
