"""Control: the fused consensus law (Eq. 8), saturation and the local-minimum escape."""

from dpafsa.control.consensus import ConsensusGains, consensus_input, vehicle_of_slot
from dpafsa.control.escape import EscapeParams, EscapeState

__all__ = ["ConsensusGains", "EscapeParams", "EscapeState", "consensus_input", "vehicle_of_slot"]
