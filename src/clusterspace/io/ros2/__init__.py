"""ROS 2 interoperability over DDS (Cyclone DDS), without ROS installed; works with a stock
ROS 2 (rclpy, Fast DDS) on its defaults.

Submodules (import them directly; this package imports nothing heavy):

- :mod:`.msgs` ROS 2 message types as IDL structs with ROS 2's DDS type names;
- :mod:`.conventions` topic names (``rt/<ns>/cmd_vel``) and ROS 2 QoS profiles;
- :mod:`.config` the Cyclone DDS configuration (loopback by default) and domain id;
- :mod:`.geo` NavSatFix to local ENU about an origin;
- :mod:`.validate` plausibility checks on incoming state;
- :mod:`.watchdog` per-robot watchdog;
- :mod:`.graph` the ROS graph presence (``/clusterspace`` in ``ros2 node list``);
- :mod:`.transport` the controller's and a robot's DDS endpoints, velocity bounds;
- :mod:`.cluster_topics` the cluster's state, goal, setpoint, e-stop and ``/tf`` topics;
- :mod:`.plant` ``Ros2Plant``, the sim layer's Plant over DDS;
- :mod:`.robot_node` one simulated robot process of ``clusterspace fleet``;
- :mod:`.commands` the ``fleet`` and ``control`` subcommands.

See ``docs/ros2.md``.
"""
