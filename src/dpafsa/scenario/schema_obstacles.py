"""Scenario section ``obstacles``: spheres, cylinders, boxes, random and dense fields.

Part of :mod:`dpafsa.scenario.schema` (re-exported there); split by section.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from dpafsa.scenario._schema_base import (
    Bool,
    Float,
    Int,
    NonNegFloat,
    PosFloat,
    Vec2,
    Vec3,
    _Model,
)
from dpafsa.scenario.errors import FieldError
from dpafsa.scenario.scenes import MAX_DENSE_OBSTACLES


# ----------------------------------------------------------------------------- obstacles
class SphereConfig(_Model):
    centre_m: Vec3
    radius_m: PosFloat


class CylinderConfig(_Model):
    """Vertical finite cylinder."""

    centre_m: Vec2 = Field(description="axis position (x, y) [m]")
    radius_m: PosFloat
    z_min_m: Float
    z_max_m: Float

    @model_validator(mode="after")
    def _check(self) -> CylinderConfig:
        if self.z_max_m <= self.z_min_m:
            raise FieldError("z_max_m", f"{self.z_max_m} must be > z_min_m = {self.z_min_m}")
        return self


class BoxConfig(_Model):
    """Axis-aligned box."""

    min_m: Vec3
    max_m: Vec3

    @model_validator(mode="after")
    def _check(self) -> BoxConfig:
        for axis, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if hi <= lo:
                raise FieldError("max_m", f"{axis} = {hi} must be > min_m {axis} = {lo}")
        return self


class RandomObstaclesConfig(_Model):
    """A random field of vertical cylinders added to the listed obstacles (not in the paper).

    ``count`` cylinders with axes uniform in the x-y rectangle ``region_min_m`` ..
    ``region_max_m``, radii uniform in ``radius_range_m`` and the vertical extent
    ``z_range_m``; each is redrawn (at most ``max_redraws`` times) until its surface
    is at least ``clearance_m`` from every start position and from every other
    obstacle.  ``count`` per region area is the obstacle density a sweep varies
    (``--grid obstacles.random.count=0,10,20``).  The field is drawn from
    ``SeedSequence(seed)``: the same in every run and trial, or, with ``per_trial``,
    from the trial's scenario generator (``dpafsa.scenario.seeding``; before the
    obstacle jitter and the start noise), different in every trial and the same for
    every method of a trial.
    """

    count: Int = Field(
        0, ge=0, le=10_000, description="number of random cylinders (0: none); not in the paper"
    )
    region_min_m: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="x, y [m]")
    region_max_m: Vec2 = Field(default_factory=lambda: [100.0, 100.0], description="x, y [m]")
    radius_range_m: Vec2 = Field(default_factory=lambda: [2.0, 6.0], description="[m]")
    z_range_m: Vec2 = Field(default_factory=lambda: [0.0, 80.0], description="z_min, z_max [m]")
    clearance_m: NonNegFloat = Field(5.0, description="surface gap to starts/obstacles [m]")
    seed: Int = Field(0, ge=0, description="seed of the field (without per_trial)")
    per_trial: Bool = Field(False, description="draw a new field in every Monte Carlo trial")
    max_redraws: Int = Field(
        1000, ge=1, le=100_000, description="draws per cylinder before giving up"
    )

    @model_validator(mode="after")
    def _check(self) -> RandomObstaclesConfig:
        for axis, lo, hi in zip("xy", self.region_min_m, self.region_max_m, strict=True):
            if hi <= lo:
                raise FieldError(
                    "region_max_m", f"{axis} = {hi} must be > region_min_m {axis} = {lo}"
                )
        r0, r1 = self.radius_range_m
        if not 0 < r0 <= r1:
            raise FieldError("radius_range_m", f"need 0 < min <= max, got [{r0}, {r1}]")
        z0, z1 = self.z_range_m
        if z1 <= z0:
            raise FieldError("z_range_m", f"z_max = {z1} must be > z_min = {z0}")
        return self


class DenseObstaclesConfig(_Model):
    """A random dense scene of cylinders, spheres and boxes (not in the paper; safety-filter tests).

    ``density_per_ha`` obstacles per hectare of the x-y region, drawn by
    :func:`dpafsa.scenario.scenes.random_dense_scene` (kinds by ``kind_weights``
    cylinder : sphere : box, sizes uniform in ``size_range_m``, every surface at
    least ``clearance_m`` from every start, bounding boxes ``gap_m`` apart) and
    added to the listed obstacles.  From ``SeedSequence(seed)``, or with
    ``per_trial`` from each Monte Carlo trial's scenario generator (a new scene per
    trial, the same for every method and every grid point of a sweep).
    """

    density_per_ha: NonNegFloat = Field(0.0, description="obstacles per hectare (0: none)")
    region_min_m: Vec2 = Field(default_factory=lambda: [20.0, 20.0], description="x, y [m]")
    region_max_m: Vec2 = Field(default_factory=lambda: [120.0, 120.0], description="x, y [m]")
    z_range_m: Vec2 = Field(default_factory=lambda: [0.0, 80.0], description="z_min, z_max [m]")
    kind_weights: Vec3 = Field(
        default_factory=lambda: [0.5, 0.25, 0.25], description="cylinder, sphere, box"
    )
    size_range_m: Vec2 = Field(
        default_factory=lambda: [2.0, 5.0], description="radius / box half-extent [m]"
    )
    clearance_m: NonNegFloat = Field(8.0, description="surface distance to every start [m]")
    gap_m: NonNegFloat = Field(3.0, description="gap between obstacle bounding boxes [m]")
    seed: Int = Field(0, ge=0, description="seed of the scene (without per_trial)")
    per_trial: Bool = Field(False, description="draw a new scene in every Monte Carlo trial")
    max_draws: Int = Field(200, ge=1, le=100_000, description="draws per obstacle before stopping")

    @model_validator(mode="after")
    def _check(self) -> DenseObstaclesConfig:
        for axis, lo, hi in zip("xy", self.region_min_m, self.region_max_m, strict=True):
            if hi <= lo:
                raise FieldError(
                    "region_max_m", f"{axis} = {hi} must be > region_min_m {axis} = {lo}"
                )
        if not self.z_range_m[1] > self.z_range_m[0]:
            raise FieldError("z_range_m", f"z_max must be > z_min, got {self.z_range_m}")
        if not 0 < self.size_range_m[0] <= self.size_range_m[1]:
            raise FieldError("size_range_m", f"need 0 < min <= max, got {self.size_range_m}")
        if min(self.kind_weights) < 0 or sum(self.kind_weights) <= 0:
            raise FieldError(
                "kind_weights", f"need 3 values >= 0, not all 0, got {self.kind_weights}"
            )
        ha = (
            (self.region_max_m[0] - self.region_min_m[0])
            * (self.region_max_m[1] - self.region_min_m[1])
            / 1e4
        )
        n_req = round(self.density_per_ha * ha)
        if n_req > MAX_DENSE_OBSTACLES:
            raise FieldError(
                "density_per_ha",
                f"{self.density_per_ha:g} per ha over the {ha:.3g} ha region asks for {n_req} "
                f"obstacles; allowed: at most {MAX_DENSE_OBSTACLES} (lower the density or the "
                "region)",
            )
        return self


class ObstaclesConfig(_Model):
    """Static obstacles (the paper gives no geometry; MODEL.md sec. 10)."""

    spheres: list[SphereConfig] = Field(default_factory=list)
    cylinders: list[CylinderConfig] = Field(default_factory=list)
    boxes: list[BoxConfig] = Field(default_factory=list)
    random: RandomObstaclesConfig = Field(default_factory=RandomObstaclesConfig)
    dense: DenseObstaclesConfig = Field(default_factory=DenseObstaclesConfig)

    def __len__(self) -> int:
        return len(self.spheres) + len(self.cylinders) + len(self.boxes)

    def to_set(self):
        """The ``dpafsa.fields.ObstacleSet``; columns: spheres, cylinders, boxes."""
        from dpafsa.fields import ObstacleSet

        return ObstacleSet.from_lists(
            spheres=[(s.centre_m, s.radius_m) for s in self.spheres],
            cylinders=[(c.centre_m, c.radius_m, c.z_min_m, c.z_max_m) for c in self.cylinders],
            boxes=[(b.min_m, b.max_m) for b in self.boxes],
        )

    def column_path(self, col: int) -> str:
        """Scenario path of column ``col`` of ``to_set().distance``."""
        for name in ("spheres", "cylinders", "boxes"):
            items = getattr(self, name)
            if col < len(items):
                return f"obstacles.{name}[{col}]"
            col -= len(items)
        raise IndexError(col)
