"""vmap_last (the batch-last evaluation the simulator runs on) against jax.vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from etc_jax.execution._batch_last import any_in_batch, vector_cos, vector_sin, vmap_last

B = 5


def many_ops(L, x, s):
    y = L @ x + s * jnp.sin(x) - jnp.cos(x[0])
    z = jnp.stack([jnp.sum(y), jnp.max(x), jnp.min(y), jnp.prod(x[:3])])
    w = jnp.einsum("ij,jk->ik", L, L.T)[1:3]
    c, ys = lax.scan(lambda c, t: (c + L @ c * 1e-2 + t, jnp.sum(c)), x, jnp.arange(4.0))
    big = jnp.concatenate([x, x, x]).reshape(3, 6).T @ jnp.ones(3)
    flags = jnp.all(x > -3) & jnp.any(y > 0)
    return (y, z, w, jnp.diagonal(L), c, ys, jnp.where(y > 0, y, 0.0).reshape(2, 3).T, big, flags,
            jax.nn.relu(x), jnp.argmax(y), jnp.sort(x), jnp.clip(x, -0.5, 0.5), x.astype(jnp.int32))


def against_vmap(fun, args, flags):
    moved = [jnp.moveaxis(a, -1, 0) if f else a for a, f in zip(args, flags)]
    ref = jax.vmap(fun, in_axes=tuple(0 if f else None for f in flags))(*moved)
    got = jax.jit(vmap_last(fun, B, tuple(flags), vector_math=False))(*args)
    for r, g in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
        assert g.shape == r.shape[1:] + (B,)
        np.testing.assert_allclose(np.moveaxis(np.asarray(g), -1, 0), np.asarray(r), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("flags", [(True, True, True), (False, True, True), (True, True, False)])
def test_many_primitives(flags):
    rng = np.random.default_rng(0)
    L, x, s = rng.normal(size=(6, 6, B)), rng.normal(size=(6, B)), rng.normal(size=(B,))
    args = [a if f else a[..., 0] for a, f in zip((L, x, s), flags)]
    against_vmap(many_ops, args, flags)


@pytest.mark.parametrize("n", [17, 32, 40])
@pytest.mark.parametrize("flags", [(True, True), (False, True), (True, False)])
def test_large_contractions_and_reductions(flags, n):
    # Per-scenario products over more than 16 agents run as a loop over blocks of
    # 16, the last block overlapping the one before when 16 does not divide n.
    rng = np.random.default_rng(1)
    L, h = rng.normal(size=(n, n, B)), rng.normal(size=(n, B))
    args = [a if f else a[..., 0] for a, f in zip((L, h), flags)]
    against_vmap(lambda L, h: (L @ h, h @ L, L @ jnp.stack([h, 2 * h, h * h], axis=-1), jnp.sum(L, axis=1),
                               jnp.max(h)), args, flags)


def test_outputs_are_batched_even_when_constant():
    out = vmap_last(lambda x: (x + 1, jnp.float32(2.0)), B)(jnp.zeros((3, B)))
    assert out[0].shape == (3, B) and out[1].shape == (B,)
    with pytest.raises(ValueError, match="last axis"):
        vmap_last(lambda x: x, B)(jnp.zeros((3, 4)))


@pytest.mark.parametrize("dtype, ulps", [(np.float32, 2.0), (np.float64, 2.0)])
def test_vector_sin_and_cos_are_accurate(dtype, ulps):
    # The tests run with x64 on, so both precisions are available.
    x = np.concatenate([np.linspace(-20, 20, 100001), [0.0, -0.0, np.pi, 1e-30]]).astype(dtype)
    for fn, ref in ((vector_sin, np.sin), (vector_cos, np.cos)):
        got = np.asarray(jax.jit(fn)(jnp.asarray(x, dtype)))
        exact = ref(x.astype(np.longdouble))
        error = np.abs(got - exact)
        # Within `ulps` units in the last place away from the zeros of sin and cos,
        # and within one machine epsilon in absolute terms everywhere.
        away = np.abs(exact) > 1e-3
        ulp = error[away] / np.spacing(np.abs(exact[away]).astype(dtype)).astype(np.longdouble)
        assert got.dtype == dtype and ulp.max() <= ulps, (fn.__name__, float(ulp.max()))
        assert error.max() <= np.finfo(dtype).eps, (fn.__name__, float(error.max()))
    assert np.isnan(np.asarray(vector_sin(jnp.asarray([np.inf, np.nan], dtype)))).all()


def test_any_in_batch_gives_a_loop_condition_the_batch_shares():
    """A while loop on `any_in_batch(c < x)` runs, for every scenario, as many
    iterations as the batch's largest x needs (one shared, unmasked loop); alone,
    as many as its own x needs."""
    def loop(x):
        return lax.while_loop(lambda c: any_in_batch(c[0] < x), lambda c: (c[0] + 1.0, c[1] + 1), (0.0, 0))

    xs = np.array([0.5, 2.0, 4.2], np.float32)
    assert int(loop(2.0)[1]) == 2
    for batched in (jax.vmap(loop), vmap_last(loop, 3, strict=True)):
        _, iterations = batched(jnp.asarray(xs))
        np.testing.assert_array_equal(np.asarray(iterations), [5, 5, 5])
    # The condition stays unbatched under vmap_last: no select in the loop (a
    # batched condition would mask every carry with one).
    text = str(jax.make_jaxpr(vmap_last(loop, 3))(jnp.asarray(xs)))
    assert "select_n" not in text
    # Every scenario sees the batch's value (outputs are broadcast over the batch).
    np.testing.assert_array_equal(np.asarray(jax.vmap(any_in_batch)(jnp.asarray([False, True]))), [True, True])
    np.testing.assert_array_equal(np.asarray(vmap_last(any_in_batch, 2)(jnp.asarray([False, False]))),
                                  [False, False])
