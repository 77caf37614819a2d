"""The trial engine: the safety filter, the compiled tick, the reference engine, the trial loop."""
