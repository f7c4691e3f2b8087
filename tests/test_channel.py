"""The imperfect channel (delay, dropout, quantisation, noise) against a numpy reference.

`reference_run` below is a separate implementation of the grid semantics in plain
numpy (README, "Imperfect channels"); nothing of etc_jax is used in it. The
random draws are reproduced from the documented derivation with jax.random only:
scenario r's key fold_in(key, r), step k's key fold_in(key_r, k), dropout
uniforms from fold_in(., 0) with shape (N,), noise from fold_in(., 1) with shape
(2, N)."""

import functools

import jax
import numpy as np
import pytest

import etc_jax as ej

G, LENGTH, DAMPING = 9.8, 4.0, 0.1


def pendulum(x, v):
    return -(G / LENGTH) * np.sin(x) - DAMPING * v


def documented_draws(key, r, k, n):
    step = jax.random.fold_in(jax.random.fold_in(key, r), k)
    u = np.asarray(jax.random.uniform(jax.random.fold_in(step, 0), (n,), np.float64))
    z = np.asarray(jax.random.normal(jax.random.fold_in(step, 1), (2, n), np.float64))
    return u, z


def split_apply(L, own, received):
    """L_ii own_i + sum_{j != i} L_ij received_j."""
    off = L - np.diag(np.diag(L))
    return np.diag(L) * own + off @ received


def reference_run(L, k, x, v, x0, v0, *, mechanism, T, dt, delay_steps=0, dropout=0.0, quantisation=0.0,
                  noise=0.0, key=None, r=0, gain=2.0, rho=0.1, adaptive=None):
    """One scenario on the grid with the channel's semantics; returns counts and states."""
    n = len(x)
    n_steps = int(round(T / dt))
    y = {"x": np.array(x, float), "v": np.array(v, float), "x0": float(x0), "v0": float(v0)}
    if mechanism == "adaptive":
        p = adaptive
        y.update(w=np.zeros(n), c=np.ones(n) * p["c0"], d=np.ones(n) * p["d0"])

    def draws(step):
        if key is None:
            return np.zeros(n), np.zeros((2, n))
        return documented_draws(key, r, step, n)

    def q(a):
        return quantisation * np.round(a / quantisation) if quantisation > 0 else a

    def measured(z):
        return y["x"] + noise * z[0], y["v"] + noise * z[1]

    def sent(z):
        xm, vm = measured(z)
        return {"x": q(xm), "v": q(vm)} if mechanism != "adaptive" else {"x": q(xm)}

    sent0 = sent(draws(0)[1])
    own = dict(sent0)
    delivered = []  # delivered[j]: what receivers hold of broadcasts of steps <= j

    def heard(j):
        return sent0 if j < 0 else delivered[j]

    triggers = np.zeros(n, int)
    lost = np.zeros(n, int)
    for step in range(n_steps):
        u_drop, z = draws(step)
        xm, vm = measured(z)
        rec = heard(step - 1 - delay_steps)
        if mechanism == "adaptive":
            qx = split_apply(L, own["x"], rec["x"]) + k * (own["x"] - y["x0"])
            fires = (own["x"] - xm) ** 2 >= np.abs(y["d"]) * qx**2
        else:
            zx = split_apply(L, own["x"], rec["x"]) + k * (own["x"] - y["x0"])
            zv = split_apply(L, own["v"], rec["v"]) + k * (own["v"] - y["v0"])
            fires = (own["x"] - xm) ** 2 + (own["v"] - vm) ** 2 >= rho * (0.12 * zx**2 + 0.18 * zv**2)
        if step == 0:
            fires[:] = True
        new = sent(z)
        own = {name: np.where(fires, new[name], own[name]) for name in own}
        drop = fires & (step > 0) & (u_drop < dropout)
        prev = heard(step - 1)
        delivered.append({name: np.where(fires & ~drop, new[name], prev[name]) for name in own})
        triggers += fires
        lost += drop
        rec = heard(step - delay_steps)
        nx, nv = noise * z[0], noise * z[1]

        def rhs(s):
            out = {"x": s["v"], "x0": s["v0"], "v0": pendulum(s["x0"], s["v0"])}
            if mechanism == "adaptive":
                qx = split_apply(L, own["x"], rec["x"]) + k * (own["x"] - s["x0"])
                a, b, g, dl = p["alpha"], p["beta"], p["gamma"], p["delta"]
                u = -a * s["c"] * qx - a * s["w"]
                out.update(w=-g * s["w"] - b * s["c"] * qx,
                           c=(b - a) * (own["x"] - s["x0"]) * qx + dl * (b**2 - a**2) / b * s["w"] * qx,
                           d=-p["xi"] * qx**2)
            else:
                neighbours = split_apply(L, own["x"] + own["v"], rec["x"] + rec["v"])
                u = -gain * (neighbours + k * ((s["x"] + nx - s["x0"]) + (s["v"] + nv - s["v0"])))
            out["v"] = pendulum(s["x"], s["v"]) + u
            return out

        k1 = rhs(y)
        k2 = rhs({m: y[m] + dt / 2 * k1[m] for m in y})
        k3 = rhs({m: y[m] + dt / 2 * k2[m] for m in y})
        k4 = rhs({m: y[m] + dt * k3[m] for m in y})
        y = {m: y[m] + dt / 6 * (k1[m] + 2 * k2[m] + 2 * k3[m] + k4[m]) for m in y}
    return {"triggers": triggers, "lost": lost, **y}


