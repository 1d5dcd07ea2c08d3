"""One check for every number that decides an alarm or a run: finite, of the right kind, in range.

A NaN threshold never alarms and a negative rate gives a NaN level, silently; every entry point that
takes such a value (alarm rules, the streaming detector, calibration, an export's metadata, CLI flags)
passes it through `number`, which refuses it with the name, the value, the range and a fix. No
imports from the package: every layer may use it.
"""

from __future__ import annotations

import math


def number(name: str, value, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
           integer: bool = False, fix: str = "") -> float:
  """`value` as a float (an int if `integer`), or ValueError naming `name`, the value, the allowed range
  and `fix`. A bool or a string is no number; NaN and +-inf are always refused; lo/hi bound the value
  (open: strictly)."""
  what = "an integer" if integer else "a number"
  hint = f"; {fix}" if fix else ""
  if isinstance(value, (bool, str, bytes)) or getattr(value, "dtype", None) == bool:
    raise ValueError(f"{name} = {value!r}: must be {what}{hint}")
  try:
    v = float(value)
  except (TypeError, ValueError):
    raise ValueError(f"{name} = {value!r}: must be {what}{hint}") from None
  if not math.isfinite(v):
    raise ValueError(f"{name} = {value!r}: must be finite{hint}")
  if integer and not v.is_integer():
    raise ValueError(f"{name} = {value!r}: must be {what}{hint}")
  too_low = lo is not None and (v <= lo if lo_open else v < lo)
  too_high = hi is not None and (v >= hi if hi_open else v > hi)
  if too_low or too_high:
    if lo is not None and hi is not None:
      allowed = f"lie in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    elif lo is not None:
      allowed = f"be {'>' if lo_open else '>='} {lo}"
    else:
      allowed = f"be {'<' if hi_open else '<='} {hi}"
    raise ValueError(f"{name} = {value!r}: must {allowed}{hint}")
  return int(v) if integer else v
