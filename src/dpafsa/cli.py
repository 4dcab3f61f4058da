"""Command-line interface (thin): parse, call experiments/hil, print.

Every expected failure (bad scenario, option, folder) prints one line
``error: ...`` on stderr and exits with status 2; no tracebacks.
"""

from __future__ import annotations

import atexit
import gc
import sys
from pathlib import Path

import typer
from rich.table import Table

from dpafsa.console import LazyProgress, err, fail, out

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="dpafsa: DPAF-SA UAV-swarm formation control "
    "(simulate, compare, reproduce, fly over MAVLink).",
)
scenarios_app = typer.Typer(
    add_completion=False, help="List or show the built-in scenarios.", invoke_without_command=True
)
app.add_typer(scenarios_app, name="scenarios")


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}{unit}"
    return f"{v}{unit}"


def print_metrics(doc: dict, title: str) -> None:
    """Metrics table of one run."""
    m = doc["metrics"]
    t = Table(title=title, show_header=True)
    t.add_column("metric")
    t.add_column("value", justify="right")
    rows = [
        ("status", doc["status"]),
        ("F_RMSE [m]", _fmt(m.get("f_rmse_m"))),
        ("D_Min [m]", _fmt(m.get("d_min_m"))),
        ("  D_Min UAV-UAV [m]", _fmt(m.get("d_min_uav_m"))),
        ("  D_Min UAV-obstacle [m]", _fmt(m.get("d_min_obs_m"))),
        ("T_Conv [s]", _fmt(m.get("t_conv_s"))),
        ("T_Settle [s]", _fmt(m.get("t_settle_s"))),
        ("collisions", _fmt(m.get("collisions"))),
        ("assignment switches", _fmt(m.get("switches"))),
        (
            "alloc time median / p99 [ms]",
            f"{_fmt(doc['timing']['alloc_ms_median'])} / {_fmt(doc['timing']['alloc_ms_p99'])}",
        ),
        (
            "escape accepted / rejected",
            f"{doc['escape'].get('accepted', '-')} / {doc['escape'].get('rejected', '-')}"
            if doc["escape"]
            else "off",
        ),
        ("wall time [s]", _fmt(doc["timing"]["wall_time_s"])),
    ]
    for k, v in rows:
        t.add_row(k, str(v))
    out.print(t)


def _default_out(cfg) -> Path:
    r = cfg.run
    name = f"{cfg.name}-{r.method}" + (f"-{r.field}" if r.field else "") + f"-s{r.seed}"
    if r.trial is not None:
        name += f"-t{r.trial}"
    return Path("runs") / name


@app.command()
def run(
    scenario: str = typer.Argument(..., help="built-in scenario name or path to a scenario YAML"),
    method: str | None = typer.Option(
        None, help="dpaf-sa | hungarian-dp | static | milp (default: the file's run.method)"
    ),
    field: str | None = typer.Option(
        None, help="a registered field: cotangent, classic or a plug-in's (default: the method's)"
    ),
    seed: int | None = typer.Option(None, min=0, help="seed (default: the file's run.seed)"),
    trial: int | None = typer.Option(
        None, min=0, help="Monte Carlo trial index: applies the scenario's randomisation"
    ),
    out_dir: Path | None = typer.Option(
        None, "--out", help="run folder (default runs/<scenario>-<method>-s<seed>)"
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="override a scenario value, e.g. --set sim.t_end_s=30"
    ),
    figures: bool = typer.Option(True, help="render PNG figures"),
    force: bool = typer.Option(
        False, help="replace an existing folder even if it is not a dpafsa run folder"
    ),
    summary_only: bool = typer.Option(
        False, "--summary-only", help="write scenario.yaml and metrics.json only (no trajectory)"
    ),
    mcap: bool = typer.Option(False, "--mcap", help="also write run.mcap for Foxglove"),
    live: bool = typer.Option(
        False, "--live", help="then replay the run in real time on ws://127.0.0.1:PORT (Foxglove)"
    ),
    live_port: int = typer.Option(8765, "--live-port", min=0, max=65535, help="port of --live"),
) -> None:
    """Fly one scenario with one method; print metrics; write a run folder."""
    from dpafsa import api
    from dpafsa.experiments.run_folder import check_run_destination

    try:
        cfg = api.load_scenario(scenario, *set_, method=method, field=field, seed=seed, trial=trial)
        dest = check_run_destination(out_dir or _default_out(cfg), force=force)
        bar = LazyProgress(f"{cfg.name} / {cfg.run.method}")
        try:
            result = api.run(cfg, progress=bar)
        finally:
            bar.close()
        result.save(dest, figures=figures, force=True, trajectory=not summary_only)
        if mcap:
            from dpafsa.cli_logs import write_mcap

            write_mcap(result, dest)
    except (api.ScenarioError, api.RunFolderError, ValueError) as exc:
        fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    print_metrics(result.metrics_document(), f"{cfg.name} - {cfg.run.method} (seed {cfg.run.seed})")
    out.print(f"run folder: {dest}")
    if live:
        from dpafsa.cli_logs import serve_live

        serve_live(result, port=live_port)


@scenarios_app.callback()
def scenarios_list(ctx: typer.Context) -> None:
    """List the built-in scenarios."""
    if ctx.invoked_subcommand is not None:
        return
    from dpafsa.scenario import list_scenarios

    t = Table(title="built-in scenarios")
    t.add_column("name")
    t.add_column("description")
    for name, desc in list_scenarios():
        t.add_row(name, desc)
    out.print(t)


