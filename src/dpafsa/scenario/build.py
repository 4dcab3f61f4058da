"""Validated :class:`ScenarioConfig` -> :class:`dpafsa.sim.Problem` (constructed core objects)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dpafsa.allocation import make_allocator
from dpafsa.dynamics import DoubleIntegrator
from dpafsa.fields import make_field
from dpafsa.formation import ConstantVelocityLeader, WaypointLeader, make_topology
from dpafsa.methods import MethodSpec, resolve_method
from dpafsa.scenario._schema_base import _strip_prefix
from dpafsa.scenario.errors import FieldError, ScenarioError
from dpafsa.scenario.resources import check_run_size, estimate_run, memory_limit
from dpafsa.scenario.schema import ScenarioConfig
from dpafsa.scenario.seeding import run_rng, trial_rngs
from dpafsa.scenario.start_checks import close_pairs
from dpafsa.sim.problem import Problem, SlotEpoch

__all__ = ["allocation_centre", "build_problem", "prepare_run", "randomised_starts"]


class _Section:
    """Turn a core constructor's ValueError/TypeError into a ScenarioError for ``path``."""

    def __init__(self, cfg: ScenarioConfig, path: str) -> None:
        self.cfg, self.path = cfg, path

    def __enter__(self) -> None:
        return None

    def __exit__(self, typ, exc, tb) -> bool:
        if exc is None or isinstance(exc, ScenarioError):
            return False
        if isinstance(exc, ValueError | TypeError):
            raise ScenarioError(self.cfg.name, self.path, _strip_prefix(str(exc))) from exc
        return False


def _spec(cfg: ScenarioConfig, method: str | None, field: str | None) -> MethodSpec:
    name = method if method is not None else cfg.run.method
    fld = field if field is not None else cfg.run.field
    try:
        return resolve_method(name, fld)
    except ValueError as exc:
        path = "run.field" if str(exc).startswith("field") else "run.method"
        raise ScenarioError(cfg.name, path, _strip_prefix(str(exc))) from None


def plugin_field_params(name: str, cfg: ScenarioConfig) -> dict:
    """Parameters of the registered plug-in field ``name``: ``field.params`` plus the
    scenario's influence distances and vehicle radius where its class accepts them."""
    from dpafsa.fields.potentials import field_parameters

    accepted = field_parameters(name)
    f = cfg.field
    common = {
        "influence_uav_m": f.influence_uav_m,
        "influence_obs_m": f.influence_obs_m,
        "r_o_m": cfg.vehicles.radius_m,
    }
    return {**{k: v for k, v in common.items() if k in accepted}, **f.params}


def allocation_centre(cfg: ScenarioConfig, spec: MethodSpec) -> str:
    """The reference a run of ``spec`` on ``cfg`` allocates against: ``centroid`` or ``leader``.

    ``allocation.centre: method`` (the default) takes the preset's reading
    (:attr:`MethodSpec.centre`); ``centroid`` / ``leader`` in the scenario win over it.
    """
    centre = cfg.allocation.centre
    return spec.centre if centre == "method" else centre


def randomised_starts(cfg: ScenarioConfig, rng: np.random.Generator, obstacles) -> np.ndarray:
    """Monte Carlo start positions (N, 3) [m] (the ``randomisation`` section).

    Each start is the nominal one plus N(0, sigma^2) per axis.  A vehicle that
    ends closer than 2 d_min to another (the later index of the pair is
    redrawn) or closer than d_min to an obstacle is redrawn from its nominal
    start, for at most ``max_redraws`` rounds.  Draw order: one
    ``rng.normal(size=(N, 3))``, then one ``rng.normal(size=(K, 3))`` per
    round for the K offending vehicles.
    """
    rnd = cfg.randomisation
    nominal = cfg.vehicles.positions()
    sigma = rnd.initial_position_sigma_m
    sep = 2.0 * cfg.safety.d_min_m
    p = nominal + sigma * rng.normal(size=nominal.shape)
    has_obs = len(obstacles) > 0
    for _ in range(rnd.max_redraws + 1):
        bad = np.zeros(len(p), dtype=bool)
        pairs = close_pairs(p, sep)
        bad[pairs[:, 1]] = True
        if has_obs:
            bad |= obstacles.distance(p).min(axis=1) < cfg.safety.d_min_m
        idx = np.flatnonzero(bad)
        if not idx.size:
            return p
        p[idx] = nominal[idx] + sigma * rng.normal(size=(idx.size, 3))
    i = int(idx[0])
    raise ScenarioError(
        cfg.name,
        "randomisation.initial_position_sigma_m",
        f"no separated start positions after {rnd.max_redraws} redraws (vehicle {i} keeps "
        f"landing within 2 * safety.d_min_m = {sep} m of another vehicle or within "
        f"{cfg.safety.d_min_m} m of an obstacle); spread the starts or reduce sigma",
    )


