"""The one validation helper every settings table uses: what it accepts, and the message when it refuses."""

from __future__ import annotations

import math

import pytest

from fusion import validation as check


class TableError(ValueError):
    pass


@pytest.mark.parametrize("value", [True, "3", None, math.nan, math.inf, [1]])
def test_a_number_is_a_finite_int_or_float_and_nothing_that_looks_like_one(value):
    with pytest.raises(TableError, match=r"^file\.yaml: rate_hz: expected a number from 1 to 10, got "):
        check.number(value, "file.yaml: rate_hz", 1, 10, error=TableError)


def test_ranges_are_inclusive_and_above_is_strict():
    assert check.number(1, "k", 1, 10) == 1.0 and check.number(10.0, "k", 1, 10) == 10.0
    with pytest.raises(ValueError, match="k: expected a number above 0, got 0"):
        check.number(0, "k", above=0)
    assert check.number(1e-9, "k", above=0) == 1e-9


def test_whole_numbers_accept_integral_floats_only():
    assert check.whole_number(3.0, "sysid", 1, 255) == 3 and isinstance(check.whole_number(3.0, "sysid"), int)
    with pytest.raises(ValueError, match="sysid: expected a whole number from 1 to 255, got 3.5"):
        check.whole_number(3.5, "sysid", 1, 255)


def test_choice_text_and_flag_say_what_was_expected():
    assert check.choice(2, "protocol", ("1", "2")) == "2"
    with pytest.raises(ValueError, match="range: expected one of 2g, 4g, got '3g'"):
        check.choice("3g", "range", ("2g", "4g"))
    with pytest.raises(ValueError, match="board: expected a board name, got ''"):
        check.text("", "board", "a board name")
    with pytest.raises(ValueError, match="signing: expected true or false, got 'yes'"):
        check.flag("yes", "signing")
