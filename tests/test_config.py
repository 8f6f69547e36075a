"""The config kit (umpjax/runtime/config.py): checks that say what they allow, and the one
parser of comma-separated lists that training and evaluation share."""

import re

import pytest

from umpjax.runtime import config


@pytest.mark.parametrize(
    "value, kind, sign, expected",
    [
        ("20,50,100", int, "", (20, 50, 100)),
        (100, int, "", (100,)),
        ([0.5, 1], float, "positive", (0.5, 1.0)),
        ("0, 0.5", float, "non-negative", (0.0, 0.5)),
        ("uniform,circle", str, "", ("uniform", "circle")),
    ],
)
def test_a_list_parses_into_its_kind(value, kind, sign, expected):
    assert config.parse_list("x", value, kind, sign) == expected


@pytest.mark.parametrize(
    "value, kind, sign, message",
    [
        ("", str, "", "x='': empty list; give comma-separated values"),
        ("a,,b", str, "", "x='a,,b': empty item in the comma-separated list"),
        ("1,1", int, "", "x='1,1': a value appears twice"),
        ("2.5", int, "", "x='2.5': '2.5' is not an integer; expected comma-separated integers"),
        ("0,1", float, "positive", "x='0,1': '0' is not a positive number; expected"),
        ("nan", float, "", "x='nan': 'nan' is not a number"),
        ("-1", int, "non-negative", "x='-1': '-1' is not a non-negative integer"),
    ],
)
def test_a_bad_list_is_one_line_naming_it(value, kind, sign, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        config.parse_list("x", value, kind, sign)


def test_an_empty_list_may_be_allowed():
    assert config.parse_list("x", "", float, "positive", empty=True) == ()


def test_a_check_words_what_it_allows_as_its_error_does():
    for check, bad in ((config.COUNT, 0), (config.FRACTION, 2.0), (config.BOOL, "yes")):
        with pytest.raises(
            ValueError, match=f"^{re.escape(f'x={bad!r}: must be {check.allowed}')}$"
        ):
            check("x", bad)
    assert config.choice(("a", "b")).allowed == "one of a, b"
    assert config.integer(0, 3).allowed == "an integer between 0 and 3"
    assert config.number(0.0, 1.0, low_open=True).allowed == "a finite number in (0, 1]"
