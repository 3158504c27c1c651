"""Checking the values of a settings table (config file, board file, estimator settings): one style.

Each check takes the value, where it came from (file and key, as the user
would look for it) and the error type of its table, and either returns the
value in its proper type or raises ``error("WHERE: expected WHAT, got VALUE")``.
Plain functions rather than pydantic: the tables are small, their messages
must name the file and key the way the user wrote them (and the MAVLink
parameters reuse the estimator ranges), and the daemon's dependencies stay
what it needs to fly.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Iterable, Sequence


class InputError(ValueError):
    """A file or value the user gave that cannot be used; the message names the file and the line or key.

    Every reader's own error derives from it, so each command turns them all
    into one line and exit status 2.
    """


def known_keys(data: dict, known: Iterable[str], where: str, *, error: type[Exception] = InputError) -> None:
    """Refuse a key of ``data`` that is not in ``known``, naming the closest known one."""
    names = list(known)
    for key in data:
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"did you mean {close[0]}?" if close else f"known keys: {', '.join(names)}"
            raise error(f"{where}: unknown key {key!r} ({hint})")


def _expected(error: type[Exception], where: str, what: str, value: Any) -> Exception:
    return error(f"{where}: expected {what}, got {value!r}")


def number(value: Any, where: str, low: float = -math.inf, high: float = math.inf, *, above: float | None = None,
           whole: bool = False, error: type[Exception] = ValueError) -> float:
    """A finite number in [low, high] (and > ``above`` if given); ``whole`` asks for an integer value.

    YAML's ``true``/``false`` are not numbers; the result is a float (an integer value when ``whole``).
    """
    kind = "a whole number" if whole else "a number"
    if above is not None:
        what = f"{kind} above {above:g}"
    elif math.isinf(low) and math.isinf(high):
        what = kind
    else:
        what = f"{kind} from {low:g} to {high:g}"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not low <= value <= high or (above is not None and not value > above) \
            or (whole and int(value) != value):
        raise _expected(error, where, what, value)
    return float(int(value)) if whole else float(value)


def whole_number(value: Any, where: str, low: float = -math.inf, high: float = math.inf, *,
                 error: type[Exception] = ValueError) -> int:
    """An integer in [low, high] (``3.0`` is 3; ``3.5`` and ``true`` are refused)."""
    return int(number(value, where, low, high, whole=True, error=error))


def choice(value: Any, where: str, options: Sequence[str], *, error: type[Exception] = ValueError) -> str:
    """One of ``options`` (compared as text, so a YAML ``2`` matches the option ``"2"``)."""
    if str(value) not in options:
        raise _expected(error, where, "one of " + ", ".join(options), value)
    return str(value)


def text(value: Any, where: str, what: str, *, error: type[Exception] = ValueError) -> str:
    """A non-empty string; ``what`` says what kind (e.g. "a file path")."""
    if not isinstance(value, str) or not value:
        raise _expected(error, where, what, value)
    return value


def flag(value: Any, where: str, *, error: type[Exception] = ValueError) -> bool:
    """``true`` or ``false``, nothing that merely looks like one."""
    if not isinstance(value, bool):
        raise _expected(error, where, "true or false", value)
    return value
