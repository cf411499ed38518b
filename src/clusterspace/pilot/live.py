"""The pilot station's view of "the live session": the one small interface it drives.

The station needs a session that steps the loop of the paper's Fig. 2 one servo tick at a time
and accepts a new desired motion and holds; the :class:`clusterspace.loop.Session` is
exactly that (the same loop and controller as ``clusterspace run``), here built from a
scenario (:func:`clusterspace.scenario.build_session`) on the simulator's plant
(``clusterspace pilot``).
:class:`LiveSession` adds what the page shows beside it: the scenario's name, obstacles and
trajectory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from clusterspace.base import ROBOT_RADIUS, Motion
from clusterspace.kinematics import Cluster

if TYPE_CHECKING:
    from clusterspace.loop import Session

__all__ = ["DEFAULT_ROBOT_RADIUS", "LiveSession", "live_session", "shape_edges"]


#: Footprint radius assumed for a scenario that names none, m.
DEFAULT_ROBOT_RADIUS = ROBOT_RADIUS


def shape_edges(cl: Cluster) -> list[tuple[int, int]]:
    """The segments that draw a cluster's shape as the operator thinks of it.

    ``line2``: the segment; ``triangle3``/``triangle3_skew``: the triangle; ``cross4``: the two
    bars (3-1 height, 4-2 width); any other cluster: the closed polygon through the robots in
    order.
    """
    if cl.n == 2:
        return [(0, 1)]
    if cl.name.startswith("cross4"):
        return [(2, 0), (3, 1)]
    return [(i, (i + 1) % cl.n) for i in range(cl.n)]


@dataclass
class LiveSession:
    """A session plus what the page needs to draw it.

    Attributes
    ----------
    session : Session
        Stepped once per servo tick by the station, which also sets its ``desired`` motion
        and calls ``hold`` and ``release``.
    cluster : Cluster
        The cluster definition the session controls (ENU).
    dt : float
        The servo period, s.
    name : str
        The scenario's name, shown on the page.
    trajectory : callable
        The scenario's desired motion ``motion(t) -> (C_des, dC_des)`` (trajectory mode).
    obstacles : list of dict
        ``{"type": "circle", "x", "y", "r"}`` or ``{"type": "polygon", "points": [[x, y], ...]}``.
    close : callable
        Releases the plant (called when the station stops).
    controlled : tuple of str or None
        The variables the controller regulates (None: all); the page marks the others free.
    robot_radius : float
        Each robot's footprint radius, m (the scenario's ``avoidance.robot_radius``, else
        0.25 m); the station refuses setpoints that put robots closer than twice this.
    """

    session: Session
    cluster: Cluster
    dt: float
    name: str
    trajectory: Motion
    obstacles: list[dict[str, Any]] = field(default_factory=list)
    close: Callable[[], None] = lambda: None
    controlled: tuple[str, ...] | None = None
    robot_radius: float = DEFAULT_ROBOT_RADIUS


def _obstacles_of(sc: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for ob in getattr(sc, "obstacles", None) or []:
        get = ob.get if isinstance(ob, dict) else (lambda k, d=None, o=ob: getattr(o, k, d))
        # scenario files name a polygon's corners "vertices"
        pts = get("points") if get("points") is not None else get("vertices")
        if pts is not None:
            out.append({"type": "polygon", "points": [list(map(float, p)) for p in pts]})
        elif get("r", get("radius")) is not None:
            c = get("center", get("centre"))
            x, y = (c[0], c[1]) if c is not None else (get("x"), get("y"))
            out.append({"type": "circle", "x": float(x), "y": float(y),
                        "r": float(get("r", get("radius")))})
    return out


def live_session(session: Session, name: str | None = None) -> LiveSession:
    """A :class:`~clusterspace.loop.Session` built from a scenario, as the station drives it.

    Parameters
    ----------
    session : Session
        The loop to drive, as :func:`clusterspace.scenario.build_session` returns it (on the
        simulator's plant: :func:`clusterspace.sim.build_session`); its ``scenario`` gives
        the name, the obstacles and the footprint the page shows.
    name : str, optional
        The name shown on the page (default: the scenario's).

    Examples
    --------
    >>> from clusterspace.sim import build_session
    >>> live = live_session(build_session("paper-fig7"))
    >>> live.name, live.cluster.name, live.dt
    ('paper-fig7', 'triangle3', 0.1)
    >>> live.close()
    """
    sc = session.scenario
    if sc is None:
        raise ValueError("session: expected a session built from a scenario "
                         "(clusterspace.scenario.build_session), got one without")
    cl = session.cluster
    mask = getattr(session.controller, "controlled", None)
    controlled = None if mask is None else tuple(
        v for v, c in zip(cl.cluster_vars, mask, strict=True) if c)
    return LiveSession(
        session=session,
        cluster=cl,
        dt=float(session.dt),
        name=str(sc.name if name is None else name),
        trajectory=session.desired,
        obstacles=_obstacles_of(sc),
        close=session.close,
        controlled=controlled,
        robot_radius=float(sc.avoidance.robot_radius) if sc.avoidance is not None
        else DEFAULT_ROBOT_RADIUS,
    )