ADAPTIVE = dict(alpha=1.0, beta=30.0, gamma=35.0, delta=13.67, c0=1.0, d0=0.1,
                xi=np.array([0.5, 0.2, 0.4, 0.3, 0.5, 0.6]))


# A directed graph: agent i receives from i - 1 (a ring, weight 1) and agent 4 also
# from agent 1 (weight 2); the leader pins agent 1. Not symmetric.
DIGRAPH = np.eye(6) - np.roll(np.eye(6), 1, axis=1)
DIGRAPH[3, 0], DIGRAPH[3, 3] = -2.0, 3.0
DIGRAPH_PINNING = np.array([1.5, 0, 0, 0, 0, 0])


def arrays(n, seed, directed=False):
    rng = np.random.default_rng(seed)
    lap, pin = (DIGRAPH, DIGRAPH_PINNING) if directed else ej.paper_graph("G1")
    return dict(laplacian=lap, pinning=pin, x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))


def mechanism(kind):
    return ej.AdaptiveETM() if kind == "adaptive" else ej.ConstantThresholdETM(rho=0.1, gain=2.0)


def compare(ours, a, ref, b):
    np.testing.assert_array_equal(np.asarray(ours.triggers)[b], ref["triggers"])
    np.testing.assert_array_equal(np.asarray(ours.lost)[b], ref["lost"])
    np.testing.assert_allclose(np.asarray(ours.final_state.x)[b], ref["x"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ours.final_state.v)[b], ref["v"], rtol=1e-9, atol=1e-12)


T, DT = 0.4, 1e-3


@pytest.mark.parametrize("directed", [False, True], ids=["undirected", "directed"])
@pytest.mark.parametrize("kind", ["constant_threshold", "adaptive"])
def test_delay_matches_numpy_reference(kind, directed):
    a = arrays(3, seed=1, directed=directed)
    assert directed == (not np.allclose(a["laplacian"], a["laplacian"].T))
    delays = np.array([0, 3, 20])  # steps, one per scenario: a grid is a batch axis
    sc = ej.Scenario.from_arrays(**a, directed=directed)
    ours = ej.simulate(sc, mechanism(kind), T=T, dt=DT, channel=ej.Channel(delay=delays * DT))
    for b, d in enumerate(delays):
        ref = reference_run(a["laplacian"], a["pinning"], a["x"][b], a["v"][b], a["leader_x"][b],
                            a["leader_v"][b], mechanism=kind, T=T, dt=DT, delay_steps=int(d),
                            adaptive=ADAPTIVE)
        compare(ours, a, ref, b)
    assert np.asarray(ours.triggers).sum() > 3 * 6 + 3  # more than the t = 0 broadcasts
    # The delay changes what happens (so an ignored channel would fail above).
    ideal = ej.simulate(sc, mechanism(kind), T=T, dt=DT)
    assert np.abs(np.asarray(ideal.final_state.x)[2] - np.asarray(ours.final_state.x)[2]).max() > 1e-9


