"""The command line's subcommands, one module per job: ``info`` (:mod:`.kinematics`), ``run``,
``demo`` and ``scenarios`` (:mod:`.sim`), ``fleet`` and ``control`` (:mod:`.ros2`), ``pilot``
(:mod:`.pilot`) and ``noise-map`` (:mod:`.analysis`).

These modules are where the layers are put together (``clusterspace pilot`` hands the
simulator's plant to the pilot station, ``clusterspace control`` the ROS 2 plant to the servo
loop), so they stand on top with :mod:`clusterspace.cli`; the library's packages below never
import them (``tests/test_architecture.py``).
"""
