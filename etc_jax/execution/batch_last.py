"""The batch-last map the simulator runs its scenarios with, for tools that measure
or extend it.

`vmap_last(fun, size)` is `fun` over `size` scenarios stored in the last axis of
each leaf (the layout in which XLA:CPU vectorises over the batch); `vector_sin`
and `vector_cos` are the sin and cos it uses, written in elementwise arithmetic
(a benchmark counting a step's operations counts theirs). The contract of each is
its docstring; `simulate` needs none of them called by hand.
"""

from ._batch_last import vector_cos, vector_sin, vmap_last

__all__ = ["vmap_last", "vector_sin", "vector_cos"]
