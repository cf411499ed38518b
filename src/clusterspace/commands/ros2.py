"""``clusterspace fleet`` and ``clusterspace control --transport ros2``.

``fleet SCENARIO``
    Starts the scenario's robots as separate processes, one per robot
    (:mod:`.robot_node`), each a simulated ROS 2 driver on ``<ns>/cmd_vel`` and ``<ns>/odom``
    (plus ``fix`` and ``imu``). Runs until interrupted (or ``--duration``); a robot process
    that dies is reported and the others keep running, as on a real field. 3-D scenarios
    (4-DOF multirotors and blimps, 6-DOF rigid bodies) start 3-D robots: full 3-D ``Twist``
    in, 3-D ``Odometry``, ``NavSatFix`` with altitude and ``Imu`` attitude out.

``control SCENARIO --transport ros2``
    Runs the cluster controller (the sim layer's ``Session``) against robots over DDS with a
    :class:`.plant.Ros2Plant`, in wall-clock time, with the scenario's desired motion, and
    writes the results folder of ``clusterspace run`` with the sim layer's writers, plus
    ``events.jsonl`` (watchdog events and rejected messages). It waits for every robot before
    the first tick (``--wait``). If a robot goes silent every robot gets zero velocity; the
    run resumes when all are back and the operator types ``resume`` on stdin (or sends
    ``SIGUSR1``), or at once with ``--auto-resume``. The controller is the ROS node
    ``/clusterspace`` and publishes the cluster on ROS topics, takes goals, setpoints and
    e-stop from them (:mod:`.cluster_topics`). Nothing a client or the log does can delay a
    tick: cluster topics are written by their own thread, log lines go through a bounded
    queue to a writer thread (dropped, and counted, if the sink stalls).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from clusterspace.arguments import port

__all__ = ["register", "run_control", "run_fleet"]


# ----------------------------------------------------------------------------- helpers
def _namespaces(spec: str | None, n: int) -> tuple[str, ...]:
    from clusterspace.io.ros2.conventions import normalize_namespace

    if spec is None:
        return tuple(f"/robot{i + 1}" for i in range(n))
    names = tuple(normalize_namespace(s) for s in spec.split(","))
    if len(names) != n:
        raise ValueError(f"namespaces: the scenario has {n} robots, got {len(names)} namespaces")
    if len(set(names)) != n:
        raise ValueError(f"namespaces: expected distinct namespaces, got {names}")
    return names


def _load(spec: str):
    from clusterspace.scenario import load_scenario

    return load_scenario(spec)


def _n_robots(sc: Any) -> int:
    from clusterspace.kinematics import cluster

    return cluster(sc.cluster, **sc.cluster_params).n


def _child_env(dds_config: str | None) -> dict[str, str]:
    from clusterspace.io.ros2.config import dds_environment

    env = dds_environment(config=dds_config)
    src = str(Path(__file__).resolve().parents[3])  # the folder that holds the package
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _add_dds_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 / DDS")
    g.add_argument("--domain-id", type=int, default=None,
                   help="DDS domain (default: $ROS_DOMAIN_ID or 0)")
    g.add_argument("--dds-config", default=None,
                   help="Cyclone DDS XML file for real networks (default: $CYCLONEDDS_URI, "
                        "else the bundled loopback-only configuration)")
    g.add_argument("--namespaces", default=None,
                   help="comma-separated ROS 2 namespaces, one per robot "
                        "(default /robot1,/robot2,...)")
    g.add_argument("--origin", default=None,
                   help="LAT,LON[,ALT] of the local ENU origin for NavSatFix "
                        "(default 37.3496,-121.9390,20)")
    g.add_argument("--timeout", type=float, default=0.5,
                   help="watchdog / command timeout, s (default 0.5)")


class AsyncLog:
    """Log lines written by a thread of their own through a bounded queue.

    A slow or stalled sink (a terminal scrolled back, a pipe nobody reads) then never blocks
    the servo loop: when the queue is full a line is dropped and counted (:attr:`dropped`).
    """

    def __init__(self, stream=None, maxsize: int = 2000) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="control-log", daemon=True)
        self._thread.start()

    def __call__(self, line: str) -> None:
        try:
            self._q.put_nowait(line)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            line = self._q.get()
            if line is None:
                return
            try:
                print(line, file=self._stream, flush=True)
            except (OSError, ValueError):
                pass

    def close(self, timeout: float = 2.0) -> None:
        """Flush what the sink accepts within ``timeout`` s, then stop the thread."""
        try:
            self._q.put(None, timeout=timeout)
        except queue.Full:
            return
        self._thread.join(timeout)


# ------------------------------------------------------------------------------- fleet
def run_fleet(args: argparse.Namespace) -> int:
    """Start one robot process per robot; supervise them until stopped."""
    from clusterspace.io.ros2.config import resolve_domain_id

    sc = _load(args.scenario)
    n = _n_robots(sc)
    names = _namespaces(args.namespaces, n)
    domain = resolve_domain_id(args.domain_id)
    env = _child_env(args.dds_config)
    log_dir = Path(args.log_dir) if args.log_dir else None
    view = None
    if args.foxglove is not None:
        import tempfile

        from clusterspace.results.outputs import LiveView
        from clusterspace.scenario.build import make_cluster

        # The robots' processes log their true poses (10 Hz); the view follows those logs.
        if log_dir is None:
            log_dir = Path(tempfile.mkdtemp(prefix="clusterspace-fleet-"))
        view = LiveView(make_cluster(sc), _command_names(sc), port=args.foxglove,
                        name=f"clusterspace fleet: {sc.name}")
        print(f"fleet: foxglove live view on {view.url} (true robot poses)", flush=True)
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    procs: list[subprocess.Popen] = []
    try:
        for i, ns in enumerate(names):
            cmd = [sys.executable, "-m", "clusterspace.io.ros2.robot_node", args.scenario,
                   "--index", str(i), "--namespace", ns, "--domain-id", str(domain),
                   "--timeout", str(args.timeout), "--exit-with-parent"]
            if args.origin:
                cmd += ["--origin", args.origin]
            if log_dir is not None:
                cmd += ["--log", str(log_dir / f"robot{i + 1}.jsonl")]
            procs.append(subprocess.Popen(cmd, env=env))
        print(f"fleet: {n} robots {', '.join(names)} on DDS domain {domain} "
              f"(pids {', '.join(str(p.pid) for p in procs)})", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        reported: set[int] = set()
        follow = (None if view is None or log_dir is None else
                  _PoseLogs([log_dir / f"robot{i + 1}.jsonl" for i in range(n)]))
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            if follow is not None:
                R = follow.poll()
                if R is not None:
                    view.robots(time.time(), R)
            for i, p in enumerate(procs):
                if p.poll() is not None and i not in reported:
                    reported.add(i)
                    print(f"fleet: robot {names[i]} exited (code {p.returncode})", flush=True)
            if len(reported) == n:
                break
            stop.wait(0.1)
    finally:
        if view is not None:
            view.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
    print("fleet: stopped", flush=True)
    return 0


def _command_names(sc: Any) -> tuple[str, ...]:
    """What each robot of ``sc`` is sent (the robot model's command names, planar or 3-D)."""
    from clusterspace.scenario.build import make_robot

    return tuple(make_robot(sc, 1).command_names)


def _view_tick(view: Any, rec: Any) -> None:
    try:  # a live view never stops the servo loop
        view.write(rec)
    except Exception as exc:  # pragma: no cover - reported, then the loop goes on
        print(f"control: foxglove view failed: {exc}", file=sys.stderr, flush=True)


class _PoseLogs:
    """Follow the robots' JSON-lines logs; the latest true pose of every robot."""

    def __init__(self, paths: list[Path]):
        self.paths = paths
        self._pos = [0] * len(paths)
        self._pose: list[list[float] | None] = [None] * len(paths)

    def poll(self) -> Any:
        """All robots' latest ``(x, y, yaw)`` as one array once every robot has logged one."""
        import numpy as np

        for i, p in enumerate(self.paths):
            try:
                with open(p, "rb") as fh:
                    fh.seek(self._pos[i])
                    chunk = fh.read()
            except OSError:
                continue
            complete = chunk[: chunk.rfind(b"\n") + 1]  # a line still being written waits
            self._pos[i] += len(complete)
            for line in complete.splitlines():
                try:
                    pose = json.loads(line).get("pose")
                except (ValueError, AttributeError):
                    continue
                if pose is not None:
                    self._pose[i] = pose
        if any(p is None for p in self._pose):
            return None
        return np.array([v for p in self._pose for v in p], dtype=float)


# ----------------------------------------------------------------------------- control
def _operator_input(plant, stop: threading.Event) -> None:
    """Read operator commands from stdin: ``resume`` releases a tripped watchdog."""
    try:
        for line in sys.stdin:
            if stop.is_set():
                return
            word = line.strip().lower()
            if word == "resume":
                ok = plant.release()
                print("control: resumed" if ok else
                      f"control: cannot resume yet ({plant.hold_reason})", flush=True)
    except (OSError, ValueError):
        return


def run_control(args: argparse.Namespace) -> int:
    """The cluster controller against robots over DDS; writes the results folder."""
    if args.transport != "ros2":
        raise ValueError(f"transport: expected 'ros2', got {args.transport!r}")
    from clusterspace.io.ros2.config import resolve_domain_id
    from clusterspace.io.ros2.geo import parse_origin
    from clusterspace.io.ros2.plant import Ros2PlantConfig

    sc = _load(args.scenario)
    n = _n_robots(sc)
    names = _namespaces(args.namespaces, n)
    cmd_types = tuple(c.strip() for c in args.cmd_type.split(","))
    config = Ros2PlantConfig.from_scenario(
        sc, names, state=args.state, domain_id=resolve_domain_id(args.domain_id),
        origin=parse_origin(args.origin), timeout=args.timeout, auto_resume=args.auto_resume,
        cmd_types=cmd_types[0] if len(cmd_types) == 1 else cmd_types,
        pose_frame=args.pose_frame)
    state = config.state
    out = Path(args.out) if args.out else Path("out") / f"{sc.name}-ros2"
    tmp = _prepare_results(out, args.force)  # fail early, before any robot moves
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C ends the run and saves its results, however long writing them takes: this
        # command handles it itself, so the command line's forced exit stays out of it
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return _control_loop(args, sc, names, state, config, out, tmp)
    except BaseException:
        from clusterspace.results.folder import discard_output

        discard_output(tmp)  # nothing half-written passes for a result
        raise


def _control_loop(args, sc, names, state, config, out: Path, tmp: Path) -> int:
    from clusterspace.io.ros2.cluster_topics import ClusterTopics
    from clusterspace.io.ros2.config import ensure_dds_config
    from clusterspace.io.ros2.plant import Ros2Plant
    from clusterspace.scenario.build import build_session, make_cluster

    ensure_dds_config(args.dds_config)
    events_path = tmp / "events.jsonl"
    events_fh = open(events_path, "w", buffering=1)
    sink = AsyncLog()

    def log(line: str) -> None:
        sink(f"control: {line}")

    plant = Ros2Plant(config, log=log)

    def on_estop(reason: str) -> None:
        plant.estop(reason)

    def on_resume() -> None:
        plant.reset_estop()
        plant.release()

    topics = ClusterTopics(plant.endpoints.dp, make_cluster(sc), names, on_estop=on_estop,
                           on_resume=on_resume, graph=plant.endpoints.graph,
                           min_separation=args.min_separation)
    stop = threading.Event()
    if not args.no_stdin:
        threading.Thread(target=_operator_input, args=(plant, stop), daemon=True).start()
    if hasattr(signal, "SIGUSR1"):
        signal.signal(signal.SIGUSR1, lambda *_: plant.release())
    interrupted = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: interrupted.set())
    session = None
    ticks = []
    lateness: list[float] = []
    view = None
    try:
        if args.foxglove is not None:
            from clusterspace.results.outputs import LiveView

            cl = make_cluster(sc)
            view = LiveView(cl, _command_names(sc), port=args.foxglove,
                            name=f"clusterspace control: {sc.name}")
            print(f"control: foxglove live view on {view.url}", flush=True)
        print(f"control: waiting up to {args.wait:g} s for {', '.join(names)} on domain "
              f"{config.domain_id} (state from {state})", flush=True)
        if not plant.wait_for_robots(args.wait):
            raise ValueError(f"robots: no state within {args.wait:g} s from "
                             f"{', '.join(names[i] for i in plant.silent_robots())}")
        session = build_session(sc, plant)  # its first tick aligns the plant's clock
        duration = sc.duration if args.duration is None else float(args.duration)
        n_ticks = math.floor(duration * sc.servo_rate_hz + 1e-9)
        print(f"control: all robots present; running {n_ticks} ticks at "
              f"{sc.servo_rate_hz:g} Hz", flush=True)
        n_events = 0
        for _ in range(n_ticks):
            if interrupted.is_set():
                break
            lateness.append(plant.now() - session.t)
            setpoint = topics.take_setpoint()
            if setpoint is not None:
                session.desired = setpoint
            # The operator's and the watchdog's decisions mark the session's records.
            reason = topics.hold_reason or (plant.hold_reason if plant.held else None)
            if reason is None and session.held:
                session.release()
            elif reason is not None and session.hold_reason != reason:
                session.release()
                session.hold(reason)
            rec = session.step()
            ticks.append(rec)
            topics.publish_tick(rec, plant.t0_wall + rec.t)
            if view is not None:
                _view_tick(view, rec)
            for ev in topics.events[n_events:]:
                log(str(ev))
                if view is not None:
                    view.event(rec.t, {"kind": "operator", "event": ev.kind,
                                       "message": ev.message})
            n_events = len(topics.events)
    except KeyboardInterrupt:
        print("control: interrupted", file=sys.stderr, flush=True)
    finally:
        stop.set()
        topics.close()
        if view is not None:
            view.close()
        if session is not None:
            session.close()
        else:
            plant.close()
        for ev in plant.events:
            events_fh.write(json.dumps({"kind": "watchdog", "t": ev.t, "event": ev.kind,
                                        "robots": [names[i] for i in ev.robots],
                                        "message": ev.message}) + "\n")
        for r in plant.rejections:
            events_fh.write(json.dumps({"kind": "rejected", "t": r.t, "robot": names[r.robot],
                                        "topic": r.topic, "reason": r.reason}) + "\n")
        for ev in topics.events:
            events_fh.write(json.dumps({"kind": "operator", "t": ev.wall - plant.t0_wall,
                                        "event": ev.kind, "message": ev.message}) + "\n")
        events_fh.close()
        sink.close()
    silent = sorted({names[i] for ev in plant.events if ev.kind == "silent" for i in ev.robots})
    summary = {
        "ticks": len(ticks),
        "accepted_messages": plant.n_accepted,
        "rejected_messages": len(plant.rejections),
        "silent_robots": silent,
        "clamped_commands": plant.endpoints.sent_clamped,
        "servo_overruns": plant.overruns,
        "t0_wall": plant.t0_wall,
        # How late each tick started against its schedule (s): the tick jitter.
        "tick_lateness_max": float(max(lateness[1:], default=0.0)),
        "tick_lateness_p99": float(_percentile(lateness[1:], 99)),
        # Time the tick spent in DDS calls (sense: take + validate; actuate: cmd_vel writes), s.
        "tick_dds_time_max": float(max(plant.io_times, default=0.0)),
        "tick_dds_time_p99": float(_percentile(plant.io_times, 99)),
        "log_lines_dropped": sink.dropped,
        "cluster_ticks_published": topics.published_ticks,
        "operator_events": len(topics.events),
    }
    if not ticks:
        raise ValueError("control: interrupted before the first tick; nothing to write")
    _write_results(tmp, out, sc, ticks, session, summary)
    print(f"control: {json.dumps(summary)}", flush=True)
    print(f"control: results in {out}", flush=True)
    return 0


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    import numpy as np

    return float(np.percentile(values, q))


