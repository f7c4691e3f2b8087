"""Tuning mechanism parameters with optax, through the smoothed simulator.

Objective, over a fixed training batch of random scenarios:

    loss = mean broadcast fraction + penalty * mean late excess

where the broadcast fraction is the soft broadcast count per agent per step
(`etc_jax.simulation.smooth`) and the late excess is the mean over t >= target of
log1p(relu(e(t)/tol - 1)), zero exactly when a run settles (e <= tol) by the
target time. Each tuned parameter lives in a box [low, high] through a sigmoid
(or, for a `log` box, a sigmoid in log space); Adam moves the unconstrained
variables; the temperature of the soft trigger is annealed geometrically. Every iterate is
scored in the exact simulator on the training batch (broadcast fraction +
penalty * fraction not settled by the target) and the best one is kept.

Training replicates are numbered from TRAIN_OFFSET, so that they never coincide
with the evaluation replicates 0..R-1 (the ones a sweep of the same config uses).

Layer rule (jobs, with etc_jax.score): may import everything but the command lines.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .simulation.simulator import grid_steps, simulate
from .simulation.smooth import smooth_rollout

__all__ = ["Box", "TuneSettings", "TRAIN_OFFSET", "fit"]

TRAIN_OFFSET = 1_000_000


@dataclasses.dataclass(frozen=True)
class Box:
    low: float
    high: float
    log: bool = False

    def to_value(self, z):
        u = jax.nn.sigmoid(z)
        if self.log:
            return jnp.exp(math.log(self.low) + (math.log(self.high) - math.log(self.low)) * u)
        return self.low + (self.high - self.low) * u

    def to_free(self, value):
        """The unconstrained variable of `value`, clipped 1e-3 inside the box."""
        value = min(max(value, self.low), self.high)
        if self.log:
            u = (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        else:
            u = (value - self.low) / (self.high - self.low) if self.high > self.low else 0.5
        u = min(max(u, 1e-3), 1 - 1e-3)
        return math.log(u / (1 - u))


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    boxes: dict  # parameter -> Box
    target: float  # settling target time (s)
    penalty: float
    steps: int
    learning_rate: float
    temperature: tuple  # (start, end), annealed geometrically
    train_replicates: int


def _loss_fn(base, scenarios, settings: TuneSettings, *, T, dt, tol, method):
    n_steps = grid_steps(T, dt)
    scenarios.check_step(dt)  # a switching scenario's dwell time on the grid
    n = scenarios.n_agents
    batch = scenarios.batch_size
    names = list(settings.boxes)

    def loss(free, temperature):
        values = {name: settings.boxes[name].to_value(free[name]) for name in names}
        mech = dataclasses.replace(base, **values).prepared(n, scenarios.dtype, batch)
        mech.check_scenario(scenarios)  # host-side, on the concrete scenarios (e.g. gain=None)
        run = jax.vmap(lambda sc, m: smooth_rollout(sc, m, dt, temperature, settings.target, tol,
                                                    n_steps=n_steps, method=method))
        metrics = run(scenarios, mech)
        fraction = metrics.broadcasts.sum(axis=-1) / (n * n_steps)
        objective = jnp.mean(fraction) + settings.penalty * jnp.mean(metrics.late_excess)
        return objective, (jnp.mean(fraction), jnp.mean(metrics.late_excess), jnp.mean(metrics.diverged),
                           values)

    return loss


def _start(base, name, box):
    value = getattr(base, name)
    if value is None:  # e.g. gain=None (the spectral default): start mid-box
        return box.to_value(0.0).item()
    return float(value)


def exact_objective(mechanism, scenarios, settings: TuneSettings, *, T, dt, tol, method="rk4"):
    """The objective the relaxation stands for, in the exact simulator:
    (broadcast fraction, fraction of runs NOT settled by the target time).

    The tuning score is broadcast fraction + penalty * unsettled fraction."""
    res = simulate(scenarios, mechanism, T=T, dt=dt, method=method, tol=tol)
    n_steps = grid_steps(T, dt)
    fraction = float(np.mean(np.asarray(res.triggers).sum(axis=-1)) / (scenarios.n_agents * n_steps))
    on_time = np.asarray(res.settled) & (np.asarray(res.settling_time) <= settings.target)
    return fraction, float(1.0 - on_time.mean())


def fit(base, scenarios, settings: TuneSettings, *, T, dt, tol, method="rk4", log=None):
    """Adam on the smoothed objective; every iterate is scored in the exact
    simulator on the training batch, and the best-scoring one is returned.

    Trade-off taken: the frozen-gate gradient sees the broadcast count well but the
    settling constraint poorly (a run that loses stability early gives it no
    gradient), so Adam can walk into unstable thresholds; the gradient proposes,
    the exact simulator disposes. Returns (tuned parameter values, history rows).
    """
    loss = _loss_fn(base, scenarios, settings, T=T, dt=dt, tol=tol, method=method)
    grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    free = {name: jnp.asarray(box.to_free(_start(base, name, box)), scenarios.dtype)
            for name, box in settings.boxes.items()}
    # Gradients through soft gates are heavy-tailed: non-finite entries are zeroed
    # (below), the norm is clipped, then Adam.
    optimiser = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(settings.learning_rate))
    state = optimiser.init(free)
    start, end = settings.temperature
    history = []
    best = (math.inf, None)
    for step in range(settings.steps):
        fraction_done = step / max(1, settings.steps - 1)
        temperature = start * (end / start) ** fraction_done
        (value, (broadcast, excess, diverged, values)), g = grad(free, jnp.asarray(temperature, scenarios.dtype))
        values = {name: float(v) for name, v in values.items()}
        exact_fraction, unsettled = exact_objective(dataclasses.replace(base, **values), scenarios, settings,
                                                    T=T, dt=dt, tol=tol, method=method)
        score = exact_fraction + settings.penalty * unsettled
        row = {"step": step, "temperature": temperature, "loss": float(value),
               "broadcast_fraction": float(broadcast), "late_excess": float(excess),
               "diverged_fraction": float(diverged), "exact_broadcast_fraction": exact_fraction,
               "exact_unsettled_fraction": unsettled, "exact_score": score, **values,
               "gradient_finite": all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))}
        history.append(row)
        if log is not None:
            log(row)
        if score < best[0]:
            best = (score, values)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        updates, state = optimiser.update(g, state)
        free = optax.apply_updates(free, updates)
    return best[1], history


# -- the tuning job: config, training, evaluation in the exact simulator -----------

TUNE_KEYS = {"parameters", "target", "penalty", "steps", "learning_rate", "temperature", "train_replicates"}


def load_tune_config(path):
    """A sweep config with one topology, agent count, dt and mechanism block, plus a
    [tune] table. Returns (SweepConfig, TuneSettings)."""
    from .sweep.config import parse_config
    from .sweep.reader import ConfigError, TableReader, read_toml

    data, source = read_toml(path)
    if "tune" not in data:
        raise ConfigError(f"{source}: tune is required (a [tune] table)")
    raw = data.pop("tune")
    config = parse_config(data, source=source)
    p = TableReader(source)
    if len(config.topologies) != 1 or len(config.topologies[0].agents) != 1 or len(config.dt) != 1:
        p.fail("topology", "must be one block with one agent count, and dt one value, for tuning")
    if len(config.mechanisms) != 1:
        p.fail("mechanism", "must be exactly one block for tuning (the untuned starting point)")
    if config.method == "dopri5":  # the smoothed simulator steps once per grid step
        p.fail("method", "must be 'rk4' or 'euler' for tuning (the smoothed simulator has a fixed step)")
    spec = config.mechanisms[0]
    if spec.grid or spec.drawn:
        p.fail("mechanism[0]", "must have fixed values only (no grid, no draws) for tuning")
    raw = p.table("tune", raw)
    p.known("tune", raw, TUNE_KEYS)
    numeric = {f.name for f in dataclasses.fields(spec.cls) if not f.metadata.get("static", False)}
    params = p.table("tune.parameters", raw.get("parameters", {}))
    if not params:
        p.fail("tune.parameters", "must name at least one parameter to tune")
    boxes = {}
    for name, bounds in params.items():
        key = f"tune.parameters.{name}"
        if name not in numeric:
            p.fail(key, f"is not a numeric parameter of {spec.cls.__name__}; those are: {', '.join(sorted(numeric))}")
        log = isinstance(bounds, dict)
        if log:
            p.known(key, bounds, {"log"})
            bounds = bounds.get("log")
        low, high = p.interval(key, bounds)
        if log and low <= 0:
            p.fail(key, f"needs a positive range on a log scale, got {bounds}")
        if not low < high:
            p.fail(key, f"must have low < high, got {bounds}")
        boxes[name] = Box(low, high, log)
        try:
            spec.cls(**{**spec.fixed, name: low})
            spec.cls(**{**spec.fixed, name: high})
        except ValueError as err:
            p.fail(key, str(err))
    target = p.number("tune.target", raw.get("target", 0.8 * config.T), positive=True)
    if target >= config.T:
        p.fail("tune.target", f"= {target} must be below T = {config.T}")
    temperature = raw.get("temperature", [1e-3, 1e-6])
    if not (isinstance(temperature, list) and len(temperature) == 2):
        p.fail("tune.temperature", f"must be [start, end], got {temperature!r}")
    temperature = tuple(p.number("tune.temperature", t, positive=True) for t in temperature)
    settings = TuneSettings(
        boxes=boxes,
        target=target,
        penalty=p.number("tune.penalty", raw.get("penalty", 10.0), positive=True),
        steps=p.integer("tune.steps", raw.get("steps", 60), minimum=1),
        learning_rate=p.number("tune.learning_rate", raw.get("learning_rate", 0.1), positive=True),
        temperature=temperature,
        train_replicates=p.integer("tune.train_replicates", raw.get("train_replicates", 32), minimum=1),
    )
    return config, settings


def run_tuning(config, settings: TuneSettings, out_dir=None, *, progress=True):
    """Fit, then evaluate defaults and tuned values on fresh replicates with the
    exact simulator (a two-mechanism sweep). Returns (tuned values, sweep result)."""
    import json
    from pathlib import Path

    import pandas as pd

    from .sweep.config import MechanismSpec
    from .sweep.plan import sample_scenarios
    from .sweep.runner import run_sweep

    out = Path(out_dir) if out_dir is not None else Path("results") / "tune" / config.name
    out.mkdir(parents=True, exist_ok=True)
    spec = config.mechanisms[0]
    topology = config.topologies[0]
    with jax.enable_x64(config.dtype == "float64"):
        replicates = TRAIN_OFFSET + np.arange(settings.train_replicates)
        scenarios, _ = sample_scenarios(config, topology, topology.agents[0], replicates)
        log = (lambda row: print(f"step {row['step']:4d}  loss {row['loss']:.5f}  broadcast "
                                 f"{row['broadcast_fraction']:.4f}  late {row['late_excess']:.4f}  "
                                 f"diverged {row['diverged_fraction']:.2f}  exact score "
                                 f"{row['exact_score']:.4f} (broadcast {row['exact_broadcast_fraction']:.4f}, "
                                 f"unsettled {row['exact_unsettled_fraction']:.2f})  "
                                 + "  ".join(f"{k}={row[k]:.4g}" for k in settings.boxes))) if progress else None
        tuned, history = fit(spec.cls(**spec.fixed), scenarios, settings, T=config.T, dt=config.dt[0],
                             tol=config.tol, method=config.method, log=log)
    pd.DataFrame(history).to_csv(out / "history.csv", index=False)
    tuned_spec = MechanismSpec(kind=spec.kind, label=f"{spec.label} tuned", fixed={**spec.fixed, **tuned},
                               drawn={}, grid={})
    evaluation = dataclasses.replace(config, mechanisms=(spec, tuned_spec), reference=spec.label)
    result = run_sweep(evaluation, out, progress=progress)
    block = "\n".join(['[[mechanism]]', f'kind = "{spec.kind}"', f'label = "{tuned_spec.label}"']
                       + [f"{k} = {v!r}" if isinstance(v, str) else f"{k} = {v:.6g}"
                          for k, v in tuned_spec.fixed.items()])
    (out / "tuned.toml").write_text(f"# tuned by benchmarks.tune from {config.source}\n{block}\n")
    (out / "tuning.json").write_text(json.dumps(
        {"source": config.source, "settings": dataclasses.asdict(settings), "tuned": tuned,
         "train_replicates": [int(TRAIN_OFFSET), int(TRAIN_OFFSET + settings.train_replicates - 1)],
         "evaluation_replicates": [0, config.replicates - 1]}, indent=2, default=str))
    return tuned, result
