"""Sweeps and batch execution: expansion into cases, executors (local pool, Slurm, PBS), collection."""
