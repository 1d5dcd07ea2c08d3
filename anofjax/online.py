"""Online detection (paper Algorithm 1): stream samples into a fixed-size buffer, score the newest window,
alarm when the score exceeds the calibrated threshold tau.

The buffer is a pytree of fixed shape [S, L, D] for S streams (robots), so memory is constant over
arbitrarily long streams and the jitted step never recompiles. Host-side checks and policy live in
`StreamingScorer`: sample and timestamp shapes, timestamps that must increase, bad (NaN/inf) samples,
gaps in the timestamps and each stream's health (a sensor that stays bad is an alarm); the jitted core
is pure. Thresholds and alarm rules are fitted in anofjax.alarms (`fit_threshold`, `fit_rule`);
`episode_metrics` and `summarize` give the online outcome of the alarms.
"""

from __future__ import annotations

import flax
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from anofjax import alarms, metrics, values

POLICIES = ("raise", "skip", "hold")


@flax.struct.dataclass
class Buffer:
  force: jnp.ndarray  # [S, L, Df]
  state: jnp.ndarray  # [S, L, Ds]
  cond: jnp.ndarray  # [S, Dc]
  count: jnp.ndarray  # [S] int32, samples seen (saturates at L)


def init_buffer(n_streams: int, length: int, dims: dict) -> Buffer:
  z = lambda *s: jnp.zeros(s, jnp.float32)
  return Buffer(z(n_streams, length, dims["force"]), z(n_streams, length, dims["state"]), z(n_streams, dims["cond"]),
                jnp.zeros((n_streams,), jnp.int32))


def push(buf: Buffer, force, state, cond, active) -> Buffer:
  """Append one sample per stream (force [S, Df], state [S, Ds], cond [S, Dc]) where active [S] is True.

  The window is kept in time order (shift by one, append) rather than as a ring, so scoring needs no
  gather; at L ~ 64 the shift costs less than one network layer.
  """
  def shift(old, new):
    moved = jnp.concatenate([old[:, 1:], new[:, None].astype(old.dtype)], axis=1)
    return jnp.where(active[:, None, None], moved, old)

  length = buf.force.shape[1]
  return Buffer(shift(buf.force, force), shift(buf.state, state),
                jnp.where(active[:, None], cond.astype(buf.cond.dtype), buf.cond),
                jnp.minimum(buf.count + active.astype(jnp.int32), length))


def make_step(score_fn, rule: alarms.Rule, rolling_k: int | None = None):
  """step(params, buf, alarm_state, force, state, cond, active, key, i) -> (buf, alarm_state, out [4, S]),
  the jit of `step_fn`. The buffer is donated: the robot loop holds one copy of it."""
  return jax.jit(step_fn(score_fn, rule, rolling_k), donate_argnums=(1, 2))


def step_fn(score_fn, rule: alarms.Rule, rolling_k: int | None = None):
  """The pure streaming step, unjitted (anofjax.deploy exports it):
  step(params, buf, alarm_state, force, state, cond, active, key, i) -> (buf, alarm_state, out [4, S]);
  out's rows are the score, ready (0/1), the rule's alarm on ready scores (0/1, anofjax.alarms)
  and the rule's statistic, in one float32 array: one transfer to the host per sample.

  score_fn(params, windows, key) -> [S] is any raw-window scorer (e.g. from anofjax.load_scorer). The
  window ending at sample i is scored with fold_in(key, i), inside the jit (a separate fold_in call
  would cost a dispatch per sample).
  rolling_k: score_fn(params, windows, key, j) -> [S] is instead one noise level's term (j = i mod K,
    scoring.make_rolling_term_fn), and the score is the mean of each stream's last K terms: one network
    pass per sample instead of K; a stream is ready once its last K windows were full.
  """
  if rolling_k is not None and (int(rolling_k) != rolling_k or rolling_k < 1):
    raise ValueError(f"rolling_k must be a count of noise levels >= 1, got {rolling_k}")

  def step(params, buf, alarm_state, force, state, cond, active, key, i):
    buf = push(buf, force, state, cond, active)
    windows = {"force": buf.force, "state": buf.state, "cond": buf.cond}
    full = buf.count >= buf.force.shape[1]
    k = jax.random.fold_in(key, i)
    if rolling_k is None:
      scores, ready = score_fn(params, windows, k), full
    else:
      j = i % rolling_k
      term = score_fn(params, windows, k, j)
      terms = jnp.where(full[:, None] & (jnp.arange(rolling_k) == j)[None], term[:, None], alarm_state["terms"])
      n_terms = jnp.where(full, jnp.minimum(alarm_state["n_terms"] + 1, rolling_k), 0)
      alarm_state = dict(alarm_state, terms=terms, n_terms=n_terms)
      scores, ready = jnp.mean(terms, axis=1), n_terms >= rolling_k
    scores = jnp.where(ready, scores, 0.0)
    rule_state, alarm, stat = alarms.step(rule, alarm_state["rule"], scores, ready)
    out = jnp.stack([scores, ready, alarm, stat]).astype(jnp.float32)
    return buf, dict(alarm_state, rule=rule_state), out

  return step


