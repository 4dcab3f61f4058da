"""Imported by the forkserver of :class:`~dpafsa.experiments.executors.ProcessExecutor`: warms it.

The forkserver imports this module once, before it forks any worker
(``multiprocessing.set_forkserver_preload``).  Importing it runs
:func:`dpafsa.experiments.warmup.warm_worker`, so every worker forked from
the server starts with dpafsa imported and the trial kernels loaded from
numba's cache, and then freezes the garbage collector's view of everything
loaded (:func:`gc.freeze`, as the Python documentation advises before
forking): the workers' collections and the server's own exit then skip those
millions of objects instead of walking them (the exit-time collection alone
took about half a second).  Nothing is written.  A failed or interrupted
warm-up is ignored: the workers then load what they need on their first
trial, as spawned ones do.

Not meant to be imported anywhere else (the warm-up is its side effect).
"""

from __future__ import annotations

import gc


def _preload() -> None:
    try:
        from dpafsa.experiments.warmup import warm_worker

        warm_worker()
    except (Exception, KeyboardInterrupt):  # noqa: BLE001 - never stop the forkserver
        pass
    gc.freeze()


_preload()
