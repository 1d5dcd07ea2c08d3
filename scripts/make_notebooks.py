"""Write notebooks/*.ipynb from the cell sources below (outputs stripped): python scripts/make_notebooks.py"""

import nbformat as nbf

def nb(cells):
  n = nbf.v4.new_notebook()
  n.metadata = {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
                "language_info": {"name": "python"}}
  n.cells = [nbf.v4.new_markdown_cell(c[1]) if c[0] == "md" else nbf.v4.new_code_cell(c[1]) for c in cells]
  for i, cell in enumerate(n.cells):  # fixed ids: regenerating a notebook changes only what was edited
    cell.id = f"cell-{i:02d}"
  return n

quick = [
("md", """# anofjax quickstart: from simulated data to an alarm

A small socket-mating dataset is simulated in MuJoCo, a small AnoF-Diff is trained on it, test windows
are scored with the parallel one-step scorer, a test episode is streamed through the online detector,
and the scorer is called as a plain function inside another jitted JAX function.

Runs top to bottom on a laptop CPU in a few minutes. `ANOFJAX_NOTEBOOK_QUICK=1` (set by the test suite)
shrinks the training further. Every step calls the package: nothing here is logic of its own."""),
("code", """import os, tempfile
import numpy as np
import jax, jax.numpy as jnp
import matplotlib.pyplot as plt
from sklearn.metrics import roc_curve

import anofjax
from anofjax import configs, experiment, metrics, online, online_eval
from anofjax import sources

QUICK = os.environ.get("ANOFJAX_NOTEBOOK_QUICK") == "1"
cfg = configs.get_config("smoke", task="socket")  # 6 training episodes, L = 32, a 16-32 U-Net
cfg.train.steps = 150 if QUICK else 800
cfg.eval.iterative = False
workdir = tempfile.mkdtemp(prefix="anofjax-quickstart-")
print(cfg.data.task, cfg.data.window, cfg.model.down_dims, cfg.train.steps, workdir)"""),
("md", "## 1. Simulate the socket task and look at it"),
("code", """eps = sources.load_episodes(cfg.data, progress=False)  # {train, calibration, test}: Episodes
test = eps["test"]
rate = test.meta["rate_hz"]
normal_i = int(np.flatnonzero(test.episode_kind == "normal")[0])
anom_i = int(np.flatnonzero(test.episode_kind != "normal")[0])
fig, axes = plt.subplots(1, 2, figsize=(11, 3.2), sharey=True)
for ax, i in zip(axes, (normal_i, anom_i)):
  ep = test.episode(i)
  t = np.arange(len(ep["label"])) / rate
  for c, name in enumerate(test.meta["force_names"][:3]):
    ax.plot(t, ep["force"][:, c], lw=0.8, label=name)
  ax.fill_between(t, 0, 1, where=ep["label"].astype(bool), color="red", alpha=0.15, transform=ax.get_xaxis_transform())
  ax.set_title(f"test episode {i}: {test.episode_kind[i]}"); ax.set_xlabel("time (s)")
axes[0].set_ylabel("force (N)"); axes[0].legend(fontsize=8)
plt.tight_layout()"""),
("md", "## 2. Train a small AnoF-Diff (p(f | x, c): force given state and condition)"),
("code", """result = experiment.train_and_evaluate(cfg, workdir, progress=False)
for r in result["rows"]:
  print(r["scorer"], {k: round(r[k], 3) for k in ("F1_c", "F1_best", "AUROC")})"""),
("md", "## 3. Score the test windows with the parallel scorer (K = 10 noise levels in one jitted call)"),
("code", """score_fn, params = anofjax.load_scorer(workdir)  # pure: params carry the scaling constants
splits = sources.load_splits(cfg.data, progress=False)
score = jax.jit(score_fn)
s_cal = np.asarray(score(params, splits["calibration"].roles(), jax.random.PRNGKey(0)))
s_test = np.asarray(score(params, splits["test"].roles(), jax.random.PRNGKey(1)))
y = splits["test"].label
m = metrics.detection_metrics(s_test, y, s_cal, k_std=0.5)
print({k: round(v, 3) for k, v in m.items()})
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.5))
bins = np.linspace(0, np.quantile(s_test, 0.99), 50)
a.hist(s_test[y == 0], bins, alpha=0.6, label="normal", density=True)
a.hist(s_test[y == 1], bins, alpha=0.6, label="anomalous", density=True)
a.axvline(m["threshold"], color="k", ls="--", label="F1_c threshold (mean + 0.5 std)")
a.set_xlabel("score"); a.legend(fontsize=8)
fpr, tpr, _ = roc_curve(y, s_test)
b.plot(fpr, tpr); b.plot([0, 1], [0, 1], ":", color="gray")
b.set_title(f"ROC, AUROC = {m['AUROC']:.3f}"); b.set_xlabel("false positive rate"); b.set_ylabel("true positive rate")
plt.tight_layout()"""),
("md", """## 4. Online: calibrate on 3 normal runs, stream an anomalous episode sample by sample

`online_eval.run` sets tau as the paper does online (max score over three normal runs) and saves it
with the model (`online.json`); the streaming detector keeps the last L samples in a fixed buffer."""),
("code", """calib = online_eval.run(workdir, runs=3, threshold_fit="max", progress=False)
tau = calib["threshold"]
restored = anofjax.detector.load(workdir)  # window length, channel counts, the saved tau
det = online.StreamingScorer(restored.fn, restored.params, restored.length, restored.dims, threshold=tau)
ep = test.episode(anom_i)
scores, alarms = np.full(len(ep["label"]), np.nan), np.zeros(len(ep["label"]), bool)
for i in range(len(ep["label"])):
  r = det.feed(ep["force"][i], ep["state"][i], ep["cond"][i])
  scores[i] = r["score"][0] if r["ready"][0] else np.nan
  alarms[i] = r["alarm"][0]  # score > tau on a full window, or a sensor that stays bad (r["health"])
alarm = np.flatnonzero(alarms)
t = np.arange(len(scores)) / rate
plt.figure(figsize=(11, 3))
plt.plot(t, scores, "k", lw=1, label="score")
plt.axhline(tau, color="tab:red", ls="--", label="tau (max of 3 normal runs)")
plt.fill_between(t, 0, 1, where=ep["label"].astype(bool), color="red", alpha=0.15, transform=plt.gca().get_xaxis_transform())
if len(alarm):
  plt.axvline(t[alarm[0]], color="tab:red", label=f"first alarm, {t[alarm[0]]:.2f} s")
plt.xlabel("time (s)"); plt.legend(fontsize=8)
print("labelled onset", t[np.flatnonzero(ep["label"])[0]], "s; per-rule online metrics:",
      {k: v["detected_fraction"] for k, v in calib["rules"].items()})"""),
("md", """## 5. The scorer inside another JAX pipeline

`score_fn(params, windows, key)` is pure, so it composes with `jit` and `vmap` like any JAX function:
here a jitted monitor that scores two robots' windows and returns the alarm flags and the worst score."""),
("code", """@jax.jit
def monitor(params, windows, key, tau):
  s = score_fn(params, windows, key)
  return s > tau, jnp.max(s)

two = jax.tree.map(lambda a: a[:2], splits["test"].roles())
flags, worst = monitor(params, two, jax.random.PRNGKey(2), tau)
per_robot = jax.vmap(lambda w, k: score_fn(params, jax.tree.map(lambda a: a[None], w), k)[0])(
    two, jax.random.split(jax.random.PRNGKey(3), 2))
print(flags, float(worst), per_robot)"""),
]