def _flat_params(score_fn, params):
  """(params as one array, score_fn taking that array) where every leaf has one floating dtype, else as
  given. Why: a jitted call flattens and checks each argument leaf on the host, ~1 us per leaf, and a
  U-Net has ~100; one array is ~0.1 ms less per sample."""
  leaves = jax.tree.leaves(params)
  dtypes = {getattr(a, "dtype", None) for a in leaves}
  dtype = dtypes.pop() if len(dtypes) == 1 else None
  if len(leaves) < 2 or dtype is None or not jnp.issubdtype(dtype, jnp.floating):
    return params, score_fn
  flat, unravel = jax.flatten_util.ravel_pytree(params)
  return jax.device_put(flat, jax.devices()[0]), lambda p, *a: score_fn(unravel(p), *a)


def init_alarm_state(rule: alarms.Rule, n_streams: int, rolling_k: int | None = None) -> dict:
  """The per-stream state beside the buffer: the alarm rule's, and rolling-K's last K terms [S, K]."""
  out = {"rule": alarms.init(rule, n_streams)}
  if rolling_k is not None:
    out.update(terms=jnp.zeros((n_streams, rolling_k), jnp.float32), n_terms=jnp.zeros((n_streams,), jnp.int32))
  return out


class StreamingScorer:
  """Feed one sample per stream at the sensor rate; get score, threshold, alarm and health per stream.

  Samples must be force [S, Df], state [S, Ds], cond [S, Dc] (a single stream may drop the stream axis)
  and timestamps [S] (or a scalar for one stream); any other shape, a non-finite timestamp or one that
  does not increase on its stream raises ValueError under every policy, and a refused sample changes
  nothing.

  bad_sample: what a NaN/inf sample does — "raise" (stop: the sensor is broken), "skip" (drop the
    sample: the window does not advance) or "hold" (repeat the stream's last good sample).
  max_bad: under "skip"/"hold", the most bad samples in a row that are bridged; the stream's health is
    "holding" while its run of bad samples is at most this long and "stale" beyond it, and a stale
    stream alarms whether or not its window is ready (a sensor fault is a stop condition). 0: the first
    bad sample alarms.
  max_gap_s: with timestamps, a gap larger than this empties the stream's buffer (no window spans a
    gap) — or raises, if bad_sample is "raise". None: gaps are not checked.
  rule: the alarm rule (anofjax.alarms.Rule: persistence, CUSUM, hysteresis); default: score >
    threshold. Give a threshold or a rule, not both.
  rolling_k: score_fn is a rolling-K term function (see make_step) with this K.
  """

  def __init__(self, score_fn, params, length: int, dims: dict, threshold: float | None = None,
               n_streams: int = 1, bad_sample: str = "raise", max_gap_s: float | None = None, max_bad: int = 10,
               seed: int = 0, rule: alarms.Rule | None = None, rolling_k: int | None = None):
    if bad_sample not in POLICIES:
      raise ValueError(f"bad_sample must be one of {POLICIES}, got {bad_sample!r}")
    if int(n_streams) != n_streams or n_streams < 1:
      raise ValueError(f"n_streams must be >= 1, got {n_streams}")
    if int(max_bad) != max_bad or max_bad < 0:
      raise ValueError(f"max_bad must be >= 0 (bad samples in a row bridged before the stream alarms), "
                       f"got {max_bad}")
    if (threshold is None) == (rule is None):
      raise ValueError("give the streaming scorer a threshold (alarm when score > threshold) or an alarm rule "
                       f"(anofjax.alarms.Rule), not {'both' if rule is not None else 'neither'}")
    if threshold is not None:
      threshold = values.number("threshold", threshold,
                                fix="calibrate it on normal runs (alarms.fit_threshold, python -m "
                                    "anofjax.online_eval)")
    if max_gap_s is not None:
      max_gap_s = values.number("max_gap_s", max_gap_s, lo=0, lo_open=True,
                                fix="the largest gap in s between samples of one window, or None")
    self.rule = rule if rule is not None else alarms.Rule("threshold", threshold)
    self.params, self.length, self.dims, self.threshold = params, length, dims, float(self.rule.level)
    self.n, self.policy, self.max_gap, self.max_bad = int(n_streams), bad_sample, max_gap_s, int(max_bad)
    # Committed to the device from the start: the step's outputs are, and a buffer that changed from
    # uncommitted to committed after the first sample would compile the step a second time.
    self.buf = jax.device_put(init_buffer(self.n, length, dims), jax.devices()[0])
    self._params, score_fn = _flat_params(score_fn, params)
    self._step = make_step(score_fn, self.rule, rolling_k)
    self._rolling_k = rolling_k
    self.alarm_state = jax.device_put(init_alarm_state(self.rule, self.n, rolling_k), jax.devices()[0])
    self._key = jax.random.PRNGKey(seed)
    self._i = 0
    # last good sample per stream, for "hold"
    self._last = tuple(np.zeros((self.n, dims[r]), np.float32) for r in ("force", "state", "cond"))
    self._have = np.zeros(self.n, bool)
    self._t = np.full(self.n, np.nan)
    self._bad_run = np.zeros(self.n, np.int64)

  def reset(self, streams=None) -> None:
    """Start the streams (default all) afresh, e.g. for a new episode: empty buffer, no last timestamp,
    no run of bad samples."""
    idx = self._empty(streams)
    self._bad_run[idx] = 0

  def _empty(self, streams=None) -> np.ndarray:
    idx = np.arange(self.n) if streams is None else np.atleast_1d(streams)
    mask = jnp.asarray(np.isin(np.arange(self.n), idx))
    self.buf = self.buf.replace(count=jnp.where(mask, 0, self.buf.count))
    fresh = init_alarm_state(self.rule, self.n, self._rolling_k)
    self.alarm_state = jax.tree.map(lambda new, old: jnp.where(mask.reshape((-1,) + (1,) * (old.ndim - 1)), new, old),
                                    fresh, self.alarm_state)
    self._t[idx] = np.nan
    return idx

  def _sample(self, name: str, a, width: int | None) -> np.ndarray:
    """a as [S, width] (t, width None: [S]), a copy; only a single stream may drop the stream axis."""
    # A copy: the bad-sample policies overwrite NaN samples, which must not reach the caller's arrays.
    a = np.array(a, np.float64 if width is None else np.float32)
    want = (self.n,) if width is None else (self.n, width)
    if a.shape == want or (self.n == 1 and a.shape == want[1:]):
      return a.reshape(want)
    alt = f" or {want[1:]}" if self.n == 1 else ""
    if width is None:
      raise ValueError(f"t has shape {a.shape}; expected {want} = [streams]{alt} ({self.n} stream(s))")
    raise ValueError(f"{name} sample has shape {a.shape}; expected {want} = [streams, channels]{alt} "
                     f"({self.n} stream(s), the model expects {width} {name} channels)")

  def feed(self, force, state, cond, t=None) -> dict:
    """force [S, Df], state [S, Ds], cond [S, Dc] (S = n_streams; a single stream may drop the axis);
    t: [S] timestamps in s (a scalar for one stream), increasing on each stream, or None.

    Returns score [S], ready [S], alarm [S] (the rule's alarm on a ready window, e.g. score >
    threshold, or the stream is stale), statistic [S] (the rule's D, see anofjax.alarms), health [S]
    ("good", "holding" or "stale"), bad_run [S] (bad samples in a row, 0 after a good one) and the
    threshold (the rule's level).
    """
    f, s, c = (self._sample(r, a, self.dims[r]) for r, a in (("force", force), ("state", state), ("cond", cond)))
    good = np.isfinite(f).all(1) & np.isfinite(s).all(1) & np.isfinite(c).all(1)
    gap = np.zeros(self.n, bool)
    if t is not None:
      t = self._sample("t", t, None)
      if not np.isfinite(t).all():
        w = np.flatnonzero(~np.isfinite(t))
        raise ValueError(f"timestamps are not finite on stream(s) {w.tolist()}: {t[w].tolist()} s")
      back = t <= self._t  # False where the stream has no last timestamp (NaN: new or reset)
      if back.any():
        w = np.flatnonzero(back)
        raise ValueError(f"timestamps do not increase on stream(s) {w.tolist()}: {self._t[w].tolist()} s, "
                         f"then {t[w].tolist()} s")
      if self.max_gap is not None:
        gap = (t - self._t) > self.max_gap
        if gap.any() and self.policy == "raise":
          raise ValueError(f"timestamp gap > {self.max_gap} s on stream(s) {np.flatnonzero(gap).tolist()}")
    if not good.all() and self.policy == "raise":
      raise ValueError(f"stream(s) {np.flatnonzero(~good).tolist()}: NaN/inf in the sample; "
                       "policy bad_sample='raise'")
    # Every check has passed: only now does the state change.
    if gap.any():
      self._empty(np.flatnonzero(gap))
    if t is not None:
      self._t = t
    active = np.ones(self.n, bool)
    if not good.all():
      bad = ~good
      held = bad & self._have if self.policy == "hold" else np.zeros_like(bad)
      for new, last in zip((f, s, c), self._last):
        new[held] = last[held]
        new[bad & ~held] = 0.0
      active = ~(bad & ~held)  # skip (or hold before any good sample): the window does not advance
    if self.policy == "hold":
      for new, last in zip((f, s, c), self._last):
        last[good] = new[good]
      self._have |= good
    self._bad_run = np.where(good, 0, self._bad_run + 1)
    self.buf, self.alarm_state, out = self._step(
        self._params, self.buf, self.alarm_state, f, s, c, active, self._key, np.uint32(self._i & 0xFFFFFFFF))
    self._i += 1
    score, ready, alarm, stat = np.asarray(out)
    ready, alarm = ready > 0, alarm > 0
    stale = self._bad_run > self.max_bad
    health = np.where(stale, "stale", np.where(self._bad_run > 0, "holding", "good"))
    return dict(score=score, ready=ready, alarm=alarm | stale, statistic=stat, threshold=self.threshold,
                health=health, bad_run=self._bad_run.copy())


