"""Fixtures shared by several test files (the suite's costliest set-ups, computed once)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest


@pytest.fixture
def cli_in_process(monkeypatch, capsys):
    """``dpafsa ARGS`` run by the console entry point (``dpafsa.cli.main``) in this process.

    Returns a :class:`subprocess.CompletedProcess` (exit status, stdout, stderr) like
    ``subprocess.run([sys.executable, "-m", "dpafsa.cli", ...])`` does, without the
    ~2 s of a new interpreter importing numpy, numba and the compiled kernels.  Used
    where a test is about what the command does, not about a fresh process (tests of
    bit-for-bit reproduction in another process keep a subprocess).  ``cwd``: the
    working directory of the command.  The working directory and the SIGINT / SIGTERM
    handlers (``hil fly`` installs its own) are restored afterwards.
    """
    from dpafsa.cli import main

    def run(*args, cwd=None) -> subprocess.CompletedProcess:
        args = [str(a) for a in args]
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        with monkeypatch.context() as m:
            m.setattr(sys, "argv", ["dpafsa", *args])
            if cwd is not None:
                m.chdir(cwd)
            capsys.readouterr()  # what earlier steps of the test printed is not ours
            try:
                with pytest.raises(SystemExit) as exc:
                    main()
            finally:
                for sig, handler in handlers.items():
                    signal.signal(sig, handler)
            cap = capsys.readouterr()
        return subprocess.CompletedProcess(args, exc.value.code, cap.out, cap.err)

    return run


@pytest.fixture(scope="session")
def quick_reproduce(tmp_path_factory):
    """One ``reproduce(quick=True, trials=2)`` folder for test_report.py and test_browser.py.

    ``(out, ReproduceResult)``.  test_report.py re-runs reproduce in this folder (resume
    and CLI tests); each re-run rewrites the same complete folder and report.
    """
    from dpafsa.experiments.reproduce import reproduce

    out = tmp_path_factory.mktemp("reproduce")
    return out, reproduce(out, quick=True, trials=2, workers=1, progress=False)
