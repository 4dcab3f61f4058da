"""Result folders of experiments: atomic writes, temp-file clean-up, opening with a manifest.

An experiment folder is reused only when its manifest matches (same
scenario, methods, seed, code); files are written atomically so an
interrupted run never leaves a complete-looking result.  Split from
:mod:`dpafsa.experiments.montecarlo` (which re-exports these names).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

#: schema of a compare results folder's manifest.json
SCHEMA = "dpafsa.compare/1"


class ExperimentError(ValueError):
    """A results folder or experiment option is unusable (message is one line)."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write a text file atomically (temp file in the same folder + rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_json(path: Path) -> Any:
    """The JSON document at ``path``, or None when it is missing, unreadable or not JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


#: Temporary files of :func:`write_json` / :func:`atomic_write_text` (``.<name>.<8 random>``)
#: and of the figures (``.<stem>.partial.png``), left behind by a killed run.
_TEMP_FILE = re.compile(r"\.[^.][^/]*\.(json|csv|yaml)\.[A-Za-z0-9_]{8}|\.[^.][^/]*\.partial\.png")


def remove_temp_files(folder: Path) -> None:
    """Delete leftovers of interrupted atomic writes in ``folder`` (nothing else)."""
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        if _TEMP_FILE.fullmatch(p.name) and p.is_file():
            p.unlink(missing_ok=True)


def open_results_folder(out: Path, manifest: dict, *, compare_keys: Sequence[str]) -> dict | None:
    """Check that ``out`` can hold ``manifest``'s experiment; return the old manifest or None.

    A missing or empty folder is new.  A folder with files but no manifest,
    a manifest of another schema or kind, or one whose ``compare_keys``
    differ is refused with a one-line :class:`ExperimentError`.
    """
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"--out: {out} is a file, not a folder")
    mpath = out / "manifest.json"
    if not mpath.exists():
        if out.is_dir() and any(not p.name.startswith(".") for p in out.iterdir()):
            raise ExperimentError(
                f"--out: {out} is not empty and not a dpafsa results folder (no manifest.json); "
                "use another folder"
            )
        return None
    old = read_json(mpath)
    if not isinstance(old, dict) or old.get("schema") != SCHEMA:
        raise ExperimentError(
            f"--out: {out} is not a dpafsa results folder ({mpath.name} is unreadable "
            "or of another schema); "
            "use another folder"
        )
    if old.get("kind") != manifest["kind"]:
        raise ExperimentError(
            f"--out: {out} holds a dpafsa {old.get('kind')!r} experiment, "
            f"not a {manifest['kind']!r}; "
            "use another folder"
        )
    differ = [k for k in compare_keys if old.get(k) != manifest.get(k)]
    if "scenario_sha256" in differ and {"seed", "field"} & set(differ):
        differ.remove("scenario_sha256")  # the resolved YAML holds run.seed and run.field
    if differ:
        labels = {"scenario_sha256": "scenario", "code": "dpafsa code or library versions"}
        names = ", ".join(labels.get(k, k) for k in differ)
        raise ExperimentError(
            f"--out: {out} holds results of a different experiment ({names} differ); "
            "use another folder"
        )
    return old


#: Manifest keys that must match for a compare folder to be resumed.


def atomic_figure(path: Path, draw: Callable[[Path], Any]) -> None:
    """Draw a figure with ``draw(tmp_path)`` and move it to ``path`` only when complete."""
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        draw(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def trial_index(path: Path) -> int | None:
    """The trial number of a ``trial-NNNN.json`` file name (None for other names)."""
    m = re.fullmatch(r"trial-(\d{4,})\.json", path.name)
    return int(m.group(1)) if m else None


def csv_cell(v: Any) -> str:
    """One CSV cell: empty for None, ``repr`` for floats (round-trips exactly), else ``str``."""
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """Write ``header`` and ``rows`` (cells by :func:`csv_cell`) to ``path`` atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([csv_cell(v) for v in row])
    atomic_write_text(path, buf.getvalue())