def episode_metrics(alarm: np.ndarray, label: np.ndarray, rate_hz: float) -> dict:
  """One episode's online outcome from per-step alarms [T] and labels [T].

  Anomalous episode: detected if an alarm rises at or after the onset (alarms before it are false
  alarms); delay = first such alarm - onset, in s; early = the first alarm came before the onset, so
  a robot that stops at its first alarm (Algorithm 1) would have stopped a still-normal run. Normal
  episode: number of alarm onsets (rising edges).
  """
  values.number("rate_hz", rate_hz, lo=0, lo_open=True, fix="the sensor rate in Hz of the scored samples")
  alarm, label = np.asarray(alarm, bool), np.asarray(label, bool)
  rises = np.flatnonzero(alarm & ~np.r_[False, alarm[:-1]])
  if not label.any():
    return dict(anomalous=False, false_alarms=int(len(rises)), duration_s=len(alarm) / rate_hz)
  onset = int(np.flatnonzero(label)[0])
  early = rises[rises < onset]
  late = np.flatnonzero(alarm[onset:])
  return dict(anomalous=True, false_alarms=int(len(early)), detected=bool(len(late)), early=bool(len(early)),
              delay_s=float(late[0] / rate_hz) if len(late) else None, duration_s=len(alarm) / rate_hz)


