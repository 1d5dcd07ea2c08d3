"""Scaling of each role to about [-1, 1], fitted on training windows only.

"minmax" maps each channel's training range linearly onto [-1, 1]. "quantile" (inputs only: the state)
maps it through its training distribution, a piecewise-linear CDF on QUANTILE_KNOTS knots, extended
linearly beyond the range: a pose that spends seconds within millimetres of the object and moves
through decimetres in between keeps its millimetres, which the linear map squeezes into 1 % of the
range. Each knot mixes in 1 / MAX_GAIN of the evenly spaced one, so no segment is more than MAX_GAIN
times steeper than the linear map (a channel parked at one value would otherwise amplify its jitter
without bound).

A channel (near-)constant in training (a fixed bolt height, a dead torque axis) carries nothing to learn,
and min-max over its zero range would map test jitter of 1e-3 to +-2000. It is fitted with a warning
naming the role and channel, and scaled by its level instead: lo = c, hi = c + 2 max(|c|, 1), so it maps
to (x - c) / max(|c|, 1) - 1: c itself to -1, as before, and a deviation stays the size it is relative to
the level.

The constants are a plain pytree ({"lo": [D], "hi": [D]} per role, plus "knots": [K, D] in [0, 1] for a
quantile map) that travels inside the scorer's params, so raw sensor units go in and nothing outside
the params is needed to score.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

# A channel whose training range is below MIN_RANGE times max(|level|, 1) is constant (float noise at most).
# apply's floor on the range keeps scalers fitted before constant channels were widened finite.
MIN_RANGE = 1e-6
KINDS = ("minmax", "quantile")
QUANTILE_KNOTS = 33
MAX_GAIN = 20.0


class ConstantChannelWarning(UserWarning):
  """A channel does not vary in the training data; it is scaled by its level, not its (zero) range."""


def fit(x: np.ndarray, kind: str = "minmax", role: str = "", names=None) -> dict:
  """Per-channel constants of x [..., D]: {"lo": [D], "hi": [D]} (float32), and "knots" [K, D] for
  kind="quantile". A constant channel gets hi = lo + 2 max(|lo|, 1) and evenly spaced knots, with a
  ConstantChannelWarning naming `role` and the channel (index, and names [D] where given)."""
  if kind not in KINDS:
    raise ValueError(f"unknown scaling {kind!r}; use one of {KINDS}")
  d = x.shape[-1]
  flat = np.asarray(x, np.float64).reshape(-1, d) if d else np.zeros((0, 0))
  if flat.shape[0] == 0:
    return {"lo": np.zeros(x.shape[-1], np.float32), "hi": np.ones(x.shape[-1], np.float32)}
  lo, hi = flat.min(0), flat.max(0)
  level = np.maximum(np.abs(lo), 1.0)
  flat_channel = hi - lo <= MIN_RANGE * level
  if flat_channel.any():
    _warn_constant(role, names, np.flatnonzero(flat_channel), lo, hi - lo)
  # knots of the unwidened channels: a constant one is all zeros there, which gives the evenly spaced knots
  u = (flat - lo) / np.maximum(hi - lo, MIN_RANGE)
  hi = np.where(flat_channel, lo + 2.0 * level, hi)  # lo stays: the constant itself still maps to -1
  out = {"lo": lo.astype(np.float32), "hi": hi.astype(np.float32)}
  if kind == "quantile":
    out["knots"] = quantile_knots(np.where(flat_channel, 0.0, u)).astype(np.float32)
  return out


def _warn_constant(role: str, names, idx: np.ndarray, level: np.ndarray, rng: np.ndarray) -> None:
  what = lambda j: f"{j} ({names[j]!r})" if names is not None and j < len(names) else f"{j}"
  listed = ", ".join(f"{what(j)} at {level[j]:.6g} (range {rng[j]:.3g})" for j in idx[:8])
  more = f" and {len(idx) - 8} more" if len(idx) > 8 else ""
  warnings.warn(f"{role or 'input'} channel(s) {listed}{more} constant in the training data: nothing to learn "
                "there, and min-max over a zero range would turn test jitter of 1e-3 into +-2000; scaled by "
                "max(|level|, 1) instead. If it should vary, record training data where it does; if it never "
                f"does, it can be left out (config.data.columns{'.' + role if role else ''} for CSV recordings)",
                ConstantChannelWarning, stacklevel=3)


def quantile_knots(u: np.ndarray, k: int = QUANTILE_KNOTS, max_gain: float = MAX_GAIN) -> np.ndarray:
  """[k, D] increasing knots from 0 to 1 of u [N, D] (the channels min-max mapped onto [0, 1]): each
  the (1 - 1 / max_gain) : 1 / max_gain mix of u's quantile and the evenly spaced knot, so no gap is
  narrower than 1 / max_gain of the linear map's. A channel narrower than MIN_RANGE gets the evenly
  spaced knots: the min-max map."""
  a, even = 1.0 / max_gain, np.linspace(0.0, 1.0, k)[:, None]
  q = np.quantile(u, even[:, 0], axis=0)
  q = np.where(q[-1] > 0, q / np.where(q[-1] > 0, q[-1], 1.0), even)  # a channel narrower than MIN_RANGE
  return (1.0 - a) * q + a * even


def fit_windows(force: np.ndarray, state: np.ndarray, cond: np.ndarray, state_kind: str = "minmax",
                names: dict | None = None) -> dict:
  """Constants per role; the force is always min-max (it is what the diffusion noises). names: optional
  {role: [D] channel names} (an episode meta's force_names, state_names, cond_names) for the warnings."""
  names = names or {}
  return {"force": fit(force, role="force", names=names.get("force")),
          "state": fit(state, state_kind, role="state", names=names.get("state")),
          "cond": fit(cond, role="cond", names=names.get("cond"))}


def channel_names(meta: dict) -> dict:
  """{role: [D] names} from an episode meta's force_names, state_names, cond_names (those it has), for
  fit_windows' warnings."""
  return {role: meta[f"{role}_names"] for role in ("force", "state", "cond") if f"{role}_names" in meta}


def apply(s: dict, x):
  """Map x [..., D] from the fitted range to [-1, 1] (values outside the range go beyond it)."""
  rng = jnp.maximum(s["hi"] - s["lo"], MIN_RANGE)
  if "knots" in s:
    return jax.vmap(_cdf, in_axes=(-1, 1), out_axes=-1)((x - s["lo"]) / rng, s["knots"])
  return 2.0 * (x - s["lo"]) / rng - 1.0


def _cdf(x, knots):
  """One channel x [...] (min-max mapped onto [0, 1]) through knots [K]: -1 .. 1 inside, the end
  segments' slopes outside. A sum of clipped ramps, one per segment, rather than a search: elementwise,
  so it fuses into the streaming step."""
  width = knots[1:] - knots[:-1]
  slope = (2.0 / (knots.shape[0] - 1)) / width
  d = x[..., None] - knots[:-1]
  inside = jnp.sum(slope * jnp.clip(d, 0.0, width), axis=-1)
  return (-1.0 + inside + slope[0] * jnp.minimum(x - knots[0], 0.0)
          + slope[-1] * jnp.maximum(x - knots[-1], 0.0))


def apply_windows(s: dict, windows: dict) -> dict:
  """Scale each role of {force, state, cond} with its own constants."""
  return {role: apply(s[role], windows[role]) for role in ("force", "state", "cond")}


def to_json(s: dict) -> dict:
  """Plain lists, for the checkpoint's JSON item (orbax cannot store zero-size arrays, e.g. Dc = 0)."""
  return {role: {k: np.asarray(a, np.float64).tolist() for k, a in d.items()} for role, d in s.items()}


def from_json(j: dict) -> dict:
  return {role: {k: np.asarray(v, np.float32) for k, v in d.items()} for role, d in j.items()}
