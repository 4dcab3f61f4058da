"""Logs other tools read: MCAP files and a live Foxglove WebSocket view.

The only place ``foxglove`` (foxglove-sdk) and ``mcap`` are imported; the
numeric core never imports this package. One definition of the channels
(:mod:`dpafsa.logs.channels`) serves both the file writer
(:mod:`dpafsa.logs.record`) and the live publisher (:mod:`dpafsa.logs.live`).
See docs/looking-at-runs.md.
"""
