"""The simulated autopilots of ``hil sim``: :class:`.simulator.VehicleSimulator`
owns the vehicles' dynamics (:mod:`.dynamics`), its command handler
(:mod:`.commands`), its telemetry streamer (:mod:`.telemetry`) and the link
impairments (:mod:`.faults`); :mod:`.config` holds its options and per-vehicle state.
"""
