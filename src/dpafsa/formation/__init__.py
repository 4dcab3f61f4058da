"""Formation geometry: slot sets, slot topologies (Eq. 3, Eq. 9) and the virtual leader."""

from dpafsa.formation.leader import ConstantVelocityLeader, WaypointLeader
from dpafsa.formation.slots import PAPER_SQUARE, SLOT_SHAPES, check_slots, make_slots
from dpafsa.formation.topology import TOPOLOGIES, SlotTopology, make_topology

__all__ = [
    "PAPER_SQUARE",
    "SLOT_SHAPES",
    "TOPOLOGIES",
    "ConstantVelocityLeader",
    "SlotTopology",
    "WaypointLeader",
    "check_slots",
    "make_slots",
    "make_topology",
]
