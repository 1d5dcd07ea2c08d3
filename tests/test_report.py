"""The one table writer: Markdown, CSV and LaTeX of the same rows, best in bold, mean ± std."""

import csv
import io

import pytest

from anofjax import report
from anofjax.report import MeanStd

HEADER = ["method", "AUROC", "F1_c", "note"]
ROWS = [["iForest", MeanStd(0.9, 0.01, 3), 0.5, "a_b"],
        ["AnoF-Diff", MeanStd(0.95, 0.02, 3), None, "c & d"],
        ["KNN", MeanStd(0.95, 0.0, 1), 0.75, ""]]


def test_markdown_of_a_small_table():
  assert report.markdown(HEADER, ROWS) == (
      "| method | AUROC | F1_c | note |\n"
      "|---|---|---|---|\n"
      "| iForest | 0.900 ± 0.010 | 0.500 | a_b |\n"
      "| AnoF-Diff | 0.950 ± 0.020 | – | c & d |\n"
      "| KNN | 0.950 | 0.750 |  |\n")


def test_the_best_of_each_named_column_is_bold_ties_included():
  md = report.markdown(HEADER, ROWS, best=["AUROC", 2, "note"]).splitlines()
  assert md[2] == "| iForest | 0.900 ± 0.010 | 0.500 | a_b |"
  assert md[3] == "| AnoF-Diff | **0.950 ± 0.020** | – | c & d |"  # the mean decides; text is never best
  assert md[4] == "| KNN | **0.950** | **0.750** |  |"
  # a column not named is never bold, even where it holds the highest value
  assert "**" not in report.markdown(HEADER, ROWS, best=["note"])


def test_mean_std_formatting():
  assert MeanStd(0.91234, 0.00456, 3).format() == "0.912 ± 0.005"
  assert MeanStd(0.91234, 0.0, 1).format() == "0.912"  # one run: no spread to show
  assert MeanStd(0.91234, 0.00456, 2).format(2, pm=" +- ") == "0.91 +- 0.00"
  m = MeanStd.of([0.8, 0.9, 1.0])
  assert m == pytest.approx((0.9, (0.02 / 3) ** 0.5, 3)) and m.n == 3
  assert report.markdown(["x"], [[1.23456]], digits=4) == "| x |\n|---|\n| 1.2346 |\n"


def test_csv_reads_back_with_the_csv_module():
  rows = [["iForest", 0.123456789012345, 3, None, MeanStd(0.9, 0.01, 3)], ["a, \"quoted\" name", -1e-12, 0, "x", "y"]]
  text = report.csv_text(["method", "mean", "n", "missing", "both"], rows)
  assert text.startswith("method,mean,n,missing,both\r\n")
  back = list(csv.reader(io.StringIO(text)))
  assert back[0] == ["method", "mean", "n", "missing", "both"]
  assert back[1] == ["iForest", "0.123456789012345", "3", "", "0.900 ± 0.010"]
  assert back[2][0] == "a, \"quoted\" name" and float(back[2][1]) == -1e-12  # numbers exactly, not rounded
  assert "**" not in report.render(HEADER, ROWS, "csv", best=["AUROC"])


def test_latex_escapes_text_bolds_the_best_and_aligns_numbers_right():
  assert report.latex(HEADER, ROWS, best=["AUROC"]) == (
      "\\begin{tabular}{lrrl}\n"
      "\\hline\n"
      "method & AUROC & F1\\_c & note \\\\\n"
      "\\hline\n"
      "iForest & 0.900 $\\pm$ 0.010 & 0.500 & a\\_b \\\\\n"
      "AnoF-Diff & \\textbf{0.950 $\\pm$ 0.020} & -- & c \\& d \\\\\n"
      "KNN & \\textbf{0.950} & 0.750 &  \\\\\n"
      "\\hline\n"
      "\\end{tabular}\n")


def test_write_takes_the_format_from_the_extension_or_the_argument(tmp_path):
  for name, start in (("t.md", "| method |"), ("t.csv", "method,AUROC"), ("t.tex", "\\begin{tabular}")):
    text = report.write(str(tmp_path / name), HEADER, ROWS, note="" if name == "t.csv" else "\nnote\n")
    assert text.startswith(start) and open(tmp_path / name, newline="").read() == text
  assert open(tmp_path / "t.md").read().endswith("|  |\n\nnote\n")
  assert report.write(str(tmp_path / "t.csv"), HEADER, ROWS, note="never in CSV").endswith("\r\n")
  assert report.write(str(tmp_path / "table.txt"), HEADER, ROWS, fmt="md").startswith("| method |")
  with pytest.raises(ValueError, match=r"\.md, \.csv or \.tex"):
    report.write(str(tmp_path / "table.txt"), HEADER, ROWS)
  with pytest.raises(ValueError, match="one of"):
    report.render(HEADER, ROWS, "html")


def test_mean_std_tables_of_rows_over_seeds(tmp_path):
  rows = [dict(method="A", task="t1", AUROC=0.8, delay=2.0), dict(method="A", task="t1", AUROC=0.9, delay=None),
          dict(method="B", task="t1", AUROC=0.6, delay=1.0), dict(method="B", task="t2", AUROC=0.7, delay=1.0),
          dict(method="skipped", task="t1", AUROC=1.0)]
  agg = report.aggregate(rows, lambda r: None if r["method"] == "skipped" else r["method"], ("AUROC", "delay"))
  assert list(agg) == ["A", "B"] and agg["A"]["t1"]["AUROC"] == pytest.approx((0.85, 0.05, 2))
  assert agg["A"]["t1"]["delay"] == (2.0, 0.0, 1)  # a None is no value
  header, wide = report.wide(agg, ["t1", "t2"], ["AUROC"], count="AUROC")
  assert header == ["method", "t1 AUROC", "t2 AUROC", "seeds"]
  assert wide[0][1:] == [agg["A"]["t1"]["AUROC"], None, "2/0"]
  header, long = report.long(agg, ["t1", "t2"], ["AUROC", "delay"])
  assert header == ["method", "task", "metric", "mean", "std", "seeds"]
  assert [r[:3] for r in long] == [["A", "t1", "AUROC"], ["A", "t1", "delay"], ["B", "t1", "AUROC"],
                                   ["B", "t1", "delay"], ["B", "t2", "AUROC"], ["B", "t2", "delay"]]
  md = report.write_mean_std(str(tmp_path / "x"), agg, ["t1"], ["AUROC", "delay"], ("AUROC", "delay"),
                             count="AUROC", unranked=("delay",), note="\nend\n")
  assert md == ("| method | t1 AUROC | t1 delay | seeds |\n|---|---|---|---|\n"
                "| A | **0.850 ± 0.050** | 2.000 | 2 |\n| B | 0.600 | 1.000 | 1 |\n\nend\n")
  assert [r["metric"] for r in csv.DictReader(open(tmp_path / "x.csv"))] == ["AUROC", "delay"] * 2
