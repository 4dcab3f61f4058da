"""The closed, validated scenario schema (pydantic v2).

Every model forbids unknown keys and rejects NaN/inf; scalars are strict
(an int field refuses ``3.0`` and ``true``, a float field refuses ``"1"``
and ``true`` but accepts ``3``).  Defaults are the paper's values where it
gives them (Table 2) and our documented choices where it does not
(MODEL.md sec. 10); each such choice is marked "not in the paper" in the
field description and in the built-in scenario files.  This module is the
single place the defaults live: the built-in files only state what differs,
and ``dump_scenario`` echoes every resolved value.

Validators raise :class:`~dpafsa.scenario.errors.FieldError` with a path
relative to their model; :mod:`dpafsa.scenario.io` turns the first pydantic
error into a one-line :class:`~dpafsa.scenario.errors.ScenarioError`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    Field,
    field_validator,
    model_validator,
)

from dpafsa.formation import check_slots, make_slots, make_topology
from dpafsa.methods import METHODS, field_names, plugin_failures
from dpafsa.scenario._schema_base import (
    Bit,
    Bool,
    Int,
    NonNegFloat,
    PosFloat,
    ShapeName,
    Str,
    TopologyName,
    Vec3,
    _Model,
    _strip_prefix,
)
from dpafsa.scenario.errors import FieldError
from dpafsa.scenario.resources import (
    check_run_size,
    check_step_count,
    estimate_run,
    memory_limit,
)
from dpafsa.scenario.schema_control import (
    AllocationConfig,
    ControlConfig,
    EscapeConfig,
    FieldConfig,
    SensingConfig,
)
from dpafsa.scenario.schema_env import EnvConfig
from dpafsa.scenario.schema_obstacles import (
    ObstaclesConfig,
)
from dpafsa.scenario.start_checks import check_obstacle_clearance, check_start_positions

__all__ = [
    "FailureConfig",
    "FaultsConfig",
    "FormationConfig",
    "GridStartConfig",
    "LeaderConfig",
    "MetricsConfig",
    "RandomisationConfig",
    "RunConfig",
    "SafetyConfig",
    "ScenarioConfig",
    "SimConfig",
    "TopologyConfig",
    "VehiclesConfig",
]


# ----------------------------------------------------------------------------- run
def _one_of(names) -> str:
    """``'a', 'b' or 'c'``."""
    q = [repr(n) for n in names]
    return ", ".join(q[:-1]) + " or " + q[-1] if len(q) > 1 else q[0]


class RunConfig(_Model):
    """Which method runs and how it is seeded (seeding: :mod:`dpafsa.scenario.seeding`)."""

    method: Str = Field(
        "dpaf-sa",
        description="method preset of dpafsa.methods.METHODS (Sec. 4.1, or a plug-in's)",
    )
    field: Str | None = Field(
        None,
        description="repulsive field: a registered name (classic, Eq. 6; cotangent, Eq. 7; or "
        "a plug-in's, dpafsa.fields.register_field); null = the method's default",
    )
    seed: Int = Field(0, ge=0, description="root seed of numpy.random.SeedSequence")
    trial: Int | None = Field(
        None, ge=0, description="Monte Carlo trial index; null = the nominal scenario"
    )

    @field_validator("method")
    @classmethod
    def _known_method(cls, v: str) -> str:
        # checked at validation time, not as a Literal, so plug-in methods are allowed;
        # "policy:FILE" is a learnt policy (dpafsa.policies; the file is read at run time)
        if v not in METHODS and not (v.startswith("policy:") and len(v) > len("policy:")):
            raise FieldError("", f"got {v!r}; allowed: {_one_of(METHODS)}{plugin_failures()}")
        return v

    @field_validator("field")
    @classmethod
    def _known_field(cls, v: str | None) -> str | None:
        # checked at validation time, not as a Literal, so registered plug-in fields are allowed
        if v is not None and v not in field_names():
            raise FieldError("", f"got {v!r}; allowed: {_one_of(field_names())}{plugin_failures()}")
        return v


# ----------------------------------------------------------------------------- vehicles
class GridStartConfig(_Model):
    """Generated start positions: a near-square grid in the horizontal plane.

    Vehicle k sits at ``origin_m + (col * spacing_m, row * spacing_m, 0)`` with
    ``cols = ceil(sqrt(n))`` and ``row, col = divmod(k, cols)`` (row-major).
    """

    n: Int = Field(ge=1, description="number of vehicles")
    spacing_m: PosFloat = Field(description="grid spacing [m]")
    origin_m: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="corner [m]")

    def positions(self) -> np.ndarray:
        cols = math.ceil(math.sqrt(self.n))
        row, col = np.divmod(np.arange(self.n), cols)
        p = np.zeros((self.n, 3))
        p[:, 0] = col * self.spacing_m
        p[:, 1] = row * self.spacing_m
        return p + np.asarray(self.origin_m, dtype=np.float64)


class VehiclesConfig(_Model):
    """Initial state and limits of the swarm (Eq. 1, Table 2)."""

    initial_positions_m: Annotated[list[Vec3], Field(min_length=1)] | None = Field(
        None, description="start position of each vehicle [m] (Tables 3, 4)"
    )
    initial_grid: GridStartConfig | None = Field(
        None, description="generated grid of start positions, instead of initial_positions_m"
    )
    initial_velocities_m_s: list[Vec3] | None = Field(
        None, description="start velocity of each vehicle [m/s]; null = all zero"
    )
    radius_m: PosFloat = Field(0.06, description="UAV radius r_o [m] (Table 2)")
    v_max_mps: PosFloat = Field(8.0, description="speed limit [m/s]; not in the paper")
    a_max_mps2: PosFloat = Field(5.0, description="acceleration limit [m/s^2]; not in the paper")

    @model_validator(mode="after")
    def _check(self) -> VehiclesConfig:
        if (self.initial_positions_m is None) == (self.initial_grid is None):
            raise FieldError(
                "initial_positions_m",
                "give exactly one of vehicles.initial_positions_m and vehicles.initial_grid",
            )
        n = self.n_vehicles
        vel = self.initial_velocities_m_s
        if vel is not None:
            if len(vel) != n:
                raise FieldError(
                    "initial_velocities_m_s", f"has {len(vel)} rows but there are {n} vehicles"
                )
            speed = np.linalg.norm(np.asarray(vel, dtype=np.float64), axis=1)
            bad = np.flatnonzero(speed > self.v_max_mps)
            if bad.size:
                i = int(bad[0])
                raise FieldError(
                    f"initial_velocities_m_s[{i}]",
                    f"speed {speed[i]:.3g} m/s exceeds vehicles.v_max_mps = {self.v_max_mps}",
                )
        return self

    @property
    def n_vehicles(self) -> int:
        if self.initial_grid is not None:
            return self.initial_grid.n
        return len(self.initial_positions_m or ())

    def positions(self) -> np.ndarray:
        """Nominal start positions (N, 3) [m]."""
        if self.initial_grid is not None:
            return self.initial_grid.positions()
        return np.asarray(self.initial_positions_m, dtype=np.float64).reshape(-1, 3)

    def velocities(self) -> np.ndarray:
        """Start velocities (N, 3) [m/s]."""
        if self.initial_velocities_m_s is None:
            return np.zeros((self.n_vehicles, 3))
        return np.asarray(self.initial_velocities_m_s, dtype=np.float64).reshape(-1, 3)


# ----------------------------------------------------------------------------- leader
class LeaderConfig(_Model):
    """Virtual leader with a known trajectory (Sec. 4.1)."""

    kind: Literal["constant-velocity", "waypoints"] = "constant-velocity"
    start_m: Vec3 = Field(
        default_factory=lambda: [0.0, 0.0, 40.0],
        description="p_0(0) [m] (constant-velocity only); not in the paper",
    )
    velocity_mps: Vec3 = Field(
        default_factory=lambda: [3.0, 3.0, 0.0],
        description="v_0 [m/s] (constant-velocity only); (3, 3, 0) in the paper",
    )
    waypoints_m: list[Vec3] | None = Field(None, description="path (kind waypoints only) [m]")
    speed_mps: PosFloat | None = Field(None, description="speed along the path [m/s]")

    @model_validator(mode="after")
    def _check(self) -> LeaderConfig:
        if self.kind == "constant-velocity":
            for name in ("waypoints_m", "speed_mps"):
                if getattr(self, name) is not None:
                    raise FieldError(name, "only used with leader.kind = waypoints; remove it")
            return self
        if self.waypoints_m is None or len(self.waypoints_m) < 2:
            raise FieldError("waypoints_m", "leader.kind = waypoints needs >= 2 [x, y, z] points")
        if self.speed_mps is None:
            raise FieldError("speed_mps", "leader.kind = waypoints needs a speed > 0")
        seg = np.linalg.norm(np.diff(np.asarray(self.waypoints_m), axis=0), axis=1)
        bad = np.flatnonzero(seg <= 0)
        if bad.size:
            raise FieldError(f"waypoints_m[{int(bad[0]) + 1}]", "repeats the previous waypoint")
        return self


# ----------------------------------------------------------------------------- formation
class SlotSetConfig(_Model):
    """One set of slot offsets from the virtual leader (Sec. 4.1, MODEL.md sec. 4)."""

    shape: ShapeName = Field("paper-square", description="generated shape, or explicit")
    spacing_m: PosFloat = Field(
        10.0, description="neighbour spacing of generated shapes [m] (paper-square: ignored)"
    )
    slots_m: list[Vec3] | None = Field(None, description="explicit slot offsets [m]")
    n_slots: Int | None = Field(
        None, ge=1, description="slots of a generated shape; null = one per vehicle"
    )

    @model_validator(mode="after")
    def _check(self) -> SlotSetConfig:
        if self.shape == "explicit":
            if not self.slots_m:
                raise FieldError("slots_m", "formation.shape = explicit needs a list of slots")
            if self.n_slots is not None and self.n_slots != len(self.slots_m):
                raise FieldError(
                    "n_slots", f"{self.n_slots} != len(formation.slots_m) = {len(self.slots_m)}"
                )
            try:
                check_slots(np.asarray(self.slots_m, dtype=np.float64))
            except ValueError as exc:
                raise FieldError("slots_m", _strip_prefix(str(exc))) from None
        elif self.slots_m is not None:
            raise FieldError("slots_m", "only used with formation.shape = explicit")
        return self

    def slot_count(self, n_vehicles: int) -> int:
        if self.shape == "explicit":
            return len(self.slots_m or ())
        return self.n_slots if self.n_slots is not None else n_vehicles

    def offsets(self, n_vehicles: int) -> np.ndarray:
        """Slot offsets (S, 3) [m]."""
        if self.shape == "explicit":
            return np.asarray(self.slots_m, dtype=np.float64)
        return make_slots(self.shape, self.slot_count(n_vehicles), spacing_m=self.spacing_m)


class FormationChangeConfig(SlotSetConfig):
    """An in-flight reconfiguration: from ``t_s`` on, the vehicles fly these slots.

    Not in the paper.  At ``t_s`` the slot set (and the topology, rebuilt with
    the scenario's ``topology.kind`` for the new slot count) is replaced and an
    allocation runs at once, without a warm start (the old slot indices mean
    nothing in the new set).
    """

    t_s: PosFloat = Field(description="mission time of the change [s], > 0")


class FormationConfig(SlotSetConfig):
    """Slot offsets from the virtual leader (Sec. 4.1, MODEL.md sec. 4), and their schedule."""

    schedule: list[FormationChangeConfig] = Field(
        default_factory=list,
        description="in-flight shape/spacing changes, times increasing (not in the paper)",
    )

    @model_validator(mode="after")
    def _check_schedule(self) -> FormationConfig:
        for k in range(1, len(self.schedule)):
            if not self.schedule[k].t_s > self.schedule[k - 1].t_s:
                raise FieldError(
                    f"schedule[{k}].t_s",
                    f"{self.schedule[k].t_s} is not after schedule[{k - 1}].t_s = "
                    f"{self.schedule[k - 1].t_s}; times must increase",
                )
        return self


class TopologyConfig(_Model):
    """Slot communication graph (Eq. 3, Eq. 9)."""

    kind: TopologyName = Field("chain", description="chain is Eq. 9 of the paper")
    matrix: list[list[Bit]] | None = Field(
        None, description="(S, S) 0/1 a_ij, rows receive (kind matrix only)"
    )
    pinned: list[Bool] | None = Field(None, description="(S,) a_i0 (kind matrix only)")

    @model_validator(mode="after")
    def _check(self) -> TopologyConfig:
        if self.kind == "matrix":
            for name in ("matrix", "pinned"):
                if getattr(self, name) is None:
                    raise FieldError(name, "topology.kind = matrix needs matrix and pinned")
        else:
            for name in ("matrix", "pinned"):
                if getattr(self, name) is not None:
                    raise FieldError(
                        name, f"only used with topology.kind = matrix, not {self.kind}"
                    )
        return self


# ----------------------------------------------------------------------------- the rest
class SimConfig(_Model):
    dt_s: PosFloat = Field(0.02, description="control and integration step [s]; not in the paper")
    t_end_s: PosFloat = Field(60.0, description="run length [s]; not in the paper")
    record_every: Int = Field(1, ge=1, description="keep every k-th step in the trajectory")

    @model_validator(mode="after")
    def _check(self) -> SimConfig:
        if self.t_end_s <= self.dt_s:
            raise FieldError("t_end_s", f"{self.t_end_s} must be > sim.dt_s = {self.dt_s}")
        check_step_count(self)
        return self


class SafetyConfig(_Model):
    """d_min and the optional safety filter after Eq. 8 (``dpafsa.safety``; not in the paper).

    With ``filter`` other than ``none`` every control step's input is changed as little as
    possible so that braking-distance barriers keep UAV centres D_s = d_min +
    ``margin_uav_m`` apart and UAV centres D_s = d_min + ``margin_obs_m`` from obstacle
    surfaces (see ``dpafsa.safety.SafetyParams`` for the other fields).
    """

    d_min_m: PosFloat = Field(1.0, description="minimum separation d_min [m] (Table 2)")
    filter: Literal["none", "decentralized", "centralized"] = Field(
        "none", description="safety filter after Eq. 8; not in the paper (default: off)"
    )
    margin_uav_m: NonNegFloat = Field(
        0.25, description="D_s - d_min between UAV centres [m]; not in the paper"
    )
    margin_obs_m: NonNegFloat = Field(
        0.25, description="D_s - d_min from UAV centre to obstacle surface [m]; not in the paper"
    )
    gamma_per_s: PosFloat = Field(5.0, description="barrier gain [1/s]; not in the paper")
    brake_fraction: PosFloat = Field(
        0.5, le=1.0, description="a_b / a_max reserved per barrier; not in the paper"
    )
    range_uav_m: PosFloat | None = Field(
        None, description="neighbour range [m]; null = smallest safe range + margin"
    )
    range_obs_m: PosFloat | None = Field(
        None, description="obstacle range [m]; null = smallest safe range + margin"
    )
    linear_zone_m: PosFloat = Field(
        0.1, description="width of the barrier's linear zone above D_s [m]; not in the paper"
    )
    slack_m: NonNegFloat = Field(
        0.02, description="depth below D_s before the fallback [m]; not in the paper"
    )

    def filter_params(self, *, a_max_mps2: float, v_max_mps: float, dt_s: float):
        """The ``dpafsa.safety.SafetyParams`` of this section (raises ValueError)."""
        from dpafsa.safety import SafetyParams

        return SafetyParams(
            a_max_mps2=a_max_mps2,
            v_max_mps=v_max_mps,
            ds_uav_m=self.d_min_m + self.margin_uav_m,
            ds_obs_m=self.d_min_m + self.margin_obs_m,
            dt_s=dt_s,
            gamma_per_s=self.gamma_per_s,
            brake_fraction=self.brake_fraction,
            range_uav_m=self.range_uav_m,
            range_obs_m=self.range_obs_m,
            linear_zone_m=self.linear_zone_m,
            slack_m=self.slack_m,
        )


class MetricsConfig(_Model):
    """What the formation metrics measure against (E(t), F_RMSE, T_Conv; MODEL.md sec. 11)."""

    eps_m: PosFloat = Field(1.0, description="convergence threshold epsilon [m]; not in the paper")
    reference: Literal["leader", "tracked"] = Field(
        "leader",
        description="reference of the formation error e_i = p_i - (p_ref + c_i): leader = the "
        "virtual leader p_0, v_0; tracked = the reference the method's Eq. 8 tracks (r, v_r "
        "of control.virtual_centre_weight; the leader when that weight is 0): the "
        "trajectory's recorded leader_p / leader_v are then r, v_r, so metrics, plots and "
        "exports see it (the allocation regret of a leader-centred allocation too); the "
        "allocation keeps allocation.centre; not in the paper; reading option "
        "(docs/MODEL.md sec. 18); our default: leader",
    )


class RandomisationConfig(_Model):
    """Monte Carlo perturbation, applied only to trials (``build_problem(rng=...)``).

    Not in the paper (MODEL.md sec. 10).  Obstacles are jittered first
    (horizontally), then every start position gets N(0, sigma^2) noise per
    axis; a start closer than 2 d_min to another or closer than d_min to an
    obstacle is redrawn (only the offending vehicle), at most ``max_redraws``
    rounds, then the build fails.
    """

    initial_position_sigma_m: NonNegFloat = Field(
        2.0, description="std of start-position noise per axis [m]; not in the paper"
    )
    obstacle_jitter_sigma_m: NonNegFloat = Field(
        0.0, description="std of horizontal obstacle displacement [m]; not in the paper"
    )
    max_redraws: Int = Field(100, ge=1, description="redraw rounds before giving up")


class FailureConfig(_Model):
    vehicle: Int = Field(ge=0, description="vehicle index (0-based)")
    t_s: NonNegFloat = Field(description="time the vehicle fails and stops [s]")


class FaultsConfig(_Model):
    vehicle_failures: list[FailureConfig] = Field(default_factory=list)


# ----------------------------------------------------------------------------- scenario
class ScenarioConfig(_Model):
    """A complete scenario; see ``docs`` of each section and the built-in files."""

    name: Str = Field(min_length=1, pattern=r"^[A-Za-z0-9._-]+$")
    description: Str = ""
    run: RunConfig = Field(default_factory=RunConfig)
    vehicles: VehiclesConfig
    leader: LeaderConfig = Field(default_factory=LeaderConfig)
    formation: FormationConfig = Field(default_factory=FormationConfig)
    topology: TopologyConfig = Field(default_factory=TopologyConfig)
    allocation: AllocationConfig = Field(default_factory=AllocationConfig)
    field: FieldConfig = Field(default_factory=FieldConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    escape: EscapeConfig = Field(default_factory=EscapeConfig)
    obstacles: ObstaclesConfig = Field(default_factory=ObstaclesConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    randomisation: RandomisationConfig = Field(default_factory=RandomisationConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    env: EnvConfig = Field(default_factory=EnvConfig)  # dpafsa.envs only (schema_env.py)

    @property
    def n_vehicles(self) -> int:
        return self.vehicles.n_vehicles

    @property
    def n_slots(self) -> int:
        return self.formation.slot_count(self.n_vehicles)

    @model_validator(mode="after")
    def _check(self) -> ScenarioConfig:
        self._check_slots()
        self._check_topology()
        self._check_radii()
        self._check_run_size()
        p = self.vehicles.positions()
        check_start_positions(self, p, self.safety.d_min_m)
        self._check_safety_filter()
        if len(self.obstacles):
            check_obstacle_clearance(self, p, self.obstacles.to_set())
        n = self.n_vehicles
        seen: set[int] = set()
        for k, f in enumerate(self.faults.vehicle_failures):
            if f.vehicle >= n:
                raise FieldError(
                    f"faults.vehicle_failures[{k}].vehicle",
                    f"{f.vehicle} is out of range; allowed: 0..{n - 1}",
                )
            if f.vehicle in seen:
                raise FieldError(
                    f"faults.vehicle_failures[{k}].vehicle", f"vehicle {f.vehicle} fails twice"
                )
            seen.add(f.vehicle)
        self._check_sensing()
        return self

    def _check_run_size(self) -> None:
        """Fail before any work if the run would not fit in memory (``scenario.resources``)."""
        method = self.run.method
        if method.startswith("policy:"):  # a learnt policy flies its file's preset
            from dpafsa.policies import base_method

            try:
                method = base_method(method)
            except ValueError as exc:
                raise FieldError("run.method", str(exc)) from None
        est = estimate_run(self, allocator=METHODS[method].allocator)
        check_run_size(est, *memory_limit())

    def _check_sensing(self) -> None:
        try:
            self.sensing.params().check_run(
                n_vehicles=self.n_vehicles, dt_s=self.sim.dt_s, t_end_s=self.sim.t_end_s
            )
        except ValueError as exc:
            key, _, msg = str(exc).partition(": ")
            raise FieldError(f"sensing.{key}", msg) from None

    def _check_slots(self) -> None:
        self._check_slot_set("formation", self.formation)
        for k, change in enumerate(self.formation.schedule):
            self._check_slot_set(f"formation.schedule[{k}]", change)
            if (
                self.topology.kind == "matrix"
                and change.slot_count(self.n_vehicles) != self.n_slots
            ):
                raise FieldError(
                    f"formation.schedule[{k}].n_slots",
                    f"{change.slot_count(self.n_vehicles)} slots but topology.kind = matrix is "
                    f"fixed to {self.n_slots}; allowed: {self.n_slots}",
                )

    def _check_slot_set(self, path: str, fm: SlotSetConfig) -> None:
        n = self.n_vehicles
        s = fm.slot_count(n)
        if fm.shape == "explicit":
            if s < n:
                raise FieldError(
                    f"{path}.slots_m", f"has {s} slots but there are {n} vehicles; need >= {n}"
                )
            return
        if fm.shape == "paper-square" and s != 8:
            if fm.n_slots is not None:
                raise FieldError(f"{path}.n_slots", f"{s}; paper-square has 8 slots; allowed: 8")
            raise FieldError(
                f"{path}.shape",
                f"paper-square has exactly 8 slots but there are {n} vehicles; allowed: "
                "8 vehicles, or n_slots = 8 with fewer vehicles",
            )
        if s < n:
            raise FieldError(
                f"{path}.n_slots", f"{s} slots but there are {n} vehicles; need >= {n}"
            )

    def _check_topology(self) -> None:
        tp = self.topology
        if tp.kind != "matrix":
            return
        s = self.n_slots
        if len(tp.matrix) != s or any(len(row) != s for row in tp.matrix):
            shape = f"{len(tp.matrix)} rows of lengths {sorted({len(r) for r in tp.matrix})}"
            raise FieldError("topology.matrix", f"expected shape ({s}, {s}) (slots), got {shape}")
        if len(tp.pinned) != s:
            raise FieldError(
                "topology.pinned", f"expected {s} booleans (slots), got {len(tp.pinned)}"
            )
        for i in range(s):
            if tp.matrix[i][i]:
                raise FieldError(f"topology.matrix[{i}][{i}]", "diagonal entries must be 0")
        try:
            make_topology("matrix", s, matrix=tp.matrix, pinned=tp.pinned)
        except ValueError as exc:
            raise FieldError("topology", _strip_prefix(str(exc))) from None

    def _check_safety_filter(self) -> None:
        sf = self.safety
        if sf.filter == "none":
            return
        try:
            sf.filter_params(
                a_max_mps2=self.vehicles.a_max_mps2,
                v_max_mps=self.vehicles.v_max_mps,
                dt_s=self.sim.dt_s,
            )
        except ValueError as exc:
            name, _, msg = str(exc).partition(": ")
            raise FieldError(f"safety.{name}", msg) from None

    def _check_radii(self) -> None:
        r = self.vehicles.radius_m
        for name in ("influence_uav_m", "influence_obs_m"):
            val = getattr(self.field, name)
            if val <= r:
                raise FieldError(f"field.{name}", f"{val} m must be > vehicles.radius_m = {r}")
        d_min = self.safety.d_min_m
        if d_min <= 2 * r:
            raise FieldError(
                "safety.d_min_m",
                f"{d_min} m must be > 2 * vehicles.radius_m = {2 * r} (UAVs touch at 2 r_o)",
            )