@pytest.mark.parametrize("kind", ["constant_threshold", "adaptive"])
def test_every_effect_at_once_matches_numpy_reference(kind):
    a = arrays(2, seed=2)
    key = jax.random.key(7)
    channel = ej.Channel(delay=2 * DT, dropout=0.3, quantisation=0.01, noise=1e-3)
    ours = ej.simulate(ej.Scenario.from_arrays(**a), mechanism(kind), T=T, dt=DT, channel=channel, key=key)
    for b in range(2):
        ref = reference_run(a["laplacian"], a["pinning"], a["x"][b], a["v"][b], a["leader_x"][b],
                            a["leader_v"][b], mechanism=kind, T=T, dt=DT, delay_steps=2, dropout=0.3,
                            quantisation=0.01, noise=1e-3, key=key, r=b, adaptive=ADAPTIVE)
        compare(ours, a, ref, b)
    assert np.asarray(ours.lost).sum() > 0


def leaves(res):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(res)]


def test_zero_effects_are_bit_identical_to_the_ideal_channel():
    a = arrays(2, seed=3)
    sc = ej.Scenario.from_arrays(**a)
    mech = ej.ConstantThresholdETM(rho=0.1)
    ideal = ej.simulate(sc, mech, T=T, dt=DT)
    # Scenario 0 has every effect at 0 while scenario 1 has all of them on.
    channel = ej.Channel(delay=[0, 2 * DT], dropout=[0, 0.5], quantisation=[0, 0.01], noise=[0, 1e-3])
    mixed = ej.simulate(sc, mech, T=T, dt=DT, channel=channel, key=jax.random.key(0))
    for x, y in zip(leaves(ideal), leaves(mixed)):
        np.testing.assert_array_equal(x[0], y[0])
    assert not np.array_equal(np.asarray(ideal.triggers)[1], np.asarray(mixed.triggers)[1])
    for x, y in zip(leaves(ideal), leaves(ej.simulate(sc, mech, T=T, dt=DT, channel=ej.Channel()))):
        np.testing.assert_array_equal(x, y)


def test_dropout_one_is_a_delay_beyond_the_horizon():
    sc = ej.Scenario.from_arrays(**arrays(2, seed=4))
    mech = ej.ConstantThresholdETM(rho=0.1, gain=2.0)
    dropped = ej.simulate(sc, mech, T=T, dt=DT, channel=ej.Channel(dropout=1.0), key=jax.random.key(1))
    late = ej.simulate(sc, mech, T=T, dt=DT, channel=ej.Channel(delay=2 * T))
    np.testing.assert_array_equal(np.asarray(dropped.triggers), np.asarray(late.triggers))
    np.testing.assert_array_equal(np.asarray(dropped.final_state.x), np.asarray(late.final_state.x))
    np.testing.assert_array_equal(np.asarray(dropped.lost), np.asarray(dropped.triggers) - 1)
    np.testing.assert_array_equal(np.asarray(late.lost), 0)


def documented_uniforms(key, batch, steps, n):
    """(steps, batch, N): the dropout uniforms u(k, i) of every step and scenario
    (`documented_draws`, all at once)."""
    def one(k, r):
        step = jax.random.fold_in(jax.random.fold_in(key, r), k)
        return jax.random.uniform(jax.random.fold_in(step, 0), (n,), np.float64)

    return np.asarray(jax.vmap(jax.vmap(one, (None, 0)), (0, None))(np.arange(steps), np.arange(batch)))


