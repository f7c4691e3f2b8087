"""How a batch runs (devices, chunks, the batch-last evaluator), never what it computes: may import only core."""