@scenarios_app.command("show")
def scenarios_show(name: str = typer.Argument(..., help="built-in scenario name")) -> None:
    """Print a built-in scenario's YAML (with its comments)."""
    from dpafsa.scenario import ScenarioError, scenario_text

    try:
        text = scenario_text(name)
    except ScenarioError as exc:
        fail(str(exc))
    sys.stdout.write(text)


@app.command()
def bench(
    json_path: Path | None = typer.Option(None, "--json", help="also write the results as JSON"),
    repeats: int = typer.Option(3, min=1, help="timed repetitions of the full runs"),
    quick: bool = typer.Option(
        False, "--quick", help="skip the end-to-end benchmarks (compare, reproduce, HIL: ~2 min)"
    ),
    scale: bool = typer.Option(
        False,
        "--scale",
        help="instead: allocation at N = 1,000, 4,096, 10,000 (warm, cold, shape changes, "
        "beside scipy) and the whole swarm-10k flight (real-time factor, peak memory; "
        "~10 min in all)",
    ),
    only: str | None = typer.Option(
        None, "--only", help="comma-separated section names to run (default: all); see --list"
    ),
    list_: bool = typer.Option(False, "--list", help="list the sections and exit"),
) -> None:
    """Wall times of runs, steps, SA reallocation and experiments, each beside a yardstick.

    Yardsticks are measured in the same run on the same machine: a naive NumPy
    loop of the same law on the same scenario, and scipy's linear_sum_assignment.
    """
    from dpafsa.bench.suite import SECTIONS, run_benchmarks

    if list_:
        for sec in SECTIONS:
            out.print(f"{sec.name}{'  (end to end)' if sec.end_to_end else ''}")
        return
    sections = None
    if only is not None:
        names = {sec.name: sec for sec in SECTIONS}
        wanted = [w.strip() for w in only.split(",") if w.strip()]
        bad = [w for w in wanted if w not in names]
        if bad or not wanted:
            asked = ", ".join(bad) or repr(only)
            fail(f"--only: unknown section {asked}; allowed: {', '.join(names)}")
        sections = [names[w] for w in wanted]

    if json_path is not None and not json_path.parent.is_dir():
        fail(f"--json: folder {json_path.parent} does not exist")
    if json_path is not None and json_path.is_dir():
        fail(f"--json: {json_path} is a folder; give a file name")
    if scale:
        from dpafsa.bench.scale import bench_swarm10k, swarm10k_line
        from dpafsa.bench.scale import main as scale_main

        scale_main(["--json", str(json_path)] if json_path else [])
        out.print(swarm10k_line(bench_swarm10k()))
        return
    results = run_benchmarks(
        repeats=repeats, experiments=not quick or sections is not None, sections=sections
    )
    if json_path:  # first: the numbers are kept even if printing fails
        from dpafsa.experiments.run_folder import write_json

        write_json(json_path, results)

    def num(x, fmt: str) -> str:
        return "-" if x is None else format(x, fmt)

    t = Table(title="dpafsa bench")
    for col in ("benchmark", "median", "p99 / max", "unit", "target", "yardstick", "ratio"):
        t.add_column(col)
    for r in results:
        ratio = r.get("ratio")
        t.add_row(
            r["name"],
            num(r.get("median"), ".4g"),
            num(r.get("p99"), ".4g"),
            r["unit"],
            r.get("target", ""),
            num(r.get("yardstick_value"), ".4g"),
            "-" if ratio is None else f"{ratio:.3g}x",
        )
        if r.get("message"):
            out.print(f"  {r['name']}: {r['message']}")
    out.print(t)
    for y in dict.fromkeys(f"{r['name']}: {r['yardstick']}" for r in results):
        out.print(f"  yardstick of {y}")
    out.print("ratio = yardstick / ours (times faster), except SA: ours / scipy (times slower)")


def _register_experiments() -> None:
    from dpafsa.cli_calibrate import calibrate
    from dpafsa.cli_experiments import compare, sweep
    from dpafsa.cli_logs import export
    from dpafsa.cli_reproduce import reproduce

    app.command("compare")(compare)
    app.command("sweep")(sweep)
    app.command("reproduce")(reproduce)
    app.command("calibrate")(calibrate)
    app.command("export")(export)


_register_experiments()


def _mount_hil() -> None:
    from dpafsa.hil.cli import app as hil_app

    app.add_typer(hil_app, name="hil", help="Hardware-in-the-loop over MAVLink: sim, fly, demo.")


_mount_hil()


def main() -> None:
    """Console entry point: usage errors become one ``error:`` line and exit 2."""
    # typer >= 0.20 vendors click as typer._click; older releases use click itself
    try:
        from typer._click import exceptions as cx
    except ImportError:  # pragma: no cover
        from click import exceptions as cx

    try:
        code = app(standalone_mode=False)
    except cx.NoArgsIsHelpError as exc:
        out.print(exc.ctx.get_help() if exc.ctx else "", markup=False, highlight=False)
        code = 0
    except cx.UsageError as exc:
        where = f"{exc.ctx.command_path}: " if exc.ctx else ""
        message = " ".join(exc.format_message().split())
        err.print(f"error: {where}{message}", markup=False, highlight=False, soft_wrap=True)
        code = 2
    except cx.ClickException as exc:
        err.print(f"error: {exc.format_message()}", markup=False, highlight=False, soft_wrap=True)
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        err.print("error: interrupted", markup=False, highlight=False)
        code = 130
    except typer.Exit as exc:
        code = exc.exit_code
    # numba, scipy and pydantic leave millions of objects; the interpreter's collections at
    # exit walked them for ~0.5 s.  Frozen first thing at exit (atexit, last in first out):
    # nothing there needs collecting then, and the other exit handlers and weakref
    # finalizers still run (a caller of main() that goes on, like the tests, is unaffected)
    atexit.register(gc.freeze)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
