"""The repository's one table writer: a header and rows of cells as Markdown, CSV or LaTeX.

A cell is a str (written as it is), None (missing: "–", empty in CSV), a number (`digits` decimals; in
CSV as it is, so it reads back exactly) or a MeanStd ("0.912 ± 0.004"; the mean alone when n is 1).
`best` names the columns (by index or header) whose highest value is bold, ties included: **x** in
Markdown, \\textbf{x} in LaTeX, nothing in CSV.

  report.write("out/table.md", ["method", "AUROC"], [["iForest", MeanStd(0.9, 0.01, 3)]], best=["AUROC"])

`aggregate` and `write_mean_std` make the comparison's tables: the mean ± std of each metric over the
rows (seeds) of a label, in Markdown a row per label and a column per (task, metric), in CSV a line
per number (`wide`, `long`).
"""

from __future__ import annotations

import csv
import io
import os
from typing import Callable, Iterable, NamedTuple, Sequence

import numpy as np

FORMATS = ("md", "csv", "tex")
_EXTENSIONS = {".md": "md", ".markdown": "md", ".csv": "csv", ".tex": "tex"}
_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


class MeanStd(NamedTuple):
  """The mean and standard deviation of n values (e.g. one metric over seeds)."""

  mean: float
  std: float
  n: int

  @classmethod
  def of(cls, values: Sequence[float]) -> MeanStd:
    return cls(float(np.mean(values)), float(np.std(values)), len(values))

  def format(self, digits: int = 3, pm: str = " ± ") -> str:
    return f"{self.mean:.{digits}f}{pm}{self.std:.{digits}f}" if self.n > 1 else f"{self.mean:.{digits}f}"


def _value(cell) -> float | None:
  """What `best` compares: a MeanStd's mean, a number, None for anything else."""
  if isinstance(cell, MeanStd):
    return cell.mean
  if isinstance(cell, (int, float, np.number)) and not isinstance(cell, bool):
    return float(cell)
  return None


def _text(cell, digits: int, pm: str = " ± ", missing: str = "–") -> str:
  if cell is None:
    return missing
  if isinstance(cell, MeanStd):
    return cell.format(digits, pm)
  if _value(cell) is not None and not isinstance(cell, (int, np.integer)):
    return f"{cell:.{digits}f}"
  return str(cell)


def _bold(header: Sequence[str], rows: Sequence[Sequence], best: Iterable[int | str]) -> set:
  """{(row, column)} of the highest value of each `best` column (every one that ties)."""
  out = set()
  for col in best:
    j = header.index(col) if isinstance(col, str) else col
    values = [(i, _value(r[j])) for i, r in enumerate(rows)]
    top = max((v for _, v in values if v is not None), default=None)
    out |= {(i, j) for i, v in values if top is not None and v == top}
  return out


def markdown(header: Sequence[str], rows: Sequence[Sequence], best: Iterable[int | str] = (),
             digits: int = 3) -> str:
  """A Markdown table, '\\n'-terminated: | a | b | lines under a |---|---| rule."""
  bold = _bold(header, rows, best)
  cells = [[f"**{t}**" if (i, j) in bold else t for j, t in enumerate(_text(c, digits) for c in r)]
           for i, r in enumerate(rows)]
  lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in cells]) + "\n"


def _latex_escape(s: str) -> str:
  return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in s)


def latex(header: Sequence[str], rows: Sequence[Sequence], best: Iterable[int | str] = (),
          digits: int = 3) -> str:
  """A LaTeX tabular (no package needed): text escaped, a column of numbers right-aligned."""
  bold = _bold(header, rows, best)
  align = "".join("r" if rows and all(c is None or _value(c) is not None for c in col) else "l"
                  for col in zip(*rows)) if rows else "l" * len(header)

  def tex(i, j, c):
    t = _text(c, digits, pm=r" $\pm$ ", missing="--") if c is None or _value(c) is not None else _latex_escape(str(c))
    return rf"\textbf{{{t}}}" if (i, j) in bold else t

  lines = [rf"\begin{{tabular}}{{{align}}}", r"\hline", " & ".join(_latex_escape(h) for h in header) + r" \\",
           r"\hline"]
  lines += [" & ".join(tex(i, j, c) for j, c in enumerate(r)) + r" \\" for i, r in enumerate(rows)]
  return "\n".join(lines + [r"\hline", r"\end{tabular}"]) + "\n"