@pytest.mark.parametrize("kind", ["constant_threshold", "adaptive"])
def test_each_lost_broadcast_is_the_documented_draw(kind):
    # Broadcast by broadcast: agent i's broadcast at step k >= 1 of scenario r is lost
    # exactly where u(k, i) < p, u the documented uniforms (module docstring). A run of
    # n steps is a prefix of a longer one (the same program: T is an argument), so the
    # losses at step k are lost(k + 1 steps) - lost(k steps), taken at every step where
    # someone broadcast. The adaptive ETM starts from a small threshold (d0) so that it
    # broadcasts often, at dt = 1e-3 (at 1e-2 its fast transient diverges).
    a = arrays(8, seed=9)
    sc = ej.Scenario.from_arrays(**a)
    mech = ej.AdaptiveETM(d0=1e-5) if kind == "adaptive" else mechanism(kind)
    p, dt, steps, key = 0.5, 1e-3, 200, jax.random.key(12)
    channel = ej.Channel(dropout=p)
    whole = ej.simulate(sc, mech, T=steps * dt, dt=dt, channel=channel, key=key, record_every=1)
    assert not whole.diverged.any()
    fired = np.moveaxis(np.asarray(whole.trajectory.broadcasts)[:, 1:], 1, 0)  # (steps, batch, N), step k
    assert set(np.unique(fired)) <= {0, 1} and (fired[0] == 1).all()

    @functools.cache
    def after(n):  # (triggers, lost) after n steps
        res = ej.simulate(sc, mech, T=n * dt, dt=dt, channel=channel, key=key)
        return np.asarray(res.triggers), np.asarray(res.lost)

    u = documented_uniforms(key, 8, steps, 6)
    np.testing.assert_array_equal(u[7, 3], documented_draws(key, 3, 7, 6)[0])
    busy = [k for k in range(1, steps) if fired[k].any()]
    for k in busy:
        (t0, l0), (t1, l1) = after(k), after(k + 1)
        np.testing.assert_array_equal(t1 - t0, fired[k], err_msg=f"broadcasts at step {k}")
        np.testing.assert_array_equal(l1 - l0, (fired[k] == 1) & (u[k] < p), err_msg=f"losses at step {k}")
    np.testing.assert_array_equal(whole.lost, ((fired[1:] == 1) & (u[1:] < p)).sum(axis=0))
    # The check can tell p from a neighbour of it: broadcasts were lost and kept, and
    # some were kept with p <= u < 1.1 p.
    sent = fired[1:] == 1
    assert (sent & (u[1:] < p)).sum() > 10 and (sent & (u[1:] >= p)).sum() > 10
    assert (sent & (u[1:] >= p) & (u[1:] < 1.1 * p)).sum() >= 2


def test_loss_fraction_is_within_binomial_error():
    sc = ej.Scenario.from_arrays(**arrays(4, seed=5))
    p = 0.3
    res = ej.simulate(sc, ej.Continuous(gain=2.0), T=1.0, dt=1e-2, channel=ej.Channel(dropout=p),
                      key=jax.random.key(2))
    sent = (np.asarray(res.triggers) - 1).sum()  # every broadcast after t = 0
    assert sent == 4 * 6 * 99
    fraction = np.asarray(res.lost).sum() / sent
    assert abs(fraction - p) < 4 * np.sqrt(p * (1 - p) / sent)


def test_one_key_one_run_whatever_the_chunks_and_mechanism():
    a = arrays(20, seed=6)
    sc = ej.Scenario.from_arrays(**a)
    channel = ej.Channel(dropout=0.4, noise=1e-3)
    key = jax.random.key(3)
    mech = ej.ConstantThresholdETM(rho=0.1, gain=2.0)
    whole = ej.simulate(sc, mech, T=0.2, dt=1e-2, channel=channel, key=key)
    again = ej.simulate(sc, mech, T=0.2, dt=1e-2, channel=channel, key=key, max_batch=16)
    for x, y in zip(leaves(whole), leaves(again)):
        np.testing.assert_array_equal(x, y)
    alone = ej.simulate(sc.take(5), mech, T=0.2, dt=1e-2, channel=channel,
                        key=jax.random.fold_in(key, 5)[None])
    np.testing.assert_array_equal(np.asarray(alone.triggers), np.asarray(whole.triggers)[5])
    other = ej.simulate(sc, mech, T=0.2, dt=1e-2, channel=channel, key=jax.random.key(4))
    assert not np.array_equal(np.asarray(other.lost), np.asarray(whole.lost))
    # Common random numbers: mechanisms that both broadcast at every step lose the same ones.
    a1 = ej.simulate(sc, ej.Continuous(gain=2.0), T=0.2, dt=1e-2, channel=channel, key=key)
    a2 = ej.simulate(sc, ej.Periodic(period=1e-2, gain=3.0), T=0.2, dt=1e-2, channel=channel, key=key)
    np.testing.assert_array_equal(np.asarray(a1.lost), np.asarray(a2.lost))


def one_scenario():
    lap, pin = ej.paper_graph("G1")
    rng = np.random.default_rng(8)
    return lap, pin, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), 0.3, -0.2


def hand_step(lap, pin, x, v, x0, v0, gain, held_x, held_v, mx, mv, dt):
    """One Euler step of the baseline controller from held values (own = received
    at t = 0) and the agents' measured own states mx, mv."""
    u = -gain * (lap @ (held_x + held_v)) - gain * pin * ((mx - x0) + (mv - v0))
    return x + dt * v, v + dt * (pendulum(x, v) + u)