def random_obstacle_field(cfg: ScenarioConfig, rng: np.random.Generator, fixed, starts):
    """``fixed`` plus the ``obstacles.random`` cylinders drawn from ``rng`` (an ObstacleSet).

    Cylinder k is drawn (centre uniform in the region, then radius uniform in
    ``radius_range_m``: two draws per attempt) until it keeps ``clearance_m`` from
    every start (exact signed distance), from every earlier random cylinder (exact,
    they share one vertical extent) and from the listed obstacles (their distance at
    points 0.5 m apart along its axis must exceed radius + clearance + 0.25 m).
    """
    from dpafsa.fields import ObstacleSet

    ro = cfg.obstacles.random
    if ro.count == 0:
        return fixed
    lo, hi = np.asarray(ro.region_min_m), np.asarray(ro.region_max_m)
    (r0, r1), (z0, z1), gap = ro.radius_range_m, ro.z_range_m, ro.clearance_m
    axis_z = np.linspace(z0, z1, max(2, int(np.ceil((z1 - z0) / 0.5)) + 1))
    pc = np.empty((ro.count, 2))  # placed centres and radii
    pr = np.empty(ro.count)
    for k in range(ro.count):
        for _ in range(ro.max_redraws):
            c = rng.uniform(lo, hi)
            r = float(rng.uniform(r0, r1))
            cand = ObstacleSet.from_lists(cylinders=[(c, r, z0, z1)])
            if cand.distance(starts).min() < gap:
                continue
            if k and np.any(np.hypot(*(pc[:k] - c).T) - r - pr[:k] < gap):
                continue
            if len(fixed):
                axis = np.column_stack(
                    [np.full_like(axis_z, c[0]), np.full_like(axis_z, c[1]), axis_z]
                )
                if fixed.distance(axis).min() < r + gap + 0.25:
                    continue
            pc[k], pr[k] = c, r
            break
        else:
            raise ScenarioError(
                cfg.name,
                "obstacles.random.count",
                f"placed only {k} of {ro.count} cylinders ({ro.max_redraws} draws for the next "
                "found no free spot); enlarge the region or reduce count, radius_range_m or "
                "clearance_m",
            )
    cyl = [(c.centre_m, c.radius_m, c.z_min_m, c.z_max_m) for c in cfg.obstacles.cylinders]
    return ObstacleSet.from_lists(
        spheres=[(sp.centre_m, sp.radius_m) for sp in cfg.obstacles.spheres],
        cylinders=cyl + [(c, r, z0, z1) for c, r in zip(pc, pr, strict=True)],
        boxes=[(b.min_m, b.max_m) for b in cfg.obstacles.boxes],
    )


def dense_obstacle_scene(cfg: ScenarioConfig, rng: np.random.Generator, fixed, starts):
    """``fixed`` plus an ``obstacles.dense`` scene drawn from ``rng`` (an ObstacleSet)."""
    from dpafsa.fields import ObstacleSet
    from dpafsa.scenario.scenes import random_dense_scene

    dn = cfg.obstacles.dense
    with _Section(cfg, "obstacles.dense"):
        scene = random_dense_scene(
            rng,
            density_per_ha=dn.density_per_ha,
            region_min_m=dn.region_min_m,
            region_max_m=dn.region_max_m,
            z_range_m=dn.z_range_m,
            kind_weights=dn.kind_weights,
            size_range_m=dn.size_range_m,
            clearance_m=dn.clearance_m,
            gap_m=dn.gap_m,
            max_draws=dn.max_draws,
            starts=starts,
        ).obstacles
    if len(fixed) == 0:
        return scene
    return ObstacleSet(
        *(np.concatenate([getattr(fixed, a), getattr(scene, a)]) for a in _OBSTACLE_ARRAYS)
    )


_OBSTACLE_ARRAYS = (
    "spheres_c",
    "spheres_r",
    "cyl_c",
    "cyl_r",
    "cyl_z0",
    "cyl_z1",
    "box_lo",
    "box_hi",
)


