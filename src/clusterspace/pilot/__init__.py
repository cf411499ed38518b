"""The pilot station: drive and watch a cluster live from a browser, with a gamepad.

``clusterspace pilot [SCENARIO]`` serves a page (static files shipped in this package, no
build step, no CDN) that shows the cluster on a top-down map (3-D clusters: and a side view)
and plots every cluster variable against its setpoint, and lets one operator pilot the
cluster's velocity (gamepad or keyboard; 3-D clusters also climb, pitch and roll), edit its
setpoints, or run the scenario's trajectory with pause and resume. The station holds
no control math: it hands a desired motion and holds to the ``Session``, which runs
the same loop and controller as ``clusterspace run``.

Modules: :mod:`~clusterspace.pilot.protocol` (messages), :mod:`~clusterspace.pilot.motion`
(desired-motion sources, piloting limits), :mod:`~clusterspace.pilot.station` (modes and
safety), :mod:`~clusterspace.pilot.server` (aiohttp, security), :mod:`~clusterspace.pilot.live`
(the session interface). Importing this package loads nothing heavy.
"""

from __future__ import annotations

from typing import Any

__all__ = ["LiveSession", "PilotLimits", "PilotServer", "PilotStation", "live_session"]


def __getattr__(name: str) -> Any:
    if name in ("LiveSession", "live_session"):
        from clusterspace.pilot import live

        return getattr(live, name)
    if name == "PilotLimits":
        from clusterspace.pilot.motion import PilotLimits

        return PilotLimits
    if name == "PilotStation":
        from clusterspace.pilot.station import PilotStation

        return PilotStation
    if name == "PilotServer":
        from clusterspace.pilot.server import PilotServer

        return PilotServer
    raise AttributeError(name)
