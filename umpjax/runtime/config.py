"""The config kit of training and evaluation: typed blocks whose fields each declare their
default, their check and their one line of help once (`field`), the checks, and the one
parser of comma-separated lists.

A `Block` is a frozen dataclass (hashable: a valid static jit argument) that checks every
field when it is built; a bad value is one line, `<block>.<field>=<value>: <what is
allowed>`. A `Check` says what it allows (`allowed`), so `--help` (umpjax/confighelp.py)
prints it without calling it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, ClassVar

SEED_LIMIT = 2**32  # seeds are in [0, 2**32): jax.random.PRNGKey's range on every backend


@dataclasses.dataclass(frozen=True)
class Check:
    """A field's check: `validate(qualified name, value)` raises ValueError in one line;
    `allowed` words what passes, as `--help` prints it ('an integer >= 1')."""

    allowed: str
    validate: Callable[[str, Any], Any]

    def __call__(self, name: str, value) -> None:
        self.validate(name, value)


def _predicate(allowed: str, ok: Callable[[Any], bool]) -> Check:
    """A check that `ok(value)` holds, whose error says `must be <allowed>`."""

    def validate(name, value):
        if not ok(value):
            raise ValueError(f"{name}={value!r}: must be {allowed}")

    return Check(allowed, validate)


def integer(low: int, high: int | None = None) -> Check:
    """An integer in [low, high] (high None: no upper bound)."""
    return _predicate(
        f"an integer >= {low}" if high is None else f"an integer between {low} and {high}",
        lambda value: (
            not isinstance(value, bool)
            and isinstance(value, int)
            and value >= low
            and (high is None or value <= high)
        ),
    )


def number(low: float, high: float = math.inf, low_open: bool = False, high_open: bool = False):
    """A finite number in the interval from low to high (open or closed ends)."""
    interval = (
        ("(" if low_open else "[")
        + f"{low:g}, "
        + ("inf)" if high == math.inf else f"{high:g}" + (")" if high_open else "]"))
    )
    return _predicate(
        f"a finite number in {interval}",
        lambda value: (
            not isinstance(value, bool)
            and isinstance(value, (int, float))
            and math.isfinite(value)
            and (value > low if low_open else value >= low)
            and (value < high if high_open else value <= high)
        ),
    )


def choice(allowed: tuple[str, ...]) -> Check:
    """One of the strings `allowed`."""
    return _predicate(f"one of {', '.join(allowed)}", lambda value: value in allowed)


BOOL = _predicate("True or False", lambda value: isinstance(value, bool))
COUNT = integer(1)
NONNEGATIVE_INTEGER = integer(0)
POSITIVE = number(0.0, low_open=True)
RATE = POSITIVE  # a learning rate
NONNEGATIVE = number(0.0)
FRACTION = number(0.0, 1.0)
SEED = integer(0, SEED_LIMIT - 1)


def unchecked(allowed: str) -> Check:
    """A field checked with the others (the block's `_check_fields`), or not at all;
    `allowed` says what passes there."""
    return Check(allowed, lambda name, value: None)


def field(default, check: Check, help: str):  # noqa: A002 — the declaration's own word
    """A `Block` field: its default, its `Check` and its one line of help (`--help`)."""
    return dataclasses.field(default=default, metadata={"check": check, "help": help})


def require(ok: bool, message: str) -> None:
    """ValueError(message) unless ok: a check between fields."""
    if not ok:
        raise ValueError(message)


@dataclasses.dataclass(frozen=True)
class Block:
    """A config block as a frozen, hashable dataclass.

    Subclasses declare fields with `field(default, check, help)` and set `name` (the block's
    key in the config, the prefix of its error messages).
    """

    name: ClassVar[str] = ""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            f.metadata["check"](self.qualified(f.name), getattr(self, f.name))
        self._check_fields()

    def qualified(self, field: str) -> str:
        return f"{self.name}.{field}" if self.name else field

    def _check_fields(self) -> None:
        """Checks between fields (each field alone is checked already)."""

    @classmethod
    def _migrate(cls, values: dict) -> dict:
        """Fills fields that configs written by older versions lack (default: the field's
        default, which is the setting those versions used)."""
        return values

    @classmethod
    def from_config(cls, config) -> Block:
        """Builds the block from a mapping of its fields; an unknown field is an error."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        refuse_unknown(cls.name, config, known)
        values = {name: config[name] for name in known if name in config}
        for name, value in values.items():  # JSON and flags may write 3.0 for 3
            if (
                isinstance(known[name].default, int)
                and isinstance(value, float)
                and value.is_integer()
            ):
                values[name] = int(value)
        return cls(**cls._migrate(values))

    def to_config_dict(self) -> dict:
        return dataclasses.asdict(self)


def refuse_unknown(block: str, config, known) -> None:
    """ValueError naming the first field of `config` not in `known` ('il.foo')."""
    for name in config.keys():
        if name not in known:
            where = f"{block}.{name}" if block else name
            raise ValueError(f"{where}: no such config field; known: {', '.join(sorted(known))}")


_SIGNS = {"": lambda x: True, "positive": lambda x: x > 0, "non-negative": lambda x: x >= 0}


def parse_list(name: str, value, kind: type = str, sign: str = "", empty: bool = False) -> tuple:
    """The items of a comma-separated string ('20,50,100'; or a list, or one number) as
    `kind`: str, or int or float, finite and `sign` ('', 'positive', 'non-negative').
    ValueError in one line naming `value` for an empty item, a repeat or an item that is
    not such a number. `empty`: '' gives (), else it is an error too."""
    if isinstance(value, (list, tuple)):
        items = [str(v).strip() for v in value]
    else:
        items = [s.strip() for s in str(value).split(",")]
    if items == [""]:
        if empty:
            return ()
        raise ValueError(f"{name}={value!r}: empty list; give comma-separated values")
    if "" in items:
        raise ValueError(f"{name}={value!r}: empty item in the comma-separated list")
    out = [item if kind is str else _number(name, value, item, kind, sign) for item in items]
    if len(set(out)) != len(out):
        raise ValueError(f"{name}={value!r}: a value appears twice")
    return tuple(out)


def _number(name: str, value, item: str, kind: type, sign: str):
    """`item` of the list `value` as a finite `kind` of `sign`; ValueError naming it if not."""
    try:
        number = float(item)
    except ValueError:
        number = math.nan
    if math.isfinite(number) and (kind is float or number.is_integer()) and _SIGNS[sign](number):
        return kind(number)
    word = "integer" if kind is int else "number"
    what = f"{sign} {word}" if sign else word
    example = "20,50,100" if kind is int else "0,0.5,1" if sign == "non-negative" else "0.5,1,2"
    raise ValueError(
        f"{name}={value!r}: {item!r} is not {'an' if what[0] in 'aeiou' else 'a'} {what}; "
        f"expected comma-separated {word}s, e.g. {example}"
    )
