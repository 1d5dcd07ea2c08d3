"""Alarm rules on a stream of anomaly scores, and the fits of their levels to normal runs.

A rule turns the score stream of each robot into alarms. Every rule has a statistic D_t that does not
depend on its level, and alarms while D_t > level:

| kind          | D_t                                             | alarm                                   |
|---------------|-------------------------------------------------|-----------------------------------------|
| `threshold`   | the score s_t                                   | s_t > level (Algorithm 1)               |
| `persistence` | the k-th largest of the last n scores           | at least k of the last n above level    |
| `cusum`       | S_t = max(0, S_{t-1} + s_t - ref), S_0 = 0      | S_t > level (one-sided CUSUM)           |
| `hysteresis`  | the score s_t                                   | on above level, off again below `low`   |

CUSUM with ref = the normal mean + a drift allowance is the Page-Hinkley test on a stream whose normal
mean is known from calibration. Hysteresis alarms first where `threshold` does; it only merges the
alarm flicker that follows into one alarm.

A step whose window is not full yet (`ready` False) neither alarms nor changes the state; a
non-finite score on a ready step always alarms (bad data stops the robot), under every rule, and
leaves the statistic as it was. Offline, a NaN before an episode's first score marks a step that is
not ready; +-inf is a score (scoring.NONFINITE_SCORE: a window of bad samples), so a sensor dead from
the first sample alarms from the first full window on. Where the count of not-ready steps is known
(L - 1), `not_ready` says so and every later step is ready, NaN included.

`step` is the one implementation: the streaming scorer calls it on [S] streams inside its jitted
step, `run` scans it over an episode's [T] scores, so offline evaluation alarms exactly as the robot.
Two fits set a level from the scores of normal calibration runs:
`fit_threshold`, the plain threshold rule at the max, mean + k std or a quantile of the scores
(THRESHOLD_FITS; the paper's rules), and `fit_rule`, a rule of any kind at the level for a target
rate of false alarms per hour of normal operation, from the per-run maxima of D (FITS: a run alarms
iff its maximum exceeds the level).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from anofjax import values

KINDS = ("threshold", "persistence", "cusum", "hysteresis")
THRESHOLD_FITS = ("max", "mean_std", "quantile")  # fit_threshold: of the normal scores themselves
FITS = ("gumbel", "loggumbel", "gpd", "exponential", "empirical")  # fit_rule: of the per-run maxima of D
GPD_TAIL = 0.25  # the "gpd" and "exponential" fits' tail: the largest quarter of the runs' maxima


@dataclasses.dataclass(frozen=True)
class Rule:
  """An alarm rule (see the module docstring). level: the alarm level of D (tau; CUSUM's h); k, n:
  persistence's k of n; ref: CUSUM's reference; low: hysteresis' re-arm level (<= level)."""

  kind: str
  level: float
  k: int = 1
  n: int = 1
  ref: float = 0.0
  low: float | None = None

  def __post_init__(self):
    if self.kind not in KINDS:
      raise ValueError(f"alarm rule kind must be one of {KINDS}, got {self.kind!r}")
    fix = "calibrate it on normal runs with finite scores (alarms.fit_rule, alarms.fit_threshold)"
    values.number(f"the {self.kind} rule's level", self.level, fix=fix)
    values.number("CUSUM's ref", self.ref, fix=fix)
    if self.low is not None:
      values.number("hysteresis' low (re-arm level)", self.low, fix=fix)
    for name in ("k", "n"):
      values.number(f"persistence's {name}", getattr(self, name), lo=1, integer=True,
                    fix="k of the last n scores, 1 <= k <= n")
    if not self.k <= self.n:
      raise ValueError(f"persistence needs integers 1 <= k <= n (k of the last n scores), got k={self.k}, "
                       f"n={self.n}")
    if self.kind != "persistence" and (self.k, self.n) != (1, 1):
      raise ValueError(f"k and n belong to the persistence rule, not {self.kind!r}")
    if self.kind == "hysteresis" and (self.low is None or not self.low <= self.level):
      raise ValueError(f"hysteresis needs low <= level (the re-arm level), got low={self.low}, "
                       f"level={self.level}")

  def describe(self) -> str:
    if self.kind == "persistence":
      return f"{self.k} of {self.n} scores > {self.level:.4g}"
    if self.kind == "cusum":
      return f"CUSUM of (score - {self.ref:.4g}) > {self.level:.4g}"
    if self.kind == "hysteresis":
      return f"score > {self.level:.4g}, re-armed below {self.low:.4g}"
    return f"score > {self.level:.4g}"

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def init(rule: Rule, n_streams: int) -> dict:
  """The state of S streams before their first score: {"recent" [S, n], "cusum" [S], "on" [S]}."""
  return dict(recent=jnp.full((n_streams, rule.n), -jnp.inf, jnp.float32),
              cusum=jnp.zeros((n_streams,), jnp.float32), on=jnp.zeros((n_streams,), bool))


def step(rule: Rule, state: dict, score, ready) -> tuple[dict, jnp.ndarray, jnp.ndarray]:
  """One new score per stream: score [S], ready [S] -> (state, alarm [S] bool, D [S]). Pure."""
  score = jnp.asarray(score, jnp.float32)
  ok = jnp.asarray(ready, bool) & jnp.isfinite(score)
  bad = jnp.asarray(ready, bool) & ~jnp.isfinite(score)
  s = jnp.where(ok, score, 0.0)
  recent, cusum = state["recent"], state["cusum"]  # each rule updates only its own (the kind is static)
  if rule.kind == "persistence":
    recent = jnp.where(ok[:, None], jnp.concatenate([recent[:, 1:], s[:, None]], 1), recent)
    stat = -jnp.sort(-recent, axis=1)[:, rule.k - 1]
  elif rule.kind == "cusum":
    cusum = stat = jnp.where(ok, jnp.maximum(0.0, cusum + s - rule.ref), cusum)
  else:
    stat = s
  if rule.kind == "hysteresis":
    on = jnp.where(ok, (s > rule.level) | (state["on"] & (s >= rule.low)), state["on"])
    alarm = ok & on
  else:
    on = state["on"]
    alarm = ok & (stat > rule.level)
  stat = jnp.where(ok, stat, jnp.where(bad, jnp.inf, -jnp.inf))
  return dict(recent=recent, cusum=cusum, on=on), alarm | bad, stat


def ready_steps(scores, not_ready: int | None = None) -> np.ndarray:
  """[T] (or [T, S]) bool: which steps of scores [T] (or [T, S]) are scores of a full window.

  not_ready: the count of leading steps before the first full window (L - 1); None: every step from the
  first one that is not NaN (leading NaN are steps before the first full window; +-inf is a score)."""
  scores = np.asarray(scores)
  if not_ready is not None:
    n = values.number("not_ready", not_ready, lo=0, integer=True, fix="the steps before the first full window, L - 1")
    return np.broadcast_to((np.arange(len(scores)) >= n).reshape((-1,) + (1,) * (scores.ndim - 1)), scores.shape)
  return np.cumsum(~np.isnan(scores), axis=0) > 0


def run(rule: Rule, scores, ready=None, not_ready: int | None = None) -> tuple[np.ndarray, np.ndarray]:
  """(alarm [T] bool, D [T]) of one episode's scores [T] (or [T, S] for S episodes of equal length);
  ready: [T] (or [T, S]) bool, default `ready_steps(scores, not_ready)`."""
  scores = np.asarray(scores, np.float32)
  one = scores.ndim == 1
  scores = scores[:, None] if one else scores
  if ready is None:
    ready = ready_steps(scores, not_ready)
  elif not_ready is not None:
    raise ValueError("give run either ready or not_ready, not both")
  ready = np.asarray(ready, bool).reshape(scores.shape)
  alarm, stat = _scan(rule, jnp.asarray(scores), jnp.asarray(ready))
  alarm, stat = np.asarray(alarm), np.asarray(stat)
  return (alarm[:, 0], stat[:, 0]) if one else (alarm, stat)


def _scan(rule: Rule, scores, ready):
  return _scanner(rule.kind, rule.k, rule.n)(scores, ready, jnp.float32(rule.level), jnp.float32(rule.ref),
                                              jnp.float32(rule.level if rule.low is None else rule.low))


_SCANNERS: dict = {}


def _scanner(kind: str, k: int, n: int):
  """A jitted scan of `step` for one (kind, k, n); level, ref and low are traced, so sweeping a level
  compiles once."""
  key = (kind, k, n)
  if key not in _SCANNERS:
    def scan(scores, ready, level, ref, low):
      rule = _Traced(kind, level, k, n, ref, low)

      def body(state, x):
        state, alarm, stat = step(rule, state, *x)
        return state, (alarm, stat)

      _, (alarm, stat) = jax.lax.scan(body, init(rule, scores.shape[1]), (scores, ready))
      return alarm, stat
    _SCANNERS[key] = jax.jit(scan)
  return _SCANNERS[key]


@dataclasses.dataclass(frozen=True)
class _Traced:
  """A Rule whose level, ref and low are traced arrays (no validation: the Rule was validated)."""

  kind: str
  level: jnp.ndarray
  k: int
  n: int
  ref: jnp.ndarray
  low: jnp.ndarray


def run_many(rule: Rule, runs: list, bucket: int = 256,
             not_ready: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
  """[(alarm [T_i], D [T_i])] of runs of any lengths, in one scan: padded with not-ready steps to a
  common length (a multiple of `bucket`, so that runs of other lengths rarely compile again).
  not_ready: see `ready_steps`."""
  if not runs:
    return []
  runs = [np.asarray(r, np.float32) for r in runs]
  t = -(-max(len(r) for r in runs) // bucket) * bucket
  scores = np.full((t, len(runs)), np.nan, np.float32)
  ready = np.zeros((t, len(runs)), bool)
  for j, r in enumerate(runs):
    scores[:len(r), j] = r
    ready[:len(r), j] = ready_steps(r, not_ready)
  alarm, stat = run(rule, scores, ready)
  return [(alarm[:len(r), j], stat[:len(r), j]) for j, r in enumerate(runs)]


def run_maxima(rule: Rule, runs: list, not_ready: int | None = None) -> np.ndarray:
  """[R] maximum of D over each normal run's scores [T_i] (runs that never got ready: -inf)."""
  return np.array([np.max(d, initial=-np.inf) for _, d in run_many(rule, runs, not_ready=not_ready)])


def per_run_probability(target_per_h: float, durations_s) -> float:
  """The chance that one run of the mean duration alarms, for `target_per_h` false alarms per hour."""
  values.number("target false alarms per hour (target_per_h)", target_per_h, lo=0, lo_open=True,
                fix="e.g. 1.0 for one false stop per hour of normal operation")
  p = target_per_h * float(np.mean(durations_s)) / 3600.0
  if not p < 1:
    raise ValueError(f"{target_per_h} false alarms per hour is at least one per run of "
                     f"{np.mean(durations_s):.1f} s: no level is needed")
  return p


def level_for(maxima, p: float, fit: str = "gumbel") -> float:
  """The level that a run's maximum of D exceeds with probability p.

  "gumbel": a Gumbel fit of the maxima (the limit law of maxima of light-tailed scores);
  "loggumbel": a Gumbel fit of the logarithm of the positive maxima (p scaled by their share), a
  Frechet-like heavy tail, which extrapolates to a higher level on heavy-tailed maxima;
  "gpd": peaks over a threshold, a generalised Pareto fit of the excesses of the largest GPD_TAIL of
  the maxima over the smallest of them; its shape is fitted, so the tail may be light, exponential
  (as Gumbel's) or heavy;
  "exponential": peaks over the same threshold with an exponential tail (the GPD of shape 0), the
  tail of a one-sided CUSUM's maximum (P(max S > h) ~ C exp(-theta h), Siegmund): one fitted
  parameter, the mean excess, where the GPD fits two;
  "empirical": their (1 - p) quantile, which cannot go beyond the largest maximum (with R runs,
  rates below about 1 / R per run are out of its reach).
  """
  values.number("the per-run alarm probability p", p, lo=0, hi=1, lo_open=True, hi_open=True)
  m = np.asarray(maxima, np.float64)
  m = m[np.isfinite(m)]
  if len(m) < 3:
    raise ValueError(f"{len(m)} normal runs with scores: calibrating a rate needs at least 3 (better 20+)")
  if fit == "empirical":
    return float(np.quantile(m, 1.0 - p))
  if fit not in FITS:
    raise ValueError(f"fit must be one of {FITS}, got {fit!r}")
  if fit in ("gpd", "exponential"):
    return _gpd_level(m, p, exponential=fit == "exponential")
  log = fit == "loggumbel"
  if log:  # runs whose maximum is <= 0 (a CUSUM that never left 0) never alarm at a level > 0
    frac = float((m > 0).mean())
    if frac <= p:
      return 0.0
    m, p = m[m > 0], p / frac
    if len(m) < 3:
      raise ValueError(f"{len(m)} normal runs with a positive maximum: the loggumbel fit needs at least 3")
  x = np.log(m) if log else m
  if np.ptp(x) == 0:
    return float(m[0])
  loc, scale = stats.gumbel_r.fit(x)
  q = float(stats.gumbel_r.ppf(1.0 - p, loc, scale))
  return float(np.exp(q)) if log else q


def _gpd_level(m: np.ndarray, p: float, exponential: bool = False) -> float:
  if p >= GPD_TAIL:  # inside the body of the maxima: no tail model needed
    return float(np.quantile(m, 1.0 - p))
  u = float(np.quantile(m, 1.0 - GPD_TAIL))
  excess = m[m > u] - u
  if len(excess) < 3 or np.ptp(excess) == 0:
    raise ValueError(f"{len(excess)} distinct maxima above the {1 - GPD_TAIL:.0%} quantile: the "
                     f"{'exponential' if exponential else 'gpd'} fit needs more normal runs (about "
                     f"{int(np.ceil(12 / GPD_TAIL))}+) or another fit")
  if exponential:  # the GPD of shape 0: its (1 - q) quantile is u - mean excess * log q
    return u + float(excess.mean()) * float(np.log(GPD_TAIL / p))
  shape, _, scale = stats.genpareto.fit(excess, floc=0.0)
  return u + float(stats.genpareto.ppf(1.0 - p / GPD_TAIL, shape, 0.0, scale))


def check_settings(kinds, target_per_h: float, k: int = 1, n: int = 1, ref_quantile: float = 0.95,
                   low_quantile: float = 0.9, prefix: str = "", kinds_name: str = "kind") -> None:
  """ValueError naming the setting (`prefix` + its name: "--" for a flag), its value and the fix for rule
  kinds, a target rate, persistence's k of n or a quantile that `fit_rule` cannot use."""
  bad = [kd for kd in kinds if kd not in KINDS]
  if bad:
    raise ValueError(f"{kinds_name}: unknown alarm rule(s) {bad}; use some of {KINDS}")
  values.number(f"{prefix}target_per_h", target_per_h, lo=0, lo_open=True,
                fix=f"false alarms per hour of normal operation to calibrate for, e.g. {prefix}target_per_h=1")
  for name, v in (("k", k), ("n", n)):
    values.number(f"{prefix}{name}", v, lo=1, integer=True, fix="persistence alarms when k of the last n scores exceed "
                  "its level")
  if k > n:
    raise ValueError(f"{prefix}k = {k}, {prefix}n = {n}: persistence alarms when k of the last n scores exceed its "
                     f"level, so it needs integers 1 <= k <= n; pass {prefix}k at most {prefix}n")
  for name, q, what, example in (("ref_quantile", ref_quantile, "CUSUM's reference is", 0.95),
                                 ("low_quantile", low_quantile, "hysteresis re-arms below", 0.9)):
    values.number(f"{prefix}{name}", q, lo=0, hi=1, lo_open=True, hi_open=True,
                  fix=f"{what} this quantile of the normal scores, e.g. {prefix}{name}={example}")


def fit_rule(kind: str, runs: list, rate_hz: float, target_per_h: float, fit: str = "gumbel", k: int = 1,
             n: int = 1, ref_quantile: float = 0.95, low_quantile: float = 0.9,
             not_ready: int | None = None) -> Rule:
  """The Rule of `kind` whose level a normal run of the mean duration exceeds with the chance of
  `target_per_h` false alarms per hour (`level_for` on the runs' maxima of D).

  runs: the scores [T_i] of normal calibration runs (NaN before the first full window; any other
    non-finite score is a ValueError: bad calibration data, see `fit_threshold`).
  ref_quantile: CUSUM's ref, a quantile of the normal scores (scores above it accumulate);
  low_quantile: hysteresis' re-arm level, a quantile of the normal scores (at most the level).
  not_ready: see `ready_steps`.
  Every argument is checked before any score is read: a ValueError names the one out of range.
  """
  check_settings((kind,), target_per_h, k, n, ref_quantile, low_quantile)
  if fit not in FITS:
    raise ValueError(f"fit must be one of {FITS}, got {fit!r}")
  values.number("rate_hz", rate_hz, lo=0, lo_open=True, fix="the sensor rate in Hz of the scored samples")
  runs = [np.asarray(r, np.float64) for r in runs]
  for i, r in enumerate(runs):
    if (~np.isfinite(r) & ready_steps(r, not_ready)).any():
      raise ValueError(f"normal calibration run {i} has non-finite scores after its first full window: "
                       "bad samples in a calibration run; a threshold calibrated on them means nothing")
  runs = [np.where(ready_steps(r, not_ready), r, np.nan) for r in runs]
  finite = np.concatenate([r[np.isfinite(r)] for r in runs]) if runs else np.zeros(0)
  if finite.size == 0:
    raise ValueError("no calibration scores")
  p = per_run_probability(target_per_h, [len(r) / rate_hz for r in runs])
  base = dict(k=k, n=n) if kind == "persistence" else {}
  ref = float(np.quantile(finite, ref_quantile)) if kind == "cusum" else 0.0
  probe = Rule(kind if kind != "hysteresis" else "threshold", 0.0, ref=ref, **base)  # D is independent of the level
  level = level_for(run_maxima(probe, runs), p, fit)
  if kind == "hysteresis":
    return Rule("hysteresis", level, low=min(level, float(np.quantile(finite, low_quantile))))
  return Rule(kind, level, ref=ref, **base)


def fit_threshold(scores_per_run, fit: str = "max", k_std: float = 0.5, false_alarm_rate: float = 0.01,
                  not_ready: int = 0) -> Rule:
  """The threshold rule whose level is fitted to the scores of normal calibration runs (a list of [T_i]
  arrays, or one array).

  fit: "max", the paper's online rule, the largest score over the runs; "mean_std", mean + k_std * std
    (the paper's offline F1_c rule); "quantile", the (1 - false_alarm_rate) quantile, i.e. that target
    rate of false alarms per scored window on normal data.
  not_ready: leading entries of each run that are not scores (the first L-1 steps of an episode, before
    its first full window) and are dropped. Any other NaN/inf score is a ValueError: it comes from bad
    data, and a NaN threshold would never alarm.
  """
  not_ready = values.number("not_ready", not_ready, lo=0, integer=True,
                            fix="the steps before the first full window, L - 1")
  if fit not in THRESHOLD_FITS:
    raise ValueError(f"unknown threshold fit {fit!r}; use 'max', 'mean_std' or 'quantile'")
  if fit == "mean_std":
    values.number("k_std", k_std, lo=0,
                  fix="tau = mean + k_std * std of the normal scores; below the mean it alarms on normal data")
  if fit == "quantile":
    values.number("false_alarm_rate", false_alarm_rate, lo=0, hi=1, lo_open=True, hi_open=True,
                  fix="the share of normal windows above tau, e.g. 0.01")
  many = isinstance(scores_per_run, (list, tuple))
  runs = [np.ravel(r)[not_ready:] for r in (scores_per_run if many else [scores_per_run])]
  s = np.concatenate(runs) if runs else np.zeros(0)
  if s.size == 0:
    raise ValueError("no calibration scores")
  n_bad = int((~np.isfinite(s)).sum())
  if n_bad:
    where = []
    for i, r in enumerate(runs):
      pos = np.flatnonzero(~np.isfinite(r)) + not_ready
      if len(pos):
        shown = pos[:8].tolist() + (["..."] if len(pos) > 8 else [])
        where.append((f"run {i} at " if many else "at ") + f"position(s) [{', '.join(map(str, shown))}]")
    raise ValueError(f"{n_bad} of {s.size} calibration scores are not finite: {'; '.join(where)}. Likely "
                     "NaN/inf samples in those calibration runs (a bad sensor or recording) or in the "
                     "checkpoint, or scores of windows that were not full yet (drop them: not_ready=L-1); "
                     "a NaN threshold would never alarm")
  if fit == "max":
    level = s.max()
  elif fit == "mean_std":
    level = s.mean() + k_std * s.std()
  else:
    level = np.quantile(s, 1.0 - false_alarm_rate)
  return Rule("threshold", float(level))
