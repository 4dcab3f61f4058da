"""Experiments: single runs, run folders, Monte Carlo sweeps and their executors."""
