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


def add_timesteps(ap: argparse.ArgumentParser) -> None:
  ap.add_argument("--timesteps", type=int, nargs="+", default=None,
                  help="AnoF-Diff's K noise levels, e.g. --timesteps 1 10 20 (default: the method's)")


def score_settings(args: argparse.Namespace) -> dict:
  """The score settings given on the command line (for anofjax.inference.load)."""
  return {} if args.timesteps is None else {"timesteps": tuple(args.timesteps)}