cmp = [
("md", """# The comparison, drawn from saved results

Reads `results/comparison.csv` (written by `python -m anofjax.compare`, see docs/results.md for the exact
command) and draws the paper-style comparison per task and per method, without retraining."""),
("code", """import csv, json, os
import numpy as np
import matplotlib.pyplot as plt

root = os.path.join(os.path.abspath(".."), "results")
rows = list(csv.DictReader(open(os.path.join(root, "comparison.csv"))))
tasks = list(dict.fromkeys(r["task"] for r in rows))
methods = list(dict.fromkeys(r["method"] for r in rows))
get = lambda m, t, k: next(((float(r["mean"]), float(r["std"])) for r in rows
                            if r["method"] == m and r["task"] == t and r["metric"] == k), (np.nan, 0.0))
print(len(methods), "methods x", len(tasks), "tasks")"""),
("code", """fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharey=True)
for ax, k in zip(axes, ("F1_c", "F1_best", "AUROC")):
  width = 0.8 / len(tasks)
  for j, t in enumerate(tasks):
    mean, std = zip(*(get(m, t, k) for m in methods))
    ax.barh(np.arange(len(methods)) + j * width, mean, width, xerr=std, label=t)
  ax.set_title(k); ax.set_xlim(0.3, 1.0)
axes[0].set_yticks(np.arange(len(methods)) + 0.4 - 0.4 / len(tasks), methods, fontsize=8)
axes[-1].legend(fontsize=8, loc="lower right")
plt.tight_layout()"""),
("code", """speed = json.load(open(os.path.join(root, "speed.json")))
names = [r["method"] for r in speed["rows"]]
secs = [r["seconds_per_batch"] for r in speed["rows"]]
plt.figure(figsize=(7, 2.8))
plt.barh(names, secs); plt.xscale("log")
plt.xlabel(f"seconds per batch of {speed['batch']} windows ({speed['machine']})")
plt.tight_layout()"""),
]

nbf.write(nb(quick), "notebooks/quickstart.ipynb")
nbf.write(nb(cmp), "notebooks/compare.ipynb")