def summarize(per_episode: list[dict]) -> dict:
  """The online outcome of episodes from their `episode_metrics`: the one summary of online evaluation.

  Anomalous episodes: `detected` (an alarm at or after the onset) of `anomalous`, the median and p90
  delay, and `stopped_before_onset` (the first alarm came earlier: a still-normal run stopped). Normal
  episodes (`normal_runs`, `hours_normal` of them): `false_alarms`, alarm onsets (a monitor that keeps
  watching), per normal run and per hour; `false_stops`, runs with an alarm (a robot that stops at its
  first alarm, Algorithm 1, stops each at most once: the rate alarms.fit_rule targets), their share, per
  hour and its one-sided 95 % Poisson upper bound (a target rate is met only where the bound is under
  it). A figure with nothing to count is None.
  """
  anom = [e for e in per_episode if e["anomalous"]]
  norm = [e for e in per_episode if not e["anomalous"]]
  delays = [e["delay_s"] for e in anom if e["detected"]]
  hours = sum(e["duration_s"] for e in norm) / 3600.0
  fa = sum(e["false_alarms"] for e in norm)
  stops = int(sum(e["false_alarms"] > 0 for e in norm))
  return dict(
      anomalous=len(anom), detected=int(sum(e["detected"] for e in anom)),
      detected_fraction=float(np.mean([e["detected"] for e in anom])) if anom else None,
      median_delay_s=float(np.median(delays)) if delays else None,
      delay_p90_s=float(np.percentile(delays, 90)) if delays else None,
      stopped_before_onset=int(sum(e["early"] for e in anom)),
      stopped_before_onset_fraction=float(np.mean([e["early"] for e in anom])) if anom else None,
      normal_runs=len(norm), hours_normal=hours, false_alarms=int(fa),
      false_alarms_per_normal_run=fa / len(norm) if norm else None,
      false_alarms_per_h=fa / hours if hours else None,
      false_stops=stops, false_stops_fraction=float(np.mean([e["false_alarms"] > 0 for e in norm])) if norm else None,
      false_stops_per_h=stops / hours if hours else None,
      false_stops_per_h_upper95=metrics.rate_upper95(stops, hours))
