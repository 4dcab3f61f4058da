"""Hardware-in-the-loop over MAVLink (paper sec. 4.2): the only place pymavlink is imported.

The paper's HIL set-up has a simulator host that produces vehicle state and
simulated IMU/GPS, a companion computer that runs the controller, and
MAVLink over UDP between them.  Here both sides are real MAVLink 2 programs:

``dpafsa hil sim SCENARIO``  (:mod:`.autopilot`)
    N simulated autopilots, system ids 1..N, with the port layout and the
    offboard rules of PX4 (``--profile px4``) or ArduCopter
    (``--profile ardupilot``); point-mass or RotorPy quadrotor dynamics;
    ``--speed K`` runs the vehicle clock K times faster than the wall clock;
    latency, jitter, loss, duplication, reordering, link drops and vehicle
    failures per link; optional MAVLink 2 signing.

``dpafsa hil fly SCENARIO``  (:mod:`.companion`)
    the companion computer: one link per vehicle (PX4 SITL ports by default),
    mode/arm/takeoff with every COMMAND_ACK checked, then
    :class:`dpafsa.control.controller.FormationController` on the vehicles'
    clock with state from received telemetry only; loss detection and
    reallocation; a run folder like ``dpafsa run``'s with ``--out``.

``dpafsa hil demo SCENARIO``  (:mod:`.demo`)
    both as separate processes on 127.0.0.1, then a run folder with link
    statistics and a SIL-versus-HIL table.

Packages by concept: :mod:`.mavlink` (dialect, modes, codec, batch codec,
port layouts, transports), :mod:`.autopilot` (the simulated autopilots: dynamics,
command handler, telemetry streamer, link faults), :mod:`.companion` (session,
setpoint shaper, mission phases, the companion); :mod:`.frames` (NED/ENU,
geodetic; numpy only); on top :mod:`.report`, :mod:`.demo`, :mod:`.cli`.
Importing this package imports nothing heavy; pymavlink is loaded by the
modules that need it.
"""
