"""MAVLink 2 at the HIL boundary: the dialect, flight modes, the codec (framing,
CRC, signing), the batch codec of the fleet's hot messages, port layouts and
socket transports.  Modules: :mod:`.dialect`, :mod:`.modes`, :mod:`.codec`,
:mod:`.batch`, :mod:`.ports`, :mod:`.transports`.
"""
