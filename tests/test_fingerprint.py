"""The code fingerprint covers the numerical sources and nothing else (resumable results)."""

import shutil
from pathlib import Path

import dpafsa
from dpafsa.experiments.trials import NUMERICAL_SOURCES, code_fingerprint, source_sha256

PACKAGE = Path(dpafsa.__file__).resolve().parent

#: Parts of the package that never change a trial's numbers.  Every top-level entry of
#: dpafsa/ (and of dpafsa/experiments/) is either numerical or listed here, so a new one
#: has to be classified before this test passes.
PRESENTATION = {
    "api/", "bench/", "viz/", "hil/", "logs/", "data/", "cli.py", "cli_experiments.py",
    "cli_reproduce.py", "cli_logs.py", "cli_calibrate.py", "console.py", "experiments/reproduce/",
    "experiments/warmup.py", "experiments/worker_preload.py",
    # the readings study's plan: what it runs is recorded in each calibration's manifest
    # (space, targets, overrides), which refuses a folder planned differently
    "experiments/readings.py",
}  # fmt: skip


def _entries(folder: Path, prefix: str = "") -> set[str]:
    out = set()
    for p in folder.iterdir():
        if p.name == "__pycache__" or p.name.startswith("."):
            continue
        if p.is_dir():
            out.add(f"{prefix}{p.name}/")
        elif p.suffix == ".py":
            out.add(f"{prefix}{p.name}")
    return out


def test_every_part_of_the_package_is_classified():
    entries = (_entries(PACKAGE) - {"experiments/"}) | _entries(
        PACKAGE / "experiments", "experiments/"
    )
    unclassified = entries - set(NUMERICAL_SOURCES) - PRESENTATION
    assert not unclassified, f"add to NUMERICAL_SOURCES or to PRESENTATION: {unclassified}"
    assert not set(NUMERICAL_SOURCES) & PRESENTATION


def _copy(tmp_path: Path) -> Path:
    root = tmp_path / "dpafsa"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _append(path: Path) -> None:
    path.write_text(path.read_text() + "\n# edited\n")


def test_presentation_edits_keep_the_fingerprint_and_numerical_edits_change_it(tmp_path):
    root = _copy(tmp_path)
    before = source_sha256(root)
    assert before == code_fingerprint()["source_sha256"]  # the installed sources, same bytes
    for rel in ("bench/safety.py", "bench/scale.py", "viz/report.py", "cli.py",
                "experiments/reproduce/driver.py", "hil/demo.py",
                "hil/failure_mirror.py"):  # fmt: skip
        _append(root / rel)
    assert source_sha256(root) == before
    for rel in (
        "allocation/annealing.py",
        "control/controller.py",
        "experiments/runner.py",
        "numerics/geometry.py",
    ):
        _append(root / rel)
        after = source_sha256(root)
        assert after != before
        before = after