def csv_text(header: Sequence[str], rows: Sequence[Sequence], digits: int = 3) -> str:
  """CSV (the csv module's default dialect, '\\r\\n' lines): numbers as they are, None empty."""
  buf = io.StringIO()
  w = csv.writer(buf)
  w.writerow(header)
  w.writerows([["" if c is None else c.format(digits) if isinstance(c, MeanStd) else c for c in r] for r in rows])
  return buf.getvalue()


def render(header: Sequence[str], rows: Sequence[Sequence], fmt: str = "md", best: Iterable[int | str] = (),
           digits: int = 3) -> str:
  """The table as `fmt`, one of FORMATS."""
  if fmt == "csv":
    return csv_text(header, rows, digits)
  if fmt not in FORMATS:
    raise ValueError(f"table format {fmt!r}: one of {FORMATS}")
  return (markdown if fmt == "md" else latex)(header, rows, best, digits)


def format_of(path: str) -> str:
  """The format a path's extension names: .md / .markdown, .csv, .tex."""
  ext = os.path.splitext(path)[1].lower()
  if ext not in _EXTENSIONS:
    raise ValueError(f"{path}: a table is written to a .md, .csv or .tex file (or give its format)")
  return _EXTENSIONS[ext]


def write(path: str, header: Sequence[str], rows: Sequence[Sequence], fmt: str | None = None,
          best: Iterable[int | str] = (), digits: int = 3, note: str = "") -> str:
  """Write the table to `path` as `fmt` (None: the path's extension), then `note` (not in CSV); the text."""
  fmt = fmt or format_of(path)
  text = render(header, rows, fmt, best, digits) + ("" if fmt == "csv" else note)
  with open(path, "w", newline="") as f:
    f.write(text)
  return text


def aggregate(rows: Iterable[dict], label: Callable[[dict], str | None], metrics: Sequence[str],
              by: str = "task") -> dict:
  """{label: {row[by]: {metric: MeanStd}}} over the rows (e.g. seeds) of each label(row), in first-seen
  order; rows labelled None and metrics a row lacks (or holds None for) are left out."""
  acc: dict = {}
  for r in rows:
    lab = label(r)
    if lab is None:
      continue
    for m in metrics:
      if r.get(m) is not None:
        acc.setdefault(lab, {}).setdefault(r[by], {}).setdefault(m, []).append(r[m])
  return {lab: {g: {m: MeanStd.of(v) for m, v in ms.items()} for g, ms in gs.items()} for lab, gs in acc.items()}


def wide(agg: dict, groups: Sequence[str], metrics: Sequence[str], count: str, label: str = "method",
         runs: str = "seeds") -> tuple[list[str], list[list]]:
  """(header, rows) of an `aggregate`: a row per label, a MeanStd (None: missing) per (group, metric),
  then the runs per group, '3/3/0' (the n of metric `count`; 0 where the label has none of a group)."""
  header = [label] + [f"{g} {m}" for g in groups for m in metrics] + [runs]
  rows = [[lab] + [gs.get(g, {}).get(m) for g in groups for m in metrics]
          + ["/".join(str(gs[g][count].n) if g in gs else "0" for g in groups)] for lab, gs in agg.items()]
  return header, rows


def long(agg: dict, groups: Sequence[str], metrics: Sequence[str], label: str = "method", group: str = "task",
         runs: str = "seeds") -> tuple[list[str], list[list]]:
  """(header, rows) of an `aggregate` in long format: label, group, metric, mean, std, runs."""
  rows = [[lab, g, m, *v] for lab, gs in agg.items() for g in groups for m in metrics
          if (v := gs.get(g, {}).get(m))]
  return [label, group, "metric", "mean", "std", runs], rows


def write_mean_std(stem: str, agg: dict, groups: Sequence[str], columns: Sequence[str], metrics: Sequence[str],
                   count: str, unranked: Iterable[str] = (), note: str = "") -> str:
  """STEM.md, the `wide` table of the `columns` metrics, the best mean of each column in bold (never of
  an `unranked` metric), then `note`; STEM.csv, the `long` table of every one of `metrics`. The Markdown."""
  write(stem + ".csv", *long(agg, groups, metrics))
  header, rows = wide(agg, groups, columns, count)
  unranked = set(unranked)
  best = [f"{g} {m}" for g in groups for m in columns if m not in unranked]
  return write(stem + ".md", header, rows, best=best, note=note)
