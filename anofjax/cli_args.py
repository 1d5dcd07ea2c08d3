"""argparse types shared by the `python -m anofjax.*` entry points."""

from __future__ import annotations

import argparse


def at_least_one(text: str) -> int:
  """An int >= 1 (argparse prefixes the flag to the message, e.g. `argument --runs: must be >= 1, got 0`)."""
  try:
    n = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
  if n < 1:
    raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
  return n
