"""Plug-ins through the ``dpafsa.plugins`` entry point (examples/dpafsa-greedy)."""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dpafsa-greedy"


def _install(root: Path, module_src: Path | str, name: str = "greedy") -> Path:
    """A minimal installed distribution on a path entry: the module plus its dist-info."""
    root.mkdir(parents=True, exist_ok=True)
    pkg = root / f"dpafsa_{name}"
    pkg.mkdir()
    if isinstance(module_src, Path):
        shutil.copy(module_src, pkg / "__init__.py")
    else:
        (pkg / "__init__.py").write_text(module_src)
    info = root / f"dpafsa_{name}-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: dpafsa-{name}\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[dpafsa.plugins]\n{name} = dpafsa_{name}\n")
    return root


def _dpafsa(path: Path, *args: str, cwd: Path):
    env = {**os.environ, "PYTHONPATH": str(path)}
    return subprocess.run(
        [sys.executable, "-m", "dpafsa.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    src = EXAMPLE / "src" / "dpafsa_greedy" / "__init__.py"
    return _install(tmp_path_factory.mktemp("site"), src)


def test_greedy_example_allocator_against_a_brute_force_greedy() -> None:
    from dpafsa import methods
    from dpafsa.allocation import registry

    spec = importlib.util.spec_from_file_location(
        "dpafsa_greedy_test", EXAMPLE / "src" / "dpafsa_greedy" / "__init__.py"
    )
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
        assert methods.METHODS["greedy-dp"].allocator == "greedy"
        alloc = registry.make_allocator("greedy")
        rng = np.random.default_rng(0)
        for _ in range(50):
            n, s = int(rng.integers(1, 6)), int(rng.integers(6, 8))
            cost = rng.uniform(0, 100, size=(n, s))
            got = alloc.allocate(cost, None, rng=rng).slot_of
            # oracle: the pairs sorted by cost, taken when both ends are free
            want = np.full(n, -1)
            used = set()
            for _c, i, j in sorted(
                (cost[i, j], i, j) for i, j in itertools.product(range(n), range(s))
            ):
                if want[i] < 0 and j not in used:
                    want[i] = j
                    used.add(j)
            np.testing.assert_array_equal(got, want)
    finally:
        registry._REGISTRY.pop("greedy", None)
        methods.METHODS.pop("greedy-dp", None)


def test_plugin_method_runs_end_to_end_and_on_worker_processes(plugin_path, tmp_path) -> None:
    r = _dpafsa(plugin_path, "run", "paper-open", "--method", "greedy-dp", "--set",
                "sim.t_end_s=6", "--no-figures", "--out", "run", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["method"] == "greedy-dp"
    r = _dpafsa(plugin_path, "compare", "paper-open", "--methods", "greedy-dp,hungarian-dp",
                "--trials", "2", "--workers", "2", "--set", "sim.t_end_s=4", "--no-figures",
                "--out", "cmp", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "cmp" / "trials.csv").read_text().splitlines()
    assert sum(row.startswith("greedy-dp,") for row in rows) == 2
    trial = json.loads((tmp_path / "cmp" / "trials" / "greedy-dp" / "trial-0000.json").read_text())
    assert trial["code"]["plugins"] == "greedy=dpafsa-greedy 0.1.0"  # in the fingerprint


def test_a_broken_plugin_is_named_when_its_method_is_asked_for(tmp_path) -> None:
    path = _install(tmp_path / "site", "raise RuntimeError('no licence file')\n", name="broken")
    r = _dpafsa(path, "run", "paper-open", "--method", "broken-dp", cwd=tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "plug-in broken failed" in lines[0] and "no licence file" in lines[0]
    r = _dpafsa(path, "compare", "paper-open", "--methods", "broken-dp", "--out", "c", cwd=tmp_path)
    assert r.returncode == 2 and "plug-in broken failed" in r.stderr, r.stderr
    r = _dpafsa(path, "run", "paper-open", "--set", "sim.t_end_s=2", "--no-figures", "--out", "ok",
                cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr  # the built-in methods still work


def test_a_registered_field_flies_from_a_scenario_file_with_the_safety_filter(monkeypatch) -> None:
    """A plug-in field (no compiled parameters) named in a scenario: the same pipeline
    (here with the safety filter) as the built-in field it copies; unknown names fail."""
    from dataclasses import replace

    from dpafsa.fields import CotangentField, potentials, register_field

    # the registration lasts for this test only (other tests list the known fields)
    monkeypatch.setattr(potentials, "_REGISTRY", dict(potentials._REGISTRY))
    from dpafsa.scenario import ScenarioError, build_problem, load_scenario
    from dpafsa.sim import simulate

    @register_field("test-plug-in-cotangent")
    class PlugIn(CotangentField):
        def _kernel_params(self):
            return None

    over = ["run.method=hungarian-dp", "sim.t_end_s=20", "safety.filter=decentralized",
            "safety.margin_obs_m=6.0"]  # fmt: skip
    cfg = load_scenario("paper-obstacles", overrides=over)
    mine = load_scenario(
        "paper-obstacles", overrides=[*over, "run.field=test-plug-in-cotangent",
                                      f"field.params={{k: {cfg.field.cotangent.k}}}"]
    )  # fmt: skip
    prob = build_problem(mine, method="hungarian-dp", field=None, rng=None)
    assert isinstance(prob.field, PlugIn) and prob.field.r_o_m == cfg.vehicles.radius_m
    a = simulate(prob, rng=np.random.default_rng(0))
    b = simulate(
        replace(prob, field=build_problem(cfg, rng=None).field), rng=np.random.default_rng(0)
    )
    assert a.safety["modified"] == b.safety["modified"] > 0
    np.testing.assert_allclose(a.trajectory.p, b.trajectory.p, rtol=1e-12, atol=1e-9)
    with pytest.raises(ScenarioError, match=r"run\.field: got 'nosuch'; allowed: 'classic'"):
        load_scenario("paper-obstacles", overrides=["run.field=nosuch"])
    with pytest.raises(ScenarioError, match=r"field\.test-plug-in-cotangent.*unknown parameter"):
        build_problem(
            load_scenario("paper-obstacles", overrides=["run.field=test-plug-in-cotangent",
                                                        "field.params={k: 5.0, q: 1.0}"]),
            rng=None,
        )  # fmt: skip
