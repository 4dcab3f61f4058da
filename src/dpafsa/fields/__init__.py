"""Repulsive potential fields (Eq. 6, Eq. 7), obstacle geometry and swarm forces."""

from dpafsa.fields.forces import ForceResult, point_potential, repulsive_force
from dpafsa.fields.obstacles import ObstacleSet
from dpafsa.fields.potentials import (
    ClassicField,
    CotangentField,
    RepulsiveField,
    available_fields,
    make_field,
    register_field,
)

__all__ = [
    "ClassicField",
    "CotangentField",
    "ForceResult",
    "ObstacleSet",
    "RepulsiveField",
    "available_fields",
    "make_field",
    "point_potential",
    "register_field",
    "repulsive_force",
]
