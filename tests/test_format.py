"""The reading formats shared by the terminal tables, the result summaries and the pages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotmpc import _export
from robotmpc._format import (
    BELOW_TINY,
    EXACT,
    TINY,
    error_text,
    number,
    percent,
    readable,
    relative_percent,
    seconds,
)
from robotmpc.experiments.reproduction.table import ComparisonRow, format_table
from robotmpc.reports import page


@pytest.mark.parametrize("value", [6118520.7, -4.2585e-36, 0.22013, -0.034741, 123456.0, 2.5e-4])
def test_a_number_reads_back_to_five_digits_with_a_bare_exponent(value: float) -> None:
    text = number(value)
    assert float(text) == pytest.approx(value, rel=5e-5)
    assert "e+" not in text and "e-0" not in text and len(text.replace("-", "").replace(".", "")) <= 8
    assert text.startswith("-") == (value < 0)


def test_exact_zero_missing_and_non_finite_numbers() -> None:
    assert number(0.0) == number(-0.0) == "0" and number(None) == "-"
    assert (number(math.nan), number(math.inf), number(-math.inf)) == ("nan", "inf", "-inf")
    assert number(7) == "7" and number(np.int64(7)) == "7" and number(np.float32(0.5)) == "0.5"
    assert number(1e7) == "1e7"  # trailing zeros of the mantissa dropped, as in 0.5 and 2.303


def test_errors_say_exact_and_below_round_off() -> None:
    assert error_text(0.0) == EXACT == "exact"
    for tiny in (4.2585e-36, -2e-13, np.float64(7.6e-34)):
        assert error_text(tiny) == BELOW_TINY == "below 1e-12"
    assert float(error_text(10 * TINY)) == pytest.approx(10 * TINY)  # at the threshold: a number
    assert float(error_text(-0.04288)) == pytest.approx(-0.04288)
    assert error_text(math.nan) == "nan" and error_text(math.inf) == "inf" and error_text(None) == "-"


def test_percent_of_a_fraction_and_against_a_reference() -> None:
    assert percent(-0.0645) == "-6.45 %" and percent(0.0025) == "+0.25 %"
    assert percent(None) == percent(math.nan) == percent(math.inf) == "-"
    assert relative_percent(6.1185e6, 6.5404e6) == percent((6.1185e6 - 6.5404e6) / 6.5404e6)
    assert relative_percent(-1.1, -1.0) == "-10.00 %"  # relative to |reference|
    for reference in (0.0, -0.0, 1e-36, None, math.nan):
        assert relative_percent(0.147, reference) == "-"  # zero, round-off, missing reference
    assert relative_percent(None, 1.0) == "-"


def test_seconds_from_milliseconds_to_minutes() -> None:
    assert seconds(0.044) == "0.044 s" and seconds(1.25) == "1.25 s" and seconds(27.43) == "27.4 s"
    assert seconds(59.9) == "59.9 s" and seconds(61.0) == "1 min 1 s" and seconds(133.4) == "2 min 13 s"
    assert seconds(0.0) == "0 s" and seconds(None) == seconds(math.nan) == "-"


def test_readable_rewrites_stored_numbers() -> None:
    text = readable("local optima found: 6.11852e+06 (5x); w=1e-06, tf 33.692699416227924 s")
    assert text == "local optima found: 6.11852e6 (5x); w=1e-6, tf 33.693 s"


def test_the_page_the_summaries_and_the_table_share_one_format() -> None:
    assert page.number is number and page.error_text is error_text and page.percent is percent
    assert page.seconds is seconds and _export.number is number and _export.error_number is error_text
    rows = [
        ComparisonRow("exact terminal", "max |terminal error|", 4.2585e-36, unit="rad"),
        ComparisonRow("closed loop", "|error q1|", 0.14704, report=0.0012, unit="rad"),
        ComparisonRow("exact terminal", "cost", 6118520.7, report=6540400.0, note="w=1e+07"),
    ]
    lines = format_table(rows).splitlines()[2:]
    assert BELOW_TINY in lines[0] and "e-36" not in lines[0]
    assert lines[1].split()[-1] == "-"  # an error has no relative difference to a 0.0012 reference
    assert number(6118520.7) in lines[2] and relative_percent(6118520.7, 6540400.0) in lines[2]
    assert lines[2].endswith("w=1e7")
    assert rows[0].to_dict()["robotmpc"] == 4.2585e-36  # the JSON keeps full precision
