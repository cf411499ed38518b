"""The servo loop of the paper's Fig. 2: the :class:`Session` that runs it one tick at a time,
the interfaces of its parts (:class:`Plant`, :class:`Estimator`, :class:`Controller`,
:class:`Motion`), and the records of its ticks (:class:`TickRecord`, :class:`Recording`).

The loop knows no scenario and no simulator: the simulator (:mod:`clusterspace.sim`), the
ROS 2 transport (:mod:`clusterspace.io.ros2`) and the pilot station (:mod:`clusterspace.pilot`)
each stand on it. :func:`clusterspace.scenario.build_session` builds a session from a
scenario file around any plant.

>>> import clusterspace as cs
>>> from clusterspace.loop import check_parts
>>> session = cs.sim.build_session("paper-fig7")     # the simulator's plant
>>> check_parts(plant=session.plant, estimator=session.estimator,
...             controller=session.controller)
>>> rec = session.step()
>>> rec.t, rec.held
(0.0, True)
>>> rec.reason
'no fresh input: robot ...'
"""

from __future__ import annotations

from clusterspace.base import lazy_exports

_EXPORTS = {
    "Session": "clusterspace.loop.session",
    "NO_FRESH_INPUT": "clusterspace.loop.session",
    "SINGULAR_ESTIMATE": "clusterspace.loop.session",
    "TickRecord": "clusterspace.loop.record",
    "Recording": "clusterspace.loop.record",
    "RecordingBuffer": "clusterspace.loop.record",
    "Plant": "clusterspace.loop.parts",
    "Estimator": "clusterspace.loop.parts",
    "CommandedEstimator": "clusterspace.loop.parts",
    "Controller": "clusterspace.loop.parts",
    "ControlInfo": "clusterspace.loop.parts",
    "Motion": "clusterspace.loop.parts",
    "check_parts": "clusterspace.loop.parts",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
