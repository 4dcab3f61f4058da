"""The public Python API of dpafsa: scenarios, runs, comparisons, sweeps and their figures.

Everything here is also available at the top of the package (``dpafsa.run``
is ``dpafsa.api.run``); the command line is built on these functions, so a
script and ``dpafsa run`` / ``compare`` / ``sweep`` with the same arguments
give the same numbers, bit for bit. Names not listed in ``__all__`` (here and
in the subpackages) carry no stability promise.

Importing this module imports pydantic and PyYAML (the scenario layer) but
not matplotlib, plotly, pymavlink or dask: the plot functions import
matplotlib when called, and a Dask executor imports dask when created.
"""

from dpafsa.allocation.registry import Allocator, register_allocator
from dpafsa.api._experiments import Comparison, Sweep, compare, sweep
from dpafsa.api._plots import plot_boxplots, plot_error_overlay, plot_run
from dpafsa.api._run import RunResult, RunTrajectory, run
from dpafsa.api._scenario import load_scenario
from dpafsa.experiments.results_folder import ExperimentError
from dpafsa.experiments.run_folder import RunFolderError
from dpafsa.methods import MethodSpec, register_method
from dpafsa.metrics import Metrics
from dpafsa.scenario import ScenarioConfig, ScenarioError, list_scenarios
from dpafsa.types import Assignment, Status, Trajectory

__all__ = [
    "Allocator",
    "Assignment",
    "Comparison",
    "ExperimentError",
    "MethodSpec",
    "Metrics",
    "RunFolderError",
    "RunResult",
    "RunTrajectory",
    "ScenarioConfig",
    "ScenarioError",
    "Status",
    "Sweep",
    "Trajectory",
    "compare",
    "list_methods",
    "list_scenarios",
    "load_scenario",
    "plot_boxplots",
    "plot_error_overlay",
    "plot_run",
    "register_allocator",
    "register_method",
    "run",
    "sweep",
]


def list_methods() -> list[tuple[str, str]]:
    """The method presets ``method=`` accepts, built-in and registered.

    Returns
    -------
    list of (str, str)
        ``(name, description)`` pairs in registration order (the paper's
        four first, then plug-ins and methods registered in this process).
    """
    from dpafsa.methods import METHODS

    return [(name, spec.description) for name, spec in METHODS.items()]
