"""The companion computer of ``hil fly``: :class:`.companion.Companion` composes a
:class:`.session.Session` (links, counters, send/receive, commands, ACK waits), a
:class:`.shaper.SetpointShaper` (controller accelerations -> velocity setpoints,
pure) and the :class:`.mission.Mission` phases that fly the
:class:`dpafsa.control.controller.FormationController` through them.
"""
