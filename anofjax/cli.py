"""absl flag parsing for the `python -m anofjax.*` entry points.

Each entry point defines its flags on its own `flags.FlagValues` (built inside `main`, so importing a
module defines nothing on absl's global FLAGS: a pipeline that imports anofjax keeps its own `--workdir`).
"""

from __future__ import annotations

import contextvars
import re
import sys
from typing import Callable, Sequence

from absl import flags


class IntListParser(flags.ListParser):
  """A comma-separated list of ints, each >= lower_bound: --seeds=0,1,2."""

  def __init__(self, lower_bound: int | None = None):
    super().__init__()
    self.lower_bound = lower_bound

  def parse(self, argument):
    items = super().parse(argument)
    try:
      values = [int(v) for v in items]
    except ValueError:
      raise ValueError(f"expected comma-separated integers, got {argument!r}") from None
    low = [v for v in values if self.lower_bound is not None and v < self.lower_bound]
    if low:
      raise ValueError(f"each value must be >= {self.lower_bound}, got {low[0]}")
    return values

  def flag_type(self):
    return "comma-separated list of ints"


def define_int_list(name: str, default, help_string: str, fv: flags.FlagValues, lower_bound=None) -> None:
  flags.DEFINE(IntListParser(lower_bound), name, default, help_string, flag_values=fv,
               serializer=flags.CsvListSerializer(","))


# The command line `parse` is reading: a config flag defines a flag per --config.* override in it.
_ARGV = contextvars.ContextVar("argv", default=None)


def argv() -> list[str] | None:
  """The command line `parse` is reading (None outside it): a config flag defined then reads its overrides there."""
  return _ARGV.get()


def parse(define: Callable[[flags.FlagValues], None], argv: Sequence[str] | None, prog: str,
          doc: str) -> flags.FlagValues:
  """Flags defined by `define`, parsed from argv (without the program name; None: sys.argv[1:]).

  --help prints the usage and exits 0; a bad flag or a stray argument prints one line and exits 2.
  """
  argv = args(argv)
  fv = flags.FlagValues()
  token = _ARGV.set([prog] + argv)
  try:
    define(fv)  # a config flag reads its --config.* overrides here
    if any(a in ("-h", "--help", "--helpshort", "--helpfull") for a in argv):
      print(f"usage: {prog} [flags]\n\n{doc.strip()}\n\nflags:\n{_help(fv)}")
      raise SystemExit(0)
    rest = fv([prog] + argv)
  except (AttributeError, KeyError) as e:  # ml_collections' config_flags on an unknown --config.* key
    usage_error(prog, "unknown config key " + str(e).strip("'\"").replace("\\n", " ").replace("\\'", "'"))
  except flags.Error as e:
    missing = re.match(r"flag --(\w+)=None: Flag --\w+ must have a value other than None", str(e))
    usage_error(prog, f"--{missing.group(1)} is required" if missing else str(e))
  finally:
    _ARGV.reset(token)
  if len(rest) > 1:
    usage_error(prog, f"unexpected arguments {rest[1:]} (flags are --name=value)")
  return fv


def check(prog: str, fn: Callable[[], object]) -> None:
  """Run `fn`, a check of the parsed flags' values (finite, in range, consistent); its ValueError exits 2
  with the message, as a bad flag does, before the entry point does any work."""
  try:
    fn()
  except ValueError as e:
    usage_error(prog, str(e))


def args(argv: Sequence[str] | None) -> list[str]:
  """The arguments without the program name (None: sys.argv[1:])."""
  return list(sys.argv[1:] if argv is None else argv)


def _help(fv: flags.FlagValues) -> str:
  lines = []
  for name in sorted(fv):
    f = fv[name]
    shown = f.default is not None and "\n" not in f.default_as_str  # a config's default is pages long
    default = f" (default: {f.default_as_str})" if shown else ""
    lines.append(f"  --{'[no]' if f.boolean else ''}{name}: {f.help}{default}")
  return "\n".join(lines)


def usage_error(prog: str, message: str):
  """Exit 2 with `prog: message` on stderr, as a bad flag does."""
  print(f"{prog}: {message}\nTry {prog} --help.", file=sys.stderr)
  raise SystemExit(2)
