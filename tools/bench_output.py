"""What the bench tools print and draw: aligned text tables and off-screen matplotlib figures."""

from __future__ import annotations

from typing import Any, Sequence

from gateway.errors import UserError


def format_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Left-aligned first column, right-aligned numbers, two spaces between columns."""
    cells = [[str(c) for c in header]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]

    def line(row: list[str]) -> str:
        first, *rest = row
        cells = [first.ljust(widths[0])] + [c.rjust(w) for c, w in zip(rest, widths[1:], strict=True)]
        return "  ".join(cells).rstrip()

    return "\n".join(line(row) for row in cells)


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only backend: the tools write PNGs, they open no windows.

    matplotlib is the ``[plot]`` extra; without it, the option that asked for a figure is the user's to drop.
    """
    try:
        import matplotlib
    except ImportError:
        raise UserError("figures need matplotlib: pip install 'imu-gateway[plot]'") from None

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def save_figure(figure: Any, path: str) -> None:
    """Write a figure as PNG and free it; an unwritable path is the user's to fix."""
    try:
        figure.savefig(path, dpi=120, bbox_inches="tight")
    except OSError as exc:
        raise UserError(f"{path}: cannot write the figure ({exc.strerror})") from None
    finally:
        pyplot().close(figure)
    print(f"wrote {path}")