def test_quantisation_hand_computed_first_step_and_held_multiples():
    lap, pin, x, v, x0, v0 = one_scenario()
    delta, dt = 0.05, 1e-2
    sc = ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=x, v=v, leader_x=x0, leader_v=v0)
    res = ej.simulate(sc, ej.Continuous(gain=2.0), T=dt, dt=dt, method="euler",
                      channel=ej.Channel(quantisation=delta))
    qx, qv = delta * np.round(x / delta), delta * np.round(v / delta)
    assert not np.allclose(qx, x)
    x1, v1 = hand_step(lap, pin, x, v, x0, v0, 2.0, qx, qv, x, v, dt)
    np.testing.assert_allclose(np.asarray(res.final_state.x), x1, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(res.final_state.v), v1, rtol=1e-12)
    # Held values after some steps, from the step core itself.
    from etc_jax.problem import channel as ch
    from etc_jax.simulation.step import HardGate, grid_step, initial_carry
    from etc_jax.execution.options import ExecutionOptions
    import jax.numpy as jnp
    mech = ej.ConstantThresholdETM(rho=0.1, gain=2.0).prepared(6, sc.dtype, None)
    plan, links = ch.prepare(ej.Channel(quantisation=delta, delay=2 * dt), None, dt, 10, 1, sc.dtype)
    link = (plan, jax.tree_util.tree_map(lambda a: a[0], links))
    carry = initial_carry(sc, mech, HardGate(), (), dt, jnp.zeros((), jnp.int32), jnp.full(6, -1), link)
    for _ in range(10):
        carry, _ = grid_step(sc, mech, HardGate(), (), dt, 1e6, "rk4", ExecutionOptions(), carry, link=link)
        for values in (carry.held, carry.channel.delivered, carry.channel.history):
            for a in jax.tree_util.tree_leaves(values):
                a = np.asarray(a) / delta
                np.testing.assert_allclose(a, np.round(a), atol=1e-9)


def test_noise_hand_computed_first_step():
    lap, pin, x, v, x0, v0 = one_scenario()
    sigma, dt = 0.01, 1e-2
    key = jax.random.key(11)
    sc = ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=x, v=v, leader_x=x0, leader_v=v0)
    res = ej.simulate(sc, ej.Continuous(gain=2.0), T=dt, dt=dt, method="euler",
                      channel=ej.Channel(noise=sigma), key=key)
    _, z = documented_draws(key, 0, 0, 6)
    mx, mv = x + sigma * z[0], v + sigma * z[1]
    # The t = 0 broadcasts are the measurements; the own feedback term uses them too.
    x1, v1 = hand_step(lap, pin, x, v, x0, v0, 2.0, mx, mv, mx, mv, dt)
    np.testing.assert_allclose(np.asarray(res.final_state.x), x1, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(res.final_state.v), v1, rtol=1e-12)
    ideal = hand_step(lap, pin, x, v, x0, v0, 2.0, x, v, x, v, dt)[1]
    assert np.abs(ideal - v1).max() > 1e-6


@pytest.mark.parametrize("kwargs, message", [
    (dict(delay=-0.1), "Channel.delay must be nonnegative"),
    (dict(dropout=1.5), "Channel.dropout must be a probability"),
    (dict(dropout=-0.1), "Channel.dropout must be a probability"),
    (dict(quantisation=-1.0), "Channel.quantisation must be nonnegative"),
    (dict(noise=-1e-3), "Channel.noise must be nonnegative"),
    (dict(noise=float("nan")), "Channel.noise must be finite"),
    (dict(delay="0.1"), "Channel.delay must be a number"),
    (dict(dropout=True), "Channel.dropout must be a number"),
    (dict(noise=[[0.1]]), "Channel.noise must be a number or one value per scenario"),
])
def test_bad_channel_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ej.Channel(**kwargs)


