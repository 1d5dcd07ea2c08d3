"""Replay an episode through the streaming scorer and draw it (the picture of the paper's video).

python -m anofjax.replay --workdir runs/socket --episode 25 --out docs/replay-socket.png

The episodes come from the workdir's own data config (simulated, CSV or a shipped dataset).

Threshold: the one `python -m anofjax.online_eval` saved in the workdir (online.json) for this scorer, if any;
otherwise, or with `--threshold_fit`, fitted here: by default the paper's online rule, the maximum score
over `--calibration_runs` normal calibration episodes streamed the same way.
"""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from absl import flags  # noqa: E402

import ml_collections  # noqa: E402

from anofjax import alarms, cli, detector, online  # noqa: E402
from anofjax import sources  # noqa: E402


def stream_episode(det: online.StreamingScorer, ep: dict) -> np.ndarray:
  """Scores [T] of one episode fed sample by sample (NaN until the first full window)."""
  det.reset()
  out = np.full(len(ep["label"]), np.nan)
  for i in range(len(ep["label"])):
    r = det.feed(ep["force"][i:i + 1], ep["state"][i:i + 1], ep["cond"][i:i + 1])
    if r["ready"][0]:
      out[i] = r["score"][0]
  return out


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("workdir", None, "trained workdir", required=True, flag_values=fv)
  flags.DEFINE_integer("episode", None, "test episode index (default: first anomalous)", flag_values=fv)
  flags.DEFINE_integer("calibration_runs", 3, "normal calibration episodes streamed when calibrating here",
                       flag_values=fv)
  flags.DEFINE_enum("threshold_fit", None, alarms.THRESHOLD_FITS,
                    "fit tau here with this threshold fit instead of using the workdir's online.json", flag_values=fv)
  flags.DEFINE_integer("seed", 0, "streaming noise key", flag_values=fv)
  flags.DEFINE_string("out", None, "the picture to write, e.g. replay.png", required=True, flag_values=fv)


def main(argv=None) -> None:
  args = cli.parse(_define, argv, "python -m anofjax.replay", __doc__)
  restored = detector.load(args.workdir)  # one restore: scorer, params, sizes
  length, dims, fn, params = restored.length, restored.dims, restored.fn, restored.params
  eps = sources.load_episodes(ml_collections.ConfigDict(restored.meta["config"]["data"]), progress=False)
  task = restored.meta["config"]["data"]["task"]
  offline = json.load(open(f"{args.workdir}/eval.json"))["rows"][0]  # its threshold is drawn too
  # Streamed for its scores only (the alarms are the threshold rule's, below): a threshold that never fires.
  det = online.StreamingScorer(fn, params, length, dims, threshold=float(np.finfo(np.float32).max), seed=args.seed)
  if args.threshold_fit is None and restored.threshold is not None:  # calibrated for this scorer and settings
    saved = restored.calibration
    tau, fit, runs = restored.threshold, saved["rule"], saved["calibration_runs"]
  else:
    fit, runs = args.threshold_fit or "max", args.calibration_runs
    cal = [stream_episode(det, eps["calibration"].episode(i)) for i in range(runs)]
    tau = alarms.fit_threshold(cal, fit, not_ready=length - 1).level
  test = eps["test"]
  i = args.episode if args.episode is not None else int(np.flatnonzero(test.episode_kind != "normal")[0])
  ep = test.episode(i)
  s = stream_episode(det, ep)
  alarm, _ = alarms.run(alarms.Rule("threshold", tau), s, not_ready=length - 1)
  t = np.arange(len(s)) / test.meta["rate_hz"]
  fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
  for c, n in enumerate(test.meta["force_names"][:3]):
    ax[0].plot(t, ep["force"][:, c], lw=0.8, label=n)
  for c, n in enumerate(test.meta["force_names"][3:6]):
    ax[1].plot(t, ep["force"][:, 3 + c], lw=0.8, label=n)
  k = f", K={len(restored.score_settings['timesteps'])}" if "timesteps" in restored.score_settings else ""
  ax[2].plot(t, s, color="k", lw=1, label=f"score ({restored.scorer}{k})")
  ax[2].axhline(tau, color="tab:red", ls="--", label=f"tau ({fit} of {runs} normal runs)")
  ax[2].axhline(offline["threshold"], color="tab:gray", ls=":", label="offline tau (mean + 0.5 std)")
  for a in ax:
    a.fill_between(t, 0, 1, where=ep["label"].astype(bool), color="red", alpha=0.12,
                   transform=a.get_xaxis_transform())
    if alarm.any():
      a.axvline(t[np.flatnonzero(alarm)[0]], color="tab:red", lw=1.5)
    a.legend(fontsize=7, loc="upper left")
  ax[0].set_ylabel("N")
  ax[1].set_ylabel("Nm")
  ax[2].set_ylabel("score")
  ax[2].set_xlabel("time (s)")
  ax[0].set_title(f"{task}: test episode {i} ({test.episode_kind[i]}), anomaly shaded, first alarm = red line")
  fig.tight_layout()
  fig.savefig(args.out, dpi=90)
  m = online.episode_metrics(alarm, ep["label"], test.meta["rate_hz"])
  print(json.dumps(dict(episode=i, kind=str(test.episode_kind[i]), threshold=tau, **m)))


if __name__ == "__main__":
  main()
