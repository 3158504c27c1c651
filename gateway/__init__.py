"""imu-gateway: the daemon (links, framing, MAVLink publishing, recording)."""

import os
from importlib import metadata

# numpy works on small arrays here (a board's constants, a simulated block, a recording's columns):
# OpenBLAS's thread pool would cost every start of the gateway and its tools 0.1 s of CPU and leave
# idle threads beside the live loop. Set before numpy is first imported; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

try:
    __version__ = metadata.version("imu-gateway")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
