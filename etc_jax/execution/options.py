"""How a simulation is executed: `ExecutionOptions`, passed as `simulate(..., options=...)`.

None of these changes the semantics: every switch gives the same trigger counts and
states equal up to rounding (tests/test_options.py), and the defaults are what the
benchmarks measured fastest (README, "Performance"; benchmarks/perf.py measures
each switch). They are an argument, not module settings, so that two calls in one
process can differ and nothing is read from global state while tracing; the
options object is hashable and part of the compilation key.
"""

from __future__ import annotations

import dataclasses

from ._batch_last import DEFAULT_UNROLL_CONTRACTION

__all__ = ["ExecutionOptions"]


@dataclasses.dataclass(frozen=True)
class ExecutionOptions:
    """Execution switches of the simulator (defaults: the fastest measured).

    - `batch_last`: the batch axis is the last axis inside the scan
      (`etc_jax.execution._batch_last.vmap_last`); False: `jax.vmap` (batch axis first).
    - `vector_math`: sin/cos from elementwise arithmetic, which vectorises, instead
      of libm calls (`etc_jax.execution._batch_last.vector_sin`; only with `batch_last`):
      about 1 ulp apart from libm.
    - `stage_loop`: RK4's four stages as a loop of four iterations, for at most
      `stage_loop_max_agents` agents. Measured with one Laplacian per scenario
      (README, "Larger dense networks"): the loop is 1.1-4.3x faster for the
      rules with the baseline controller from N = 6 to 64 and changes the
      adaptive ETM by at most 8% up to N = 50 (1.2x faster at 12); at 64 it costs
      the adaptive ETM 16%, at 100 it halves it. With `events="located"` the
      search's RK4 step too (`etc_jax.simulation.events._search`): 1.1-1.2x at N = 6
      (measured side by side), its rounding that of straight-line stages up to
      the last bits (the constant-threshold rule's float32 states by 4.8e-7).
    - `trigger_ahead`: the trigger of step k evaluated at the end of step k-1
      (`etc_jax.simulation.step.exact_step`): the same values, computed once per step.
    - `scan_unroll`: `unroll` of the scan over steps.
    - `unroll_contraction`: the largest Laplacian contraction or sum over agents
      that the batch-last evaluator writes out as elementwise sums.
    - `product_loop`: a larger Laplacian product, and a sum over more agents, as a
      loop over blocks of `unroll_contraction` agents, each written out: sums in
      index order, so that no number depends on the batch or chunk size. False:
      XLA's reduction and matrix-product kernels, whose blocking follows the array
      sizes (numbers then move with the chunk size, from N = 17); with one
      Laplacian per scenario the whole step is 1.5-2.2x slower at N = 25-50
      (`python -m benchmarks.perf --only dense`), with one shared Laplacian 1.1-1.3x
      faster at N = 32-64 and 1.5-2x at N = 128-512 (README, "Larger dense
      networks").
    - `vmap_written_out`: under `jax.vmap` (located events, `batch_last=False`), a
      dense Laplacian product over at most `unroll_contraction` agents written out
      as sums in index order (`Scenario.dense_product="sums"`, the arithmetic of the
      batch-last evaluator's written-out product); False: one matrix product, which
      `jax.vmap` makes XLA:CPU's batched product of small matrices, about 0.7 us per
      scenario at N = 6 (44 times the sums on 2048 scenarios; README, "Located
      events beside the grid").
    - `located_batch_last`: with `events="located"`, the batch-last evaluator too
      (needs `batch_last`); False: located runs use `jax.vmap`. The located step is
      nested while loops (events, cascade, root finding), and batch-last made them
      2.3 times slower than `jax.vmap` (N = 6, B = 1024, float32, measured side by
      side; README, "Located events beside the grid").
    - `located_one_loop`: with `events="located"`, one loop over located instants
      for the whole run (`etc_jax.simulation.events.located_run`: the scenarios of a batch do
      not wait for each other at every grid step, but every iteration is one for
      the whole batch); False: a scan over grid steps with a loop over the
      instants of each step inside (`located_step`). The same numbers either way;
      since the search is kept in the loop state (2026-12-18) the one loop is
      2-5x slower than the default queue on the target workload (README,
      "Located events beside the grid").
    - `located_queue`: in `located_step`, the number of scenarios that the loop over
      a step's instants takes at a time (`etc_jax.simulation.events._instants`): a step without
      events is done by its search alone and only the busy scenarios enter the
      loop; 0: the whole batch in the loop, masked. The same numbers either way.
      Measured at N = 6, B = 4096, float32 (README, "Located events beside the
      grid"): with 32, the default, 1.1-1.6x the one loop's rate before the
      search was kept in the loop state and 2-5x after; 16 was faster for the
      adaptive ETM and slower for the exponential rule and the chattering
      baseline, 64 the other way round (measured before that change).
      Not used with `located_one_loop=True`. At least 2 (or 0): a queue of
      one place rounded differently from larger ones (measured: a Zeno
      scenario's capped steps 4 instead of 5 with a cap of 2, in the batch of
      tests/test_located.py's loop test; our reading: a batch of one is
      compiled without its batch axis).
    - `located_small_queue`: once at most this many scenarios of a device's batch
      still have work in a step, the queue takes this many at a time (0: off;
      at least 2, as `located_queue`; no effect unless below `located_queue`). A chattering or Zeno scenario at the cap
      (up to `max_events_per_step` instants per step) then costs iterations of a
      few places, not of `located_queue`: the adaptive ETM's row of
      `python -m benchmarks.perf --only located` ran 1.5-1.8x faster with 4 than
      without (its time is mostly a few scenarios at the cap), the exponential
      rule's and the chattering baseline's the same side by side; the price is a
      third compilation of the instant, 4-9 s more per located program whose
      device batch is larger than `located_queue`. The same numbers either way.
    - `strict_batch_last`: raise `etc_jax.execution._batch_last.BatchLastFallback` where a
      primitive has no batch-last rule instead of falling back to `jax.vmap`
      (a diagnostic: a fallback is correct, only slower).
    """

    batch_last: bool = True
    vector_math: bool = True
    stage_loop: bool = True
    stage_loop_max_agents: int = 64
    trigger_ahead: bool = True
    scan_unroll: int = 1
    unroll_contraction: int = DEFAULT_UNROLL_CONTRACTION
    product_loop: bool = True
    vmap_written_out: bool = True
    located_batch_last: bool = False
    located_one_loop: bool = False
    located_queue: int = 32
    located_small_queue: int = 4
    strict_batch_last: bool = False

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "bool":
                if not isinstance(value, bool):
                    raise ValueError(f"ExecutionOptions.{f.name} must be True or False, got {value!r}")
            elif isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"ExecutionOptions.{f.name} must be an int, got {value!r}")
        for name, low in (("stage_loop_max_agents", 0), ("scan_unroll", 1), ("unroll_contraction", 0),
                          ("located_queue", 0), ("located_small_queue", 0)):
            if getattr(self, name) < low:
                raise ValueError(f"ExecutionOptions.{name} must be >= {low}, got {getattr(self, name)}")
        for name in ("located_queue", "located_small_queue"):
            # A queue of one place rounded differently from larger ones (our
            # reading: XLA compiles a batch of one without its batch axis), and a
            # located count moved with it.
            if getattr(self, name) == 1:
                raise ValueError(f"ExecutionOptions.{name} must be 0 (off) or >= 2, got 1")
