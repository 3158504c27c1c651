"""What the tests and the benchmarks share: the gateway as a user starts it, and what talks to it.

- :mod:`harness.process`: ``python -m gateway.cli`` as a subprocess, free loopback ports, bounded waits;
- :mod:`harness.warm`: the same gateway started warm, forked from a server that has done its imports once;
- :mod:`harness.device`: a pty standing in for the serial device, and the simulated frames to write to it;
- :mod:`harness.listeners`: a ground station's UDP socket (kernel receive times) and an ATTITUDE listener;
- :mod:`harness.web`: the gateway with its web view, and Debian's headless Chromium to open it.

Everything is real: ``os.openpty`` as the port, the gateway as a subprocess, UDP and TCP on
127.0.0.1 parsed by pymavlink. Every wait has a deadline. Not part of the installed gateway:
pyproject.toml's package list leaves it out of the wheel; the editable install (``make``) puts the
repository on the path, so ``tests/`` and ``bench/`` import it from here.
"""