def build_problem(
    cfg: ScenarioConfig,
    *,
    method: str | None = None,
    field: str | None = None,
    rng: np.random.Generator | None = None,
) -> Problem:
    """Construct the core objects of one run.

    Parameters
    ----------
    cfg : a validated scenario.
    method, field : override ``cfg.run.method`` / ``cfg.run.field`` (a key of
        ``dpafsa.methods.METHODS``; ``"cotangent"`` or ``"classic"``).
    rng : ``None`` for the nominal scenario (whatever ``cfg.run.trial`` says;
        :func:`prepare_run` derives the generators from it); a Generator for
        a Monte Carlo trial, from which the ``randomisation`` section is drawn (obstacle
        jitter first when its sigma > 0, then the starts, see
        :func:`randomised_starts`).  It is used for nothing else: pass a
        separate generator to ``simulate`` (:func:`~dpafsa.scenario.seeding.trial_rngs`).

    Returns
    -------
    Problem
        ``meta`` holds the scenario name, method, field, allocator, escape flag
        and whether the starts were randomised.

    Raises
    ------
    ScenarioError
        Unknown method/field, a section the core refuses, or a run that would
        not fit in memory (:mod:`dpafsa.scenario.resources`).
    """
    if not isinstance(cfg, ScenarioConfig):
        raise TypeError(f"cfg: expected a ScenarioConfig, got {type(cfg).__name__}")
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected numpy.random.Generator or None, got {type(rng).__name__}")
    spec = _spec(cfg, method, field)
    n = cfg.n_vehicles
    try:  # the method may differ from the one the validator checked
        check_run_size(estimate_run(cfg, allocator=spec.allocator), *memory_limit())
    except FieldError as exc:
        raise ScenarioError(cfg.name, exc.path, exc.message) from None

    with _Section(cfg, "obstacles"):
        obstacles = cfg.obstacles.to_set()
    p0 = cfg.vehicles.positions()
    ro = cfg.obstacles.random
    if ro.count:
        field_rng = (
            rng
            if ro.per_trial and rng is not None
            else np.random.default_rng(np.random.SeedSequence(ro.seed))
        )
        obstacles = random_obstacle_field(cfg, field_rng, obstacles, p0)
    dn = cfg.obstacles.dense
    if dn.density_per_ha > 0:
        scene_rng = (
            rng
            if dn.per_trial and rng is not None
            else np.random.default_rng(np.random.SeedSequence(dn.seed))
        )
        obstacles = dense_obstacle_scene(cfg, scene_rng, obstacles, p0)
    if rng is not None:
        jitter = cfg.randomisation.obstacle_jitter_sigma_m
        if jitter > 0 and len(obstacles):
            obstacles = obstacles.jittered(rng, jitter)
        p0 = randomised_starts(cfg, rng, obstacles)

    with _Section(cfg, "formation"):
        slots = cfg.formation.offsets(n)
    with _Section(cfg, "topology"):
        tp = cfg.topology
        topology = make_topology(tp.kind, len(slots), matrix=tp.matrix, pinned=tp.pinned)
    schedule = []
    for k, change in enumerate(cfg.formation.schedule):
        with _Section(cfg, f"formation.schedule[{k}]"):
            s_k = change.offsets(n)
            topo_k = make_topology(tp.kind, len(s_k), matrix=tp.matrix, pinned=tp.pinned)
            schedule.append(SlotEpoch(change.t_s, s_k, topo_k))
    with _Section(cfg, "leader"):
        ld = cfg.leader
        if ld.kind == "constant-velocity":
            leader = ConstantVelocityLeader(
                np.asarray(ld.start_m, dtype=np.float64), np.asarray(ld.velocity_mps, np.float64)
            )
        else:
            leader = WaypointLeader(np.asarray(ld.waypoints_m, dtype=np.float64), ld.speed_mps)
    with _Section(cfg, "vehicles"):
        dynamics = DoubleIntegrator(cfg.vehicles.v_max_mps, cfg.vehicles.a_max_mps2)
    with _Section(cfg, "control"):
        gains = cfg.control.gains()
    with _Section(cfg, f"field.{spec.field}"):
        f = cfg.field
        common = {"influence_uav_m": f.influence_uav_m, "influence_obs_m": f.influence_obs_m}
        if spec.field == "classic":
            fld = make_field("classic", k_r=f.classic.k_r, **common)
        elif spec.field == "cotangent":
            fld = make_field("cotangent", k=f.cotangent.k, r_o_m=cfg.vehicles.radius_m, **common)
        else:  # a registered plug-in field
            fld = make_field(spec.field, **plugin_field_params(spec.field, cfg))
    alloc_path = {
        "sa": "allocation.sa",
        "milp": "allocation.milp",
        "consistent": "allocation.switching",
        "sa-penalised": "allocation",
    }.get(spec.allocator, "run.method")
    with _Section(cfg, alloc_path):
        sa = cfg.allocation.sa
        sa_params = {
            "t_initial": sa.t_initial,
            "cooling": sa.cooling,
            "inner_iterations": sa.inner_iterations,
            "t_min": sa.t_min,
            "move_probabilities": tuple(sa.move_probabilities),
            "certify": sa.certify,
        }
        switching = cfg.allocation.switching.model_dump()
        if spec.allocator == "sa":
            params = sa_params
        elif spec.allocator == "milp":
            params = cfg.allocation.milp.params()
        elif spec.allocator == "consistent":
            params = switching
        elif spec.allocator == "sa-penalised":
            params = {**sa_params, **switching}
        else:
            params = {}
        allocator = make_allocator(spec.allocator, **params)
    escape = None
    if spec.escape:
        with _Section(cfg, "escape"):
            escape = cfg.escape.params()
    safety = None
    if cfg.safety.filter != "none":
        from dpafsa.safety import SafetyFilter

        with _Section(cfg, "safety"):
            params = cfg.safety.filter_params(
                a_max_mps2=cfg.vehicles.a_max_mps2,
                v_max_mps=cfg.vehicles.v_max_mps,
                dt_s=cfg.sim.dt_s,
            )
            safety = SafetyFilter(params, obstacles, mode=cfg.safety.filter)
    with _Section(cfg, "sensing"):
        sensing = cfg.sensing.params()
    fail = np.full(n, np.inf)
    for fl in cfg.faults.vehicle_failures:
        fail[fl.vehicle] = fl.t_s

    return Problem(
        p0=p0,
        v0=cfg.vehicles.velocities(),
        leader=leader,
        slots=slots,
        topology=topology,
        obstacles=obstacles,
        dynamics=dynamics,
        gains=gains,
        field=fld,
        allocator=allocator,
        alloc_period_s=cfg.allocation.period_s,
        dt_s=cfg.sim.dt_s,
        t_end_s=cfg.sim.t_end_s,
        r_o_m=cfg.vehicles.radius_m,
        d_min_m=cfg.safety.d_min_m,
        eps_m=cfg.metrics.eps_m,
        schedule=tuple(schedule),
        centre=allocation_centre(cfg, spec),
        planar_centre=cfg.allocation.planar_centre,
        escape=escape,
        safety=safety,
        record_every=cfg.sim.record_every,
        fail_time_s=fail,
        name=cfg.name,
        sensing=None if sensing.exact else sensing,
        virtual_centre_weight=cfg.control.virtual_centre_weight_for(spec.virtual_centre),
        metrics_reference=cfg.metrics.reference,
        meta={
            "scenario": cfg.name,
            "method": spec.name,
            "field": spec.field,
            "allocator": spec.allocator,
            "escape": spec.escape,
            "centre": allocation_centre(cfg, spec),
            "randomised": rng is not None,
            "seed": cfg.run.seed,
        },
    )


def prepare_run(
    cfg: ScenarioConfig,
    *,
    method: str | None = None,
    field: str | None = None,
    trial: int | None = None,
) -> tuple[Problem, np.random.Generator]:
    """``(problem, sim_rng)`` for a plain run or a Monte Carlo trial, seeded from ``cfg.run``.

    ``trial`` defaults to ``cfg.run.trial``.  Without a trial: the nominal
    problem and ``run_rng(cfg.run.seed)``.  With a trial: ``trial_rngs(seed,
    trial)`` -- the problem randomised with the first generator, the second
    returned for ``simulate``.
    """
    trial = cfg.run.trial if trial is None else trial
    if trial is None:
        return build_problem(cfg, method=method, field=field), run_rng(cfg.run.seed)
    scenario_rng, sim_rng = trial_rngs(cfg.run.seed, trial)
    problem = build_problem(cfg, method=method, field=field, rng=scenario_rng)
    return replace(problem, meta={**problem.meta, "trial": int(trial)}), sim_rng
