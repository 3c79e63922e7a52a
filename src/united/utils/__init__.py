"""Framework utilities: instantiation at the edges, run bookkeeping, checkpoints, sweep summaries."""
