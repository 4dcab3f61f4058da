"""The Dask executor on a real local cluster: bit-identical to a local run.

Starts ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1
(the same console scripts a multi-machine cluster uses) and tears them down.
The reference runs the same trials in this process (``SerialExecutor``);
test_experiments.py checks that local worker processes give those bits too.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from dpafsa.experiments.executors import DaskExecutor, ExecutorError, SerialExecutor
from dpafsa.experiments.montecarlo import run_compare
from dpafsa.experiments.trials import deterministic_view

pytestmark = pytest.mark.network

SCENARIO = "paper-open"
# sensing noise, neighbour latency and loss on: executors must agree bit for bit with them too
OVERRIDES = [
    "sim.t_end_s=8",
    "sim.dt_s=0.05",
    "sensing.position_sigma_m=0.5",
    "sensing.bias_sigma_m=0.3",
    "sensing.neighbour_latency_s=0.1",
    "sensing.neighbour_loss=0.1",
]
METHODS = ["dpaf-sa", "hungarian-dp", "static", "milp"]  # milp: the node budget, not wall time
TRIALS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask_cli(name: str) -> list[str]:
    """The ``dask <name>`` console script of this interpreter's environment."""
    script = Path(sys.executable).with_name("dask")
    if script.exists():
        return [str(script), name]
    return [sys.executable, "-m", f"distributed.cli.dask_{name}"]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Address of a scheduler with two single-threaded workers (started, not yet awaited)."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path_factory.mktemp("dask")
    procs: list[subprocess.Popen] = []
    common = {"stdin": subprocess.DEVNULL, "cwd": logs}
    try:
        with open(logs / "scheduler.log", "w") as log:
            procs.append(
                subprocess.Popen(
                    [
                        *_dask_cli("scheduler"),
                        "--host",
                        "127.0.0.1",
                        "--port",
                        str(port),
                        "--no-dashboard",
                    ],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    **common,
                )
            )
        for i in range(2):
            with open(logs / f"worker{i}.log", "w") as log:
                procs.append(
                    subprocess.Popen(
                        [
                            *_dask_cli("worker"),
                            address,
                            "--nthreads",
                            "1",
                            "--no-dashboard",
                            "--local-directory",
                            str(logs / f"w{i}"),
                        ],
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        **common,
                    )
                )
        yield address
    finally:
        _stop(procs[1:])  # workers first, so they do not reconnect-loop
        _stop(procs[:1])


def test_dask_cluster_bit_identical_to_a_local_run(cluster, tmp_path):
    local = tmp_path / "local"
    run_compare(
        SCENARIO,
        out=local,
        methods=METHODS,
        trials=TRIALS,
        overrides=OVERRIDES,
        executor=SerialExecutor(),  # while the cluster starts (no pool competing with it)
        figures=False,
    )

    remote = tmp_path / "dask"
    with DaskExecutor(cluster, connect_timeout_s=30) as ex:
        ex.wait_for_workers(2, timeout_s=60)
        assert ex.workers == 2 and "2 workers" in ex.description
        res = run_compare(
            SCENARIO,
            out=remote,
            methods=METHODS,
            trials=TRIALS,
            overrides=OVERRIDES,
            executor=ex,
            figures=False,
        )
        assert res.ran == len(METHODS) * TRIALS

    files = sorted(p.relative_to(local) for p in local.glob("trials/*/trial-*.json"))
    assert len(files) == len(METHODS) * TRIALS
    assert files == sorted(p.relative_to(remote) for p in remote.glob("trials/*/trial-*.json"))
    for rel in files:
        a = deterministic_view(json.loads((local / rel).read_text()))
        b = deterministic_view(json.loads((remote / rel).read_text()))
        assert a == b, rel
    assert (local / "manifest.json").read_text() == (remote / "manifest.json").read_text()


def test_unreachable_scheduler_is_one_line_error(monkeypatch):
    import distributed

    asked = []
    real_client = distributed.Client

    def client(*args, **kwargs):  # the real client, recording the timeout it was given
        asked.append(kwargs.get("timeout"))
        return real_client(*args, **kwargs)

    monkeypatch.setattr(distributed, "Client", client)
    port = _free_port()  # nothing listens here
    with pytest.raises(
        ExecutorError,
        match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:\d+ within 1 s \(",
    ):
        DaskExecutor(f"tcp://127.0.0.1:{port}", connect_timeout_s=1)
    assert asked == ["1s"]  # it gave up by the connect timeout, not by some other limit
