"""Quantities as a case file writes them: a number and a unit ("30 mm", "193 GPa"),
converted to SI with pint; anything else (arithmetic, a unit alone, a number beyond the
floating-point range) is refused before pint evaluates it. A time or a rate of the DEM
may be counted in its time steps instead ("2000 steps", "5e-4 /step": :class:`InSteps`).
And the strict types of the values that have no unit: a float is not an integer, a
boolean is no number."""
from __future__ import annotations

import math
import re
import typing
from dataclasses import dataclass
from typing import Literal

import pint

UREG = pint.UnitRegistry()
UREG.define("step = [dem_step]")      # one DEM time step, made SI by the case's time step
SI_UNITS = {"m": "length", "kg/m^3": "density", "N/m": "stiffness", "Pa": "pressure",
            "s": "time", "m/s": "velocity", "m/s^2": "acceleration", "rad": "angle",
            "N/m^3": "stiffness per area", "1/s": "rate"}
EXAMPLES = {"m": "30 mm", "kg/m^3": "7800 kg/m^3", "N/m": "2e5 N/m", "Pa": "193 GPa",
            "s": "1e-6 s", "m/s": "0.5 m/s", "m/s^2": "9.81 m/s^2", "rad": "90 deg",
            "N/m^3": "1e10 N/m^3", "1/s": "300 /s"}
STEP_EXAMPLES = {"s": "2000 steps", "1/s": "5e-4 /step"}
STEP_POWER = {"s": 1, "1/s": -1}     # a time counts steps, a rate is per step
# A quantity as the case writes it: a decimal number, then a unit of words with small
# integer powers joined by spaces, * or / (e.g. "7.8 g/cm^3", "1e13 N/m^3", "300 /s").
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d{1,3})?"
_WORD = r"[A-Za-zµμ°]+(?:\^[+-]?\d)?"
QUANTITY = re.compile(rf"\s*({_NUMBER})\s*(/?\s*{_WORD}(?:\s*[*/]\s*{_WORD}|\s+{_WORD})*)\s*")
UNITLESS = re.compile(rf"\s*{_NUMBER}\s*")
MAX_QUANTITY = 64            # characters of a quantity string


def _a(kind: str) -> str:
    return ("an " if kind[0] in "aeiou" else "a ") + kind


@dataclass(frozen=True)
class InSteps:
    """A time (power 1, "2000 steps") or a rate (power −1, "5e-4 /step") of the DEM counted
    in its time steps, so that it keeps its length in steps when the contact stiffness
    changes the step; the case makes it SI once its step is known."""
    value: float
    power: int

    def si(self, step: float) -> float:
        """The value in s or 1/s at the time step ``step`` (s)."""
        return self.value * step ** self.power


def quantity(value, unit: str, steps: bool = False) -> float | InSteps:
    """``value`` ("30 mm") converted to the SI ``unit`` ("m"); with ``steps`` a time or a
    rate may be counted in DEM steps ("2000 steps", "5e-4 /step": an :class:`InSteps`).
    Raises ValueError with the reason. A bare number is taken as radians for an angle and
    as 1/s for a rate only."""
    kind, example = SI_UNITS[unit], EXAMPLES[unit]
    if steps:
        example = f"{example}\" or \"{STEP_EXAMPLES[unit]}"
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise ValueError(f"expected {_a(kind)} with a unit, e.g. \"{example}\"")
    if isinstance(value, str) and len(value) > MAX_QUANTITY:
        raise ValueError(f"a quantity of {len(value):,} characters: write a number and a unit, e.g. \"{example}\"")
    if not isinstance(value, str) or UNITLESS.fullmatch(value):
        if unit not in ("rad", "1/s"):
            raise ValueError(f"missing unit: expected {_a(kind)}, e.g. \"{example}\"")
        number, text = float(value), unit
    else:
        match = QUANTITY.fullmatch(value)
        if match is None:
            raise ValueError(f"cannot read \"{value[:MAX_QUANTITY]}\" as {_a(kind)}: write a number and a unit, "
                             f"e.g. \"{example}\"")
        number, text = float(match.group(1)), match.group(2)
    if not math.isfinite(number):
        raise ValueError(f"{value!r} is not a finite number")
    try:
        q = UREG.Quantity(number, "1" + text if text.startswith("/") else text)
    except (pint.errors.PintError, ValueError, TypeError, AttributeError):
        raise ValueError(f"unknown unit \"{text}\": expected {_a(kind)}, e.g. \"{example}\"") from None
    per_step = UREG.step ** STEP_POWER.get(unit, 0)
    if steps and q.dimensionality == per_step.dimensionality:
        count = float(q.to(per_step).magnitude)
        if not count > 0:
            raise ValueError("must be more than 0")
        return InSteps(count, STEP_POWER[unit])
    try:
        si = float(q.to(unit).magnitude)
    except pint.errors.DimensionalityError:
        raise ValueError(f"unit \"{q.units:~}\" is not {_a(kind)} (expected e.g. \"{example}\")") from None
    if not math.isfinite(si):
        raise ValueError(f"{value!r} is not a finite {kind} in SI")
    return si


def strict(value, field):
    """``value`` of a field that has no unit, if its TOML type is the field's: a boolean
    only for a switch, an integer only for a count (not 2.5, not true), a number for a
    number (not "0.5", not true), a string for a choice, a list for a list."""
    kind = field.type_
    if field.shape != 1:
        if not isinstance(value, list):
            raise ValueError("expected a list, e.g. [\"wrinkle\"]")
        return value
    if typing.get_origin(kind) is Literal:
        choices = typing.get_args(kind)
        if not isinstance(value, str):
            raise ValueError(f"expected one of {', '.join(repr(c) for c in choices)}")
        return value
    if not isinstance(kind, type):
        return value
    if issubclass(kind, bool):
        if not isinstance(value, bool):
            raise ValueError("expected true or false")
    elif issubclass(kind, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError("expected a whole number")
    elif issubclass(kind, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError("expected a number")
    return value