def _prepare_results(out: Path, force: bool) -> Path:
    """A temporary folder beside ``out`` (refused if ``out`` is not empty, unless forced)."""
    from clusterspace.results import run

    return run.prepare_output(out, force)


def _write_results(tmp: Path, out: Path, sc: Any, ticks: list, session: Any,
                   summary: dict[str, Any]) -> None:
    """Write the results folder, as ``clusterspace run`` does for a simulated run."""
    from clusterspace.results import run

    rec, metrics = run.score(sc, ticks, session)
    metrics["transport"] = "ros2"
    metrics["ros2"] = summary
    run.write_results(tmp, sc, rec, metrics, session)
    run.commit_output(tmp, out)


# ---------------------------------------------------------------------------- register
def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fleet`` and ``control`` subcommands."""
    p = sub.add_parser(
        "fleet",
        help="run a scenario's robots as simulated ROS 2 robots (one process each)",
        description="Start one process per robot of SCENARIO; each subscribes to its "
        "<ns>/cmd_vel and publishes <ns>/odom (and fix, imu) over DDS with ROS 2 conventions, "
        "using the simulator's robot and sensor models. Robots stop when no command arrives "
        "within --timeout.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="bundled scenario name or TOML path")
    _add_dds_args(p)
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")
    p.add_argument("--foxglove", type=port, default=None, metavar="PORT",
                   help="stream the robots' true poses live to Foxglove on "
                        "ws://127.0.0.1:PORT (loopback only; 0 picks a free port)")
    p.add_argument("--log-dir", default=None,
                   help="write each robot's log here (robotN.jsonl: received commands, "
                        "timeouts, true pose at 10 Hz)")
    p.set_defaults(func=run_fleet)

    c = sub.add_parser(
        "control",
        help="run the cluster controller against robots over a transport (ROS 2)",
        description="Run SCENARIO's cluster controller, in wall-clock time, against robots "
        "reached over --transport, and write the same results as `clusterspace run`.",
    )
    c.add_argument("scenario", metavar="SCENARIO", help="bundled scenario name or TOML path")
    c.add_argument("--transport", choices=["ros2"], default="ros2", help="robot transport")
    c.add_argument("--out", default=None, help="results folder (default out/<name>-ros2)")
    c.add_argument("--force", action="store_true", help="replace an existing results folder")
    c.add_argument("--foxglove", type=port, default=None, metavar="PORT",
                   help="stream the cluster live to Foxglove on ws://127.0.0.1:PORT (loopback "
                        "only; 0 picks a free port)")
    _add_dds_args(c)
    c.add_argument("--state", choices=["auto", "odom", "gps"], default="auto",
                   help="pose source: odom (nav_msgs/Odometry) or gps (NavSatFix + Imu); "
                        "auto: gps if the scenario has GPS and compass")
    c.add_argument("--auto-resume", action="store_true",
                   help="resume by itself when every silent robot is back")
    c.add_argument("--wait", type=float, default=30.0,
                   help="how long to wait for every robot before starting, s")
    c.add_argument("--duration", type=float, default=None,
                   help="run this long instead of the scenario's duration, s")
    c.add_argument("--no-stdin", action="store_true",
                   help="do not read operator commands (resume) from stdin")
    c.add_argument("--cmd-type", default="twist",
                   help="cmd_vel type: twist (geometry_msgs/Twist) or twist_stamped "
                        "(geometry_msgs/TwistStamped, ROS 2 Jazzy's diff_drive_controller); one "
                        "for every robot or a comma-separated list, one per robot")
    c.add_argument("--pose-frame", default="map",
                   help="frame every robot's Odometry pose must be in with --state odom "
                        "(default map)")
    c.add_argument("--min-separation", type=float, default=0.5,
                   help="refuse goals and setpoints placing two robots closer than this, m")
    c.set_defaults(func=run_control)

