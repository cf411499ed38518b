"""Transports to real robots (ROS 2 over DDS, ...). Nothing heavy is imported here."""
