"""Calibration (``dpafsa calibrate``): fit a scenario's open continuous parameters to targets.

A *search space* (:class:`dpafsa.scenario.calibration.CalibrationSpace`:
scenario paths with a range and a scale) and *targets*
(:class:`dpafsa.scenario.calibration.CalibrationTargets`: a statistic of a
Monte Carlo metric of a method, a value, a tolerance and a weight) go in.
Every *evaluation* is one configuration of the parameters, run as a paired
Monte Carlo comparison (:func:`dpafsa.experiments.montecarlo.prepare_compare`)
of the methods the targets name, in its own resumable compare folder, through
the executor given (this process, local workers or Dask; bit-identical).

Distance
--------
For target i with statistic m_i (over the trials of its method), value v_i,
tolerance tol_i and weight w_i, ``z_i = (m_i - v_i) / tol_i`` and::

    distance = sqrt( sum_i w_i z2_i / sum_i w_i ),
    z2_i     = (1 - f_i) z_i^2 + f_i P^2

Undefined values are never silently 0:

- T_Conv and T_Settle of a trial that never converged are *censored* at the
  run length ``sim.t_end_s`` of that evaluation (the true time is longer):
  the statistic is taken over all trials with t_end for those, and
  ``z2_i = z_i^2``.  This keeps the metric monotone (not converging is
  always worse than converging late), which the search needs.
- Any other metric undefined in a fraction f_i of the trials (F_RMSE of a
  run that never converged, D_Min to obstacles without obstacles): the
  statistic is over the defined trials and
  ``z2_i = (1 - f_i) z_i^2 + f_i P^2`` with ``P = UNDEFINED_PENALTY = 10``
  (an undefined trial counts as ten tolerances off; undefined in every
  trial gives ``z2_i = P^2``).

``distance <= 1`` means the weighted RMS miss is within one tolerance;
status ``within_tolerance`` of a configuration means *every* target has
``|z_i| <= 1`` and no undefined (or censored) trial, otherwise
``outside_tolerance``.

Search
------
Optuna's TPE sampler (``TPESampler``: ``startup`` random start-up
evaluations, default 10 as in Optuna, then the Parzen-estimator search; its
other options at Optuna's defaults), one evaluation at a time.  With
``objectives`` (method names, API only) the study is multi-objective: one
distance per named method, over that method's targets (each weighted by its
weight, or 1 where the weight is 0), and TPE searches towards all of them at
once (Optuna's multi-objective TPE); ``distance`` and the best evaluation stay
those of the weighted targets, and :func:`ranked_by_method` re-ranks the same
evaluations for any one method.
Before evaluation n the sampler is rebuilt with the seed
``SeedSequence([seed, n]).generate_state(1)[0]``; TPE ignores running
trials, so the configuration of evaluation n is a function of the seed and
the finished evaluations 0..n-1 only: the same seed and number of
evaluations give the same configurations and distances, whether the run was
interrupted and resumed or not, and whatever executor ran the trials.  The
Monte Carlo root seed of every evaluation is the same ``seed`` (common
random numbers: all configurations fly the same randomised starts, so
differences between them are not sampling noise).

Study storage and resume
------------------------
The study is an Optuna ``JournalStorage`` file (``study.journal``, study
name ``"calibrate"``) in the output folder, opened with
``load_if_exists=True``.  Rerunning the same command resumes: finished
evaluations are read back (not re-run), an evaluation left running by an
interrupted process is finished with its stored parameters (its Monte Carlo
folder resumes at the last finished trial), and ``--evals`` may grow.  A
configuration that is valid at both ends of every range but not in
combination (two searched values constrained together) stops the run with
one line and is marked failed in the study, so that a rerun goes on with the
next configuration.  A
folder whose manifest differs in scenario, space, targets, trials, seed,
field or code is refused with one line.  Concurrent ``dpafsa calibrate``
processes on one folder are not supported: each would treat the other's
running evaluation as interrupted and TPE's suggestions would depend on the
order evaluations finish, so determinism would be lost.  To use many
machines, share the *trials* of each evaluation with ``--scheduler`` (Dask)
instead; that keeps the study sequential and bit-identical.

Results folder
--------------
::

    manifest.json        {"schema": "dpafsa.compare/1", "kind": "calibrate", "scenario",
                          "scenario_sha256", "methods", "field", "trials", "seed", "version",
                          "code", "space": [...], "targets": [...], "sampler"}
    scenario.yaml        the resolved base scenario (parameters at their file values)
    study.journal        the Optuna study (its own format; optuna can open it)
    evals/<n:04d>/       the compare folder of evaluation n
    evaluations.csv      one row per evaluation: eval, status, distance, each parameter,
                         then per target its metric value, z and n_missing
    best.json            {"status", "eval", "distance", "params", "targets": [{label, metric,
                          method, statistic, value, tolerance, weight, measured, z,
                          n_missing}], "folder", "n_evals", "seed", "trials"}
    best_scenario.yaml   the resolved scenario at the best configuration (`dpafsa run` it)
    sensitivity.csv      one row per quantity (distance, each target) x parameter:
                         spearman_rho, spearman_p, n, ped_anova_importance
    sensitivity.json     the same, plus the method notes
    figures/landscape.png  distance vs each parameter (viz.calibration)

Sensitivity: Spearman's rank correlation (:func:`scipy.stats.spearmanr`) of
each target's measured statistic and of the distance with each parameter
over the evaluations where both are defined (None when fewer than 3 or a
constant column), and Optuna's PED-ANOVA importance
(``PedAnovaImportanceEvaluator``: which parameters matter for reaching the
lowest 10 % of the distance, or of a target's ``|z|``; offline, no random
numbers).  fANOVA is not used: Optuna's implementation needs scikit-learn.

Nothing here prints; results are ``fit.CalibrationResult`` objects.

Modules: :mod:`~dpafsa.experiments.calibration.fit` (a configuration: its target
fits, distance and evaluation folder), :mod:`~dpafsa.experiments.calibration.search`
(the Optuna study, scenario groups, resume: :func:`run_calibration`) and
:mod:`~dpafsa.experiments.calibration.outputs` (sensitivity, result files, figure).
"""
