"""The web view (``--web [HOST:]PORT``): a read-only page of the live attitude, traces and link health.

Only the flag lives here, so that ``run`` imports the server (http.server,
ssl: a tenth of its start-up) only when ``--web`` is given: :mod:`gateway.web.view`
has the rest.
"""

from __future__ import annotations

import argparse

from gateway.addresses import parse_host_port
from gateway.errors import EndpointError

WEB_HELP = ("serve the web view (two 3-D helicopters, traces, link health) at [HOST:]PORT; a bare PORT "
            "listens on 127.0.0.1 only, name a host (0.0.0.0) to let other machines see it")


def web_address(text: str) -> tuple[str, int]:
    """argparse type of ``--web``: ``PORT`` → ("127.0.0.1", PORT), ``HOST:PORT`` as given; port 0 picks one."""
    if text.isdigit() and int(text) < 65536:
        return "127.0.0.1", int(text)
    if text.endswith(":0"):
        return text[:-2], 0
    try:
        return parse_host_port(text, "--web")
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_web_option(parser: argparse.ArgumentParser) -> None:
    """``--web`` on the commands that run the pipeline on samples (run, replay)."""
    parser.add_argument("--web", type=web_address, metavar="[HOST:]PORT", help=WEB_HELP)
