"""Closed-loop simulation: ``simulate(problem, rng=...) -> SimResult``."""

from dpafsa.sim.problem import Problem
from dpafsa.sim.simulate import SimResult, simulate

__all__ = ["Problem", "SimResult", "simulate"]