def test_simulate_checks_delay_key_and_batch():
    sc = ej.paper_scenario("G1")
    mech = ej.Continuous()
    with pytest.raises(ValueError, match="delay must be a multiple of the step dt"):
        ej.simulate(sc, mech, T=0.1, dt=1e-2, channel=ej.Channel(delay=0.015))
    with pytest.raises(ValueError, match="key is required"):
        ej.simulate(sc, mech, T=0.1, dt=1e-2, channel=ej.Channel(noise=0.1))
    with pytest.raises(ValueError, match="key must be"):
        ej.simulate(sc, mech, T=0.1, dt=1e-2, channel=ej.Channel(noise=0.1), key=3)
    with pytest.raises(ValueError, match="channel must be an etc_jax.Channel"):
        ej.simulate(sc, mech, T=0.1, dt=1e-2, channel=0.1)
    batch = ej.Scenario.from_arrays(**arrays(3, seed=0))
    with pytest.raises(ValueError, match="the channel parameters have 2"):
        ej.simulate(batch, mech, T=0.1, dt=1e-2, channel=ej.Channel(delay=[0.0, 0.01]))
    # Without random draws the key is not needed (and ignored).
    ej.simulate(sc, mech, T=0.1, dt=1e-2, channel=ej.Channel(delay=0.02, quantisation=0.1))


# -- sweeps ------------------------------------------------------------------------------
SWEEP = {
    "name": "tiny_channel", "seed": 1, "replicates": 3, "T": 0.1, "dt": 0.01, "chunk": 64,
    "topology": {"family": "erdos_renyi", "agents": 5, "p": 0.6, "informed": 2},
    "channel": [{"dropout": [0.0, 0.5], "noise": 1e-3}, {"delay": {"choice": [0.0, 0.02]}}],
    "mechanism": [{"kind": "continuous", "gain": 2.0},
                  {"kind": "periodic", "period": 0.01, "gain": 3.0}],
}


def test_sweep_channel_columns_and_common_random_numbers(tmp_path):
    from etc_jax.sweep import parse_config, run_sweep

    result = run_sweep(parse_config(SWEEP, source="tiny.toml"), tmp_path, progress=False)
    runs, agents, summary = result.runs, result.agents, result.summary
    for column in ("channel_delay", "channel_dropout", "channel_quantisation", "channel_noise", "lost"):
        assert column in runs
    assert "lost" in agents
    # The grid values (dropout 0 and 0.5) are summary keys; a drawn delay is not.
    assert {"channel_dropout", "channel_noise"} <= set(summary) and "channel_delay" not in summary
    assert set(runs["channel_delay"]) == {0.0, 0.02}
    assert len(runs) == 2 * (2 * 3 + 3)
    # Both mechanisms broadcast at every step: the same replicate loses the same broadcasts.
    key = ["channel_dropout", "channel_delay", "replicate"]
    a = runs[runs["mechanism"] == "continuous"].set_index(key)["lost"].sort_index()
    b = runs[runs["mechanism"] == "periodic"].set_index(key)["lost"].sort_index()
    np.testing.assert_array_equal(a.to_numpy(), b.to_numpy())
    assert a.sum() > 0
    lost_half = runs[(runs["channel_dropout"] == 0.5)]["lost"].sum()
    assert lost_half > 0 and runs[runs["channel_dropout"] == 0.0]["lost"].sum() == 0
    np.testing.assert_array_equal(agents.groupby(["mechanism", "channel_dropout", "channel_delay",
                                                  "replicate"])["lost"].sum().to_numpy(),
                                  runs.groupby(["mechanism", "channel_dropout", "channel_delay",
                                                "replicate"])["lost"].sum().to_numpy())
    # The figures show the tables: the channel curves' settled rates, broadcasts and gaps.
    import figure_data
    from etc_jax.sweep import plots

    checked = figure_data.check_sweep_figures(result.out_dir, plots)
    assert "channel_delay" in checked


@pytest.mark.parametrize("channel, message", [
    ({"delay": 0.015}, "tiny.toml: channel.delay = 0.015 is not a multiple of dt = 0.01"),
    ({"delay": {"uniform": [0.0, 0.1]}}, "tiny.toml: channel.delay can only be drawn with choice"),
    ({"dropout": 1.5}, "tiny.toml: channel.dropout Channel.dropout must be a probability"),
    ({"noise": [-1.0, 0.0]}, "tiny.toml: channel.noise Channel.noise must be nonnegative"),
    ({"jitter": 0.1}, "tiny.toml: channel.jitter is not a known key"),
    ({"noise": "high"}, "tiny.toml: channel.noise must be a number"),
    ({"noise": []}, "tiny.toml: channel.noise must not be an empty list"),
])
def test_sweep_channel_config_errors(channel, message):
    from etc_jax.sweep import ConfigError, parse_config

    with pytest.raises(ConfigError, match="^" + message.replace(".", r"\.").replace("(", r"\(")):
        parse_config({**SWEEP, "channel": channel}, source="tiny.toml")
