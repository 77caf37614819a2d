"""Many synthetic studies at once: the executor, the metrics-only path, power, sweeps."""
