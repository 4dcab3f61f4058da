"""``dpafsa reproduce``: the paper's Sec. 4.1 experiments, compared with its numbers, as a report.

Steps (all under ``out_dir``)::

    runs/paper-open-<method>/       single runs, obstacle-free (paper Fig. 6):
                                    milp, hungarian-dp, dpaf-sa and static (SPA)
    runs/paper-obstacles-<method>/  single runs, obstacle-rich (Fig. 7): hungarian-dp, dpaf-sa
    montecarlo/                     paired Monte Carlo compare on paper-obstacles, dpaf-sa vs
                                    hungarian-dp (Fig. 8, Table 5), by
                                    :mod:`dpafsa.experiments.montecarlo`
    traps/apf-trap/, traps/apf-cup/ paired Monte Carlo compares of dpaf-sa, hungarian-dp and
                                    static in the potential-field traps (not in the paper: where
                                    DPAF-SA's escape makes the difference)
    centre/<reading>/               the claim runs again under the other allocation reference
                                    (reading A: every method on the centroid; B: each preset's),
                                    only those whose reference differs (:mod:`.centre`)
    figures/                        overlays of E(t) of the single runs
    reproduce.json                  claims, tables and timings as data
    report.md, report.html          written last (:mod:`dpafsa.viz.report`)

Resumable: a run folder whose ``scenario.yaml`` and dpafsa version match is
reused, and the Monte Carlo engine resumes its own folder.  The report files
of an earlier invocation are deleted before anything runs and the new ones
are written atomically at the very end, so an interrupted reproduce never
leaves a report that looks complete.

The paper's numbers come from ``dpafsa/data/paper_results.json`` (typed in
from the paper, MODEL.md sec. 11); they are only compared against, never
used to produce ours.  Every claim verdict is computed from our numbers by
the rule :data:`CLAIM_RULE`.

Modules: :mod:`.plan` (what runs), :mod:`.claims` (claim rule and verdicts),
:mod:`.defaults` (values the paper leaves open, from the scenario files'
comments), :mod:`.runs` (single runs and their reuse), :mod:`.context` and
:mod:`.sections` (report content), :mod:`.driver` (:func:`reproduce`),
:mod:`.studies` (the studies beside the paper's experiments, a list the driver
loops over): :mod:`.centre` ("Allocation reference: both readings"; folder
``centre/``), :mod:`.traps` (the potential-field traps; folder ``traps/``),
:mod:`.allocation` (``--allocation-study``: "Where allocation matters", paired
allocators under sensing noise and latency; folder ``allocation/``; a package:
``cells`` plan and cells, ``goal`` Goal and claims, ``report`` figures and
section), :mod:`.safety` (``--safety-study``: "Guaranteed separation", the
safety filter on random dense scenes; folder ``safety/``).
"""

from dpafsa.experiments.reproduce.claims import (
    ALPHA,
    CLAIM_RULE,
    ClaimResult,
    evaluate_claims,
    load_paper_results,
)
from dpafsa.experiments.reproduce.defaults import OpenDefault, open_defaults, scan_yaml_comments
from dpafsa.experiments.reproduce.driver import ReproduceResult, reproduce
from dpafsa.experiments.reproduce.plan import (
    DEFAULT_TRIALS,
    MC_METHODS,
    OBSTACLE_METHODS,
    OBSTACLE_SCENARIO,
    OPEN_METHODS,
    OPEN_SCENARIO,
    PAPER_NAMES,
    QUICK_OVERRIDES,
    QUICK_TRIALS,
    REPLAY_FRAMES,
    TABLE5_METRICS,
    TRAP_METHODS,
    TRAP_SCENARIOS,
    ReproduceError,
)
from dpafsa.experiments.reproduce.runs import (
    SingleRun,
    SingleRunTask,
    axis_settle_times,
    code_fingerprint,
    run_single,
    run_singles,
)
from dpafsa.experiments.reproduce.sections import build_report_data, identical_outcomes
from dpafsa.experiments.reproduce.tables import claims_table

__all__ = [
    "ALPHA",
    "CLAIM_RULE",
    "DEFAULT_TRIALS",
    "MC_METHODS",
    "OBSTACLE_METHODS",
    "OBSTACLE_SCENARIO",
    "OPEN_METHODS",
    "OPEN_SCENARIO",
    "PAPER_NAMES",
    "QUICK_OVERRIDES",
    "QUICK_TRIALS",
    "REPLAY_FRAMES",
    "TABLE5_METRICS",
    "TRAP_METHODS",
    "TRAP_SCENARIOS",
    "ClaimResult",
    "OpenDefault",
    "ReproduceError",
    "ReproduceResult",
    "SingleRun",
    "SingleRunTask",
    "axis_settle_times",
    "build_report_data",
    "claims_table",
    "code_fingerprint",
    "evaluate_claims",
    "identical_outcomes",
    "load_paper_results",
    "open_defaults",
    "reproduce",
    "run_single",
    "run_singles",
    "scan_yaml_comments",
]
