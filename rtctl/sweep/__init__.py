"""Robustness sweeps: many lockstep sessions over drawn parameters, on a process pool or
Dask."""
