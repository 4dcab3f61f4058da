"""``dpafsa bench``: the headline benchmarks, as a list of sections (wall times, not tests).

Every figure is reported beside a yardstick measured in the same run on the
same machine, and the ratio between them, so results compare across machines
(ours have measured 3x apart in absolute times):

- whole runs and the per-step cost: the naive NumPy loop of
  :mod:`dpafsa.bench.naive` (the same law on the same scenario, no
  compilation; it flies the same trajectory);
- allocation: ``scipy.optimize.linear_sum_assignment`` on the same cost matrices;
- end-to-end experiments (``dpafsa compare``, ``dpafsa reproduce``, the HIL
  companion): the naive loop's measured trial time, scaled to the same work.

Each row (:func:`dpafsa.bench.record.row`): ``name``, ``median``, ``p99`` (max
over repeats where few), ``unit``, ``target``, ``yardstick`` (name),
``yardstick_value`` (same unit), ``ratio`` (yardstick / ours: how many times
faster than the yardstick; for the SA row, ours / scipy: how many times slower
than the exact solver), ``host``.

Adding a benchmark: write a function ``(Yardsticks) -> list[dict]`` of rows
and append a :class:`Section` to :data:`SECTIONS`; nothing else changes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

from dpafsa.bench import end_to_end, runs
from dpafsa.bench.record import host_info

__all__ = ["SECTIONS", "Section", "Yardsticks", "run_benchmarks"]


class Yardsticks:
    """The yardsticks of one ``dpafsa bench``, each measured once, when a section first asks.

    ``repeats`` is the timed repetitions of the full runs (the naive loop gets
    half of them, at least one).
    """

    def __init__(self, *, repeats: int = 3) -> None:
        self.repeats = repeats

    @functools.cached_property
    def naive_run_s(self) -> float:
        """The naive loop's wall time for one paper-obstacles flight (hungarian-dp) [s]."""
        return runs.bench_naive(repeats=max(1, self.repeats // 2))["median_s"]

    @functools.cached_property
    def step(self) -> dict:
        """The per-step row (ours beside the naive loop's step, static allocation)."""
        return runs.bench_step()

    @property
    def naive_step_us(self) -> float:
        """The naive loop's cost of one control step [us]."""
        return self.step["yardstick_value"]


@dataclass(frozen=True)
class Section:
    """One part of ``dpafsa bench``: a name, its rows, and whether ``--quick`` skips it.

    ``run(yardsticks) -> list[dict]`` returns rows (:func:`dpafsa.bench.record.row`).
    ``end_to_end`` sections start processes (``dpafsa compare``, ``reproduce``,
    ``hil demo``) and take minutes; ``--quick`` leaves them out.
    """

    name: str
    run: Callable[[Yardsticks], list[dict]]
    end_to_end: bool = False


#: The sections of ``dpafsa bench``, in the order they run and are printed.
SECTIONS: list[Section] = [
    Section("sa_reallocation", lambda y: [runs.bench_sa_reallocation()]),
    Section("full_runs", lambda y: runs.bench_full_runs(repeats=y.repeats, naive_s=y.naive_run_s)),
    Section("step", lambda y: [y.step]),
    Section("compare", lambda y: [end_to_end.bench_compare(y.naive_run_s)], end_to_end=True),
    Section("sweep", lambda y: [end_to_end.bench_sweep(y.naive_run_s)], end_to_end=True),
    Section("reproduce", lambda y: [end_to_end.bench_reproduce(y.naive_run_s)], end_to_end=True),
    Section("hil_cycle", lambda y: [end_to_end.bench_hil_cycle(y.naive_step_us)], end_to_end=True),
    Section("hil_fleet_codec", lambda y: _hil_fleet(flights=False)),
    Section("hil_fleet", lambda y: _hil_fleet(flights=True), end_to_end=True),
    Section("envs", lambda y: _envs()),
    Section("live_view", lambda y: [_logs().bench_live_publish()]),
    Section("mcap", lambda y: _logs().bench_mcap(), end_to_end=True),
]


def _hil_fleet(*, flights: bool) -> list[dict]:
    from dpafsa.hil.bench import bench_fleet

    rows = bench_fleet(flights=flights)
    return [r for r in rows if ("codec" in r["name"]) != flights]  # codec rows once


def _envs() -> list[dict]:
    from dpafsa.envs.bench import bench_envs

    return bench_envs()


def _logs():
    from dpafsa.bench import logs

    return logs


def run_benchmarks(
    *, repeats: int = 3, experiments: bool = True, sections: list[Section] | None = None
) -> list[dict]:
    """The rows of every section of ``dpafsa bench`` (default :data:`SECTIONS`), with the host.

    ``experiments=False`` skips the end-to-end sections (compare, reproduce,
    HIL), which start processes and take about two minutes together.
    """
    host = host_info()
    yardsticks = Yardsticks(repeats=repeats)
    results = []
    for section in SECTIONS if sections is None else sections:
        if section.end_to_end and not experiments:
            continue
        results.extend(section.run(yardsticks))
    for r in results:
        r["host"] = host
    return results
