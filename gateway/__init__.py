"""imu-gateway: the daemon (links, framing, MAVLink publishing, recording)."""

from importlib import metadata

try:
    __version__ = metadata.version("imu-gateway")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
