"""Which Cyclone DDS configuration and domain a clusterspace process uses.

Cyclone DDS reads its configuration from the ``CYCLONEDDS_URI`` environment variable when a
process creates its first domain participant. clusterspace never leaves that to chance:

- if ``CYCLONEDDS_URI`` is set, it is used (a real network: see ``docs/ros2.md``), with the
  type-matching fragment :data:`FAST_DDS_COMPATIBILITY` appended unless it already says how
  to treat type information (Cyclone merges comma-separated configurations);
- otherwise the bundled loopback configuration (:func:`loopback_config_path`) is selected:
  interface ``lo``, participant discovery by multicast on ``lo`` and unicast to 127.0.0.1,
  data by unicast, Fast DDS peers matched by type name. That is safe by default (nothing
  leaves the machine), lets a default ROS 2 node on the same machine discover clusterspace,
  and is what tests and CI use.

Child processes receive the same environment (:func:`dds_environment`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

__all__ = [
    "DDS_ENV",
    "FAST_DDS_COMPATIBILITY",
    "dds_environment",
    "ensure_dds_config",
    "loopback_config_path",
    "resolve_domain_id",
]

DDS_ENV = "CYCLONEDDS_URI"

FAST_DDS_COMPATIBILITY = (
    '<CycloneDDS><Domain Id="any"><Compatibility>'
    "<IgnoreTypeInformation>1.15</IgnoreTypeInformation>"
    "</Compatibility></Domain></CycloneDDS>"
)
"""Cyclone DDS fragment: match Fast DDS peers (vendor 1.15, ROS 2's default middleware) by type
name and ignore the XTypes type information they announce, whose type objects Cyclone rejects
for ROS types with fixed arrays (``nav_msgs/Odometry``, ``sensor_msgs/Imu``, ...)."""


def _with_compatibility(uri: str) -> str:
    if "IgnoreTypeInformation" in uri:
        return uri
    if uri.startswith("file://"):
        try:
            if "IgnoreTypeInformation" in Path(uri[len("file://"):]).read_text():
                return uri
        except OSError:
            pass  # Cyclone reports a missing file itself
    return f"{uri},{FAST_DDS_COMPATIBILITY}"


def loopback_config_path() -> Path:
    """Path of the bundled loopback-only Cyclone DDS XML configuration."""
    return Path(__file__).with_name("cyclonedds-loopback.xml")


def dds_environment(
    base: Mapping[str, str] | None = None, config: str | os.PathLike | None = None
) -> dict[str, str]:
    """An environment with ``CYCLONEDDS_URI`` set, for this process or a child process.

    Parameters
    ----------
    base : mapping, optional
        The environment to start from (default: ``os.environ``).
    config : str or path, optional
        An XML file (or a ``file://`` URI, or inline ``<CycloneDDS>`` XML). Default: keep
        ``CYCLONEDDS_URI`` from ``base`` if set, else the loopback configuration.
    """
    env = dict(os.environ if base is None else base)
    if config is not None:
        text = str(config)
        if text.lstrip().startswith("<") or text.startswith("file://"):
            env[DDS_ENV] = text
        else:
            path = Path(text).expanduser().resolve()
            if not path.is_file():
                raise ValueError(f"dds_config: file {path} does not exist")
            env[DDS_ENV] = path.as_uri()
    elif not env.get(DDS_ENV):
        env[DDS_ENV] = loopback_config_path().as_uri()
    env[DDS_ENV] = _with_compatibility(env[DDS_ENV])
    return env


def ensure_dds_config(config: str | os.PathLike | None = None) -> str:
    """Set ``CYCLONEDDS_URI`` in this process (before any participant exists); returns it."""
    os.environ[DDS_ENV] = dds_environment(config=config)[DDS_ENV]
    return os.environ[DDS_ENV]


def resolve_domain_id(domain_id: int | None) -> int:
    """The DDS domain id: the given one, else ``ROS_DOMAIN_ID``, else 0 (as ROS 2 does)."""
    if domain_id is None:
        raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
        domain_id = int(raw) if raw else 0
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"domain_id: expected an integer in [0, 232], got {domain_id}")
    return int(domain_id)
