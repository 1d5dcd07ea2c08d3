"""The scorer without JAX: an exported scorer (anofjax/export.py) compiled by IREE into one module that a
robot process runs with IREE's runtime alone (anofjax/robot_scorer.py: the standard library, numpy and
iree.runtime).

    python -m anofjax.deploy --workdir runs/socket --out socket.iree [--streams=8] [--cpu=host]
        [--config.eval.timesteps='(1,10,20)']      # the flags of python -m anofjax.export, and --cpu
    deploy.compile_scorer("socket.anofjax", "socket.iree")    # an existing export, verified first
    python -m anofjax.deploy --workdir runs/socket --out socket-stream.iree --stream [--streams=S]
        [--rolling_k=10] [--alarm_rule=cusum]    # the streaming step (compile_stream), see below

The file is a zip of format "anofjax-iree-v1" (robot_scorer.FORMAT): `scorer.vmfb` and `meta.json` = the
export's meta (threshold, rule, scaling, timesteps, ...; its stablehlo_sha256 kept as provenance) plus
the `module` and `function` names, `inputs` and `outputs` (names, shapes, dtypes), `iree_target`,
`iree_version`, `vmfb_sha256` and `sha256`, the checksum over the rest as export.meta_checksum takes it.

`--stream` (`compile_stream`) compiles the whole streaming step of anofjax.online instead (push one
sample per stream into the buffer, score the newest windows, step the alarm rule) for S streams, with the
params and the workdir's rule baked in, on flat arguments: the state leaves (`stream_state`), then force
[S, Df], state [S, Ds], cond [S, Dc], active [S] bool, key uint32[2], i uint32 -> the new state leaves and
out [4, S] (score, ready, alarm, statistic). Its zip is of format "anofjax-iree-stream-v1" ("kind":
"stream"), with the same members and checksums; meta.json adds `state` (each leaf's name, shape, dtype
and initial fill), `streams`, `length`, `dims`, `rule`, `threshold` (the rule's level) and `rolling_k`.
robot_scorer.load_stream runs it.

The U-Net's convolutions are exported as matmuls (conv="matmul": unet.convolutions_as_matmuls, the same
function to float rounding), which IREE's CPU backend runs 3.5-4x faster than its own convolutions
here; conv="xla" keeps lax.conv_general_dilated (meta "conv" says which).

A module compiled for cpu="host" runs on CPUs with this machine's instruction set extensions; for a
robot computer of another CPU give its LLVM CPU name (e.g. cpu="x86-64-v3", or "generic"). Before the
file is written, a module that can run here is checked to score as the export does on random windows.

Needs the deploy extra (pip install -e ".[deploy]": iree-base-compiler, iree-base-runtime); importing
this module does not.
"""

from __future__ import annotations

import json
import math
import os
import tempfile

import jax
import numpy as np
from absl import flags

from anofjax import cli, config_validation, export, iree_build

FORMAT = "anofjax-iree-v1"
STREAM_FORMAT = "anofjax-iree-stream-v1"
# The streaming step's inputs after its state leaves, and the rows of its out [4, S] (online.step_fn).
STREAM_INPUTS = ("force", "state", "cond", "active", "key", "i")
OUT_ROWS = ("score", "ready", "alarm", "statistic")
INPUTS = ("force", "state", "cond", "key")


def signature(exp) -> dict:
  """{"inputs": [{name, shape, dtype}] of force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2];
  "outputs": [scores [B]]} of a jax.export.Exported scorer."""
  if len(exp.in_avals) != len(INPUTS) or len(exp.out_avals) != 1:
    raise ValueError(f"not an exported scorer: takes {len(exp.in_avals)} inputs and returns {len(exp.out_avals)} "
                     f"outputs, a scorer takes {INPUTS} and returns scores")
  spec = lambda name, a: dict(name=name, shape=[int(d) for d in a.shape], dtype=str(a.dtype))
  return {"inputs": [spec(n, a) for n, a in zip(INPUTS, exp.in_avals)],
          "outputs": [spec("scores", exp.out_avals[0])]}


def _check(exp, vmfb: bytes, function: str, sig: dict, where: str) -> float:
  """Max |IREE - JAX| of the compiled module's scores on random windows [B, ...] and one key; a
  ValueError when they differ by more than iree_build.CHECK_RTOL / iree_build.CHECK_ATOL."""
  rng = np.random.default_rng(0)
  args = [rng.standard_normal(i["shape"]).astype(np.float32) for i in sig["inputs"][:3]]
  args.append(np.array([0, 42], np.uint32))
  rs = iree_build.runtime()
  got = np.asarray(rs.module_function(vmfb, function, rs.ireert.Config("local-task"))(*args).to_host())
  want = np.asarray(exp.call(*args))
  if not np.allclose(got, want, rtol=iree_build.CHECK_RTOL, atol=iree_build.CHECK_ATOL):
    raise ValueError(f"{where}: the IREE module scores {got[:4]} where the export scores {want[:4]} on the same "
                     "windows and key; not written (report the IREE version and target)")
  return float(np.max(np.abs(got - want)))


def compile_scorer(exported_path: str, out_path: str, backend: str = "llvm-cpu", cpu: str = "host",
                   extra_args: tuple[str, ...] = (), conv: str | None = None) -> dict:
  """Compile the verified export at exported_path (export.read's checks) for `backend` and write the
  anofjax-iree-v1 zip to out_path; returns its meta.

  backend: "llvm-cpu" (cpu: the LLVM CPU name, "host" = this machine's) or "cuda". A module that runs
  here (llvm-cpu for cpu "host" or "generic") is checked against the export first (`_check`). conv: how
  the export's convolutions were traced (iree_build.traced), recorded in the meta when known."""
  iree_build.compiler()
  iree_build.compile_args(backend, cpu)
  exp, meta = export.read(exported_path)
  if "threshold" not in meta:
    raise ValueError(f"{exported_path}: has no threshold, so nothing could alarm; export a workdir calibrated with "
                     "python -m anofjax.online_eval")
  vmfb, compiled = iree_build.compile_mlir(exp.mlir_module(), backend, cpu, extra_args, exported_path, out_path)
  sig = signature(exp)
  info = {k: v for k, v in meta.items() if k not in ("format", "sha256")}
  info.update(sig, **compiled, format=FORMAT, source_format=meta["format"])
  if conv is not None:
    info["conv"] = conv
  if iree_build.checkable(backend, cpu):
    info["iree_check_max_abs_diff"] = _check(exp, vmfb, compiled["function"], sig, f"{out_path} from {exported_path}")
  return iree_build.write(out_path, info, vmfb)


def export_workdir(workdir: str, out_path: str, streams: int = 1, backend: str = "llvm-cpu", cpu: str = "host",
                   conv: str = "matmul", **score_settings) -> dict:
  """export.export_workdir (its checks: calibrated threshold for these score settings, a JAX method),
  traced with `conv`'s convolutions into a temporary file, compiled by compile_scorer to out_path;
  returns its meta."""
  iree_build.compiler()  # before the export's minutes: a missing extra says so at once
  iree_build.compile_args(backend, cpu)
  with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, "scorer.anofjax")
    with iree_build.traced(conv):
      export.export_workdir(workdir, path, streams, **score_settings)
    return compile_scorer(path, out_path, backend, cpu, conv=conv)


def stream_rule(workdir: str, det, rule=None):
  """The alarm rule the JAX StreamingScorer of this workdir alarms with: rule None = the threshold rule at
  online.json's tau (det.threshold: calibrated for det's scorer and score settings); an alarms.Rule as
  given; a kind (e.g. "cusum") = that rule of online.json's "alarm_rules" (online_eval --alarm_rules)."""
  from anofjax import alarms

  if isinstance(rule, alarms.Rule):
    return rule
  if rule is None:
    if det.threshold is None:
      raise ValueError(f"{workdir}: online.json's threshold was calibrated with other score settings than "
                       f"{det.score_settings} (or not at all); calibrate with these settings first (python -m "
                       "anofjax.online_eval) or compile with the calibrated ones")
    return alarms.Rule("threshold", det.threshold)
  fitted = (det.calibration or {}).get("alarm_rules", {})
  if rule not in fitted:
    raise ValueError(f"{workdir}: online.json holds no {rule!r} alarm rule (it has {sorted(fitted)}); fit it with "
                     f"python -m anofjax.online_eval --alarm_rules={rule}, or pass an anofjax.alarms.Rule")
  return alarms.Rule(**fitted[rule]["params"])


def _leaf_name(path) -> str:
  """"buffer.force", "alarm.rule.cusum", ... of a key path of the (buffer, alarm state) pair."""
  parts = []
  for k in path:
    name = getattr(k, "name", getattr(k, "key", getattr(k, "idx", None)))
    parts.append({0: "buffer", 1: "alarm"}[name] if not parts else str(name))
  return ".".join(parts)


def stream_state(rule, streams: int, length: int, dims: dict, rolling_k: int | None = None) -> tuple[list, object]:
  """([{name, shape, dtype, fill}] of the streaming step's state leaves, in jax.tree order: the buffer's
  force [S, L, Df], state [S, L, Ds], cond [S, Dc], count [S] int32, then the alarm state's (init_alarm_state,
  keys sorted: with rolling-K n_terms [S] int32 first; the rule's cusum [S], on [S] bool, recent [S, n]; with
  rolling-K terms [S, K] last), each initialised to its constant `fill` (0, false, or "-inf" for recent);
  the treedef of (buffer, alarm state))."""
  from anofjax import online

  init = (online.init_buffer(streams, length, dims), online.init_alarm_state(rule, streams, rolling_k))
  leaves, treedef = jax.tree_util.tree_flatten_with_path(init)
  out = []
  for path, a in leaves:
    a = np.asarray(a)
    fill = a.flat[0].item() if a.size else a.dtype.type(0).item()  # a Python bool, int or float
    if not (a == fill).all():  # a state that does not start constant would need its values in the file
      raise ValueError(f"state leaf {_leaf_name(path)} does not start at one value; deploy.stream_state stores "
                       "a fill value per leaf: store its values instead")
    out.append(dict(name=_leaf_name(path), shape=list(a.shape), dtype=str(a.dtype),
                    fill=str(fill) if isinstance(fill, float) and math.isinf(fill) else fill))  # JSON has no inf
  return out, treedef


def export_stream(score_fn, params, rule, streams: int, length: int, dims: dict, rolling_k: int | None = None):
  """(jax.export.Exported, state leaves of `stream_state`): online.step_fn for S streams with params and
  rule closed over, on flat arguments (IREE takes no pytrees):
    (*state leaves, force [S, Df], state [S, Ds], cond [S, Dc], active [S] bool, key uint32[2], i uint32)
    -> (*new state leaves, out [4, S] float32: score, ready, alarm, statistic).
  keep_unused: a task without cond channels has zero-size inputs that jit would otherwise drop."""
  from anofjax import online

  export._check_streams(streams)
  leaves, treedef = stream_state(rule, streams, length, dims, rolling_k)
  step = online.step_fn(score_fn, rule, rolling_k)
  n = len(leaves)

  def flat(*args):
    buf, alarm_state = jax.tree.unflatten(treedef, args[:n])
    buf, alarm_state, out = step(params, buf, alarm_state, *args[n:])
    return (*jax.tree.leaves((buf, alarm_state)), out)

  spec = lambda shape, dtype: jax.ShapeDtypeStruct(tuple(shape), dtype)
  avals = [spec(leaf["shape"], leaf["dtype"]) for leaf in leaves]
  avals += [spec((streams, dims[r]), np.float32) for r in ("force", "state", "cond")]
  avals += [spec((streams,), bool), spec((2,), np.uint32), spec((), np.uint32)]
  return jax.export.export(jax.jit(flat, keep_unused=True))(*avals), leaves


def stream_signature(exp, leaves: list) -> dict:
  """{"inputs", "outputs"}: [{name, shape, dtype}] of an `export_stream` module, in call order."""
  names = [leaf["name"] for leaf in leaves]
  spec = lambda name, a: dict(name=name, shape=[int(d) for d in a.shape], dtype=str(a.dtype))
  return {"inputs": [spec(n, a) for n, a in zip(names + list(STREAM_INPUTS), exp.in_avals)],
          "outputs": [spec(n, a) for n, a in zip(names + ["out"], exp.out_avals)]}


def _check_stream(exp, vmfb: bytes, function: str, leaves: list, length: int, rolling_k: int | None,
                  where: str) -> float:
  """Max |IREE - JAX| of out over L + K steps of random samples, each side fed its own state back (so
  that the windows fill and ready scores are compared); a ValueError when they differ by more than
  iree_build.CHECK_RTOL / iree_build.CHECK_ATOL."""
  rng = np.random.default_rng(0)
  rs = iree_build.runtime()
  fn = rs.module_function(vmfb, function, rs.ireert.Config("local-task"))
  n = len(leaves)
  mine = theirs = [rs.initial_value(leaf) for leaf in leaves]
  samples = exp.in_avals[n:n + 3]
  diff = 0.0
  for i in range(length + (rolling_k or 1)):
    x = [rng.standard_normal(a.shape).astype(np.float32) for a in samples]
    x += [np.ones(samples[0].shape[0], bool), np.array([0, 42], np.uint32), np.uint32(i)]
    got = [np.asarray(o.to_host()) for o in fn(*mine, *x)]
    want = [np.asarray(o) for o in exp.call(*theirs, *x)]
    mine, theirs = got[:n], want[:n]
    if not np.allclose(got[-1], want[-1], rtol=iree_build.CHECK_RTOL, atol=iree_build.CHECK_ATOL):
      raise ValueError(f"{where}: at step {i} the IREE module gives out = {got[-1].tolist()} where the export gives "
                       f"{want[-1].tolist()} on the same samples, state and key; not written (report the IREE version "
                       "and backend)")
    with np.errstate(invalid="ignore"):  # -inf - -inf: a statistic before the first ready score
      diff = max(diff, float(np.max(np.abs(np.where(got[-1] == want[-1], 0.0, got[-1] - want[-1])))))
  if not got[-1][1].all():
    raise AssertionError(f"{where}: the check's last step is not ready: L + K steps should fill every window")
  return diff


def compile_stream(workdir: str, out_path: str, streams: int = 1, rolling_k: int | None = None, rule=None,
                   backend: str = "llvm-cpu", cpu: str = "host", extra_args: tuple[str, ...] = (),
                   conv: str = "matmul", **score_settings) -> dict:
  """Compile the workdir's streaming step (online.step_fn: push, score the newest window, the alarm rule)
  for S streams with its params and rule baked in, and write the anofjax-iree-stream-v1 zip (robot_scorer
  .load_stream runs it) to out_path; returns its meta.

  rolling_k: None = the full score of every new window; K = rolling-K (one noise level per sample, the
    score the mean of the last K terms); K must be the score's number of levels (len(timesteps)).
  rule: see `stream_rule` (default: the threshold rule at online.json's tau). With rolling-K the tau of
    online.json was calibrated on the full score; a rule fitted on rolling scores is passed as a Rule.
  score_settings: for `detector.load` (e.g. timesteps=(1, 10, 20)); default the method's."""
  from anofjax import detector, online_eval
  from anofjax.data import scaling

  iree_build.compiler()  # before the export: a missing extra says so at once
  iree_build.compile_args(backend, cpu)
  export._check_streams(streams)
  fitted = detector.fitted_file(workdir)
  if fitted is not None:  # as export.export_workdir: a host callback cannot be exported
    raise export._host_callback_error(workdir, detector.read_fitted(fitted)["method"])
  calib = online_eval.load_threshold(workdir)
  d = detector.load(workdir, **score_settings)
  alarm_rule = stream_rule(workdir, d, rule)
  fn = d.fn
  if rolling_k is not None:
    if d.rolling_fn is None:
      raise ValueError(f"{workdir}: method {d.name!r} has no rolling-K score (its score is not a mean over noise "
                       "levels); compile without --rolling_k")
    if rolling_k != d.rolling_k:
      raise ValueError(f"{workdir}: rolling_k = {rolling_k}, but the score settings {d.score_settings} have "
                       f"K = {d.rolling_k} noise levels; give --rolling_k={d.rolling_k} (or other "
                       "--config.eval.timesteps)")
    fn = d.rolling_fn
  meta = dict(threshold_fit=calib.get("rule"), calibration_runs=calib.get("calibration_runs"), scorer=d.scorer,
              timesteps=list(d.score_settings.get("timesteps", [])), score=d.score_settings,
              method=d.recipe["method"], step=d.step, scaler=scaling.to_json(d.params["scaler"]))
  return compile_step(fn, d.params, alarm_rule, streams, d.length, d.dims, out_path, rolling_k, backend, cpu,
                      extra_args, meta, where=workdir, conv=conv)


def compile_step(score_fn, params, rule, streams: int, length: int, dims: dict, out_path: str,
                 rolling_k: int | None = None, backend: str = "llvm-cpu", cpu: str = "host",
                 extra_args: tuple[str, ...] = (), meta: dict | None = None, where: str = "compile_step",
                 conv: str = "matmul") -> dict:
  """`export_stream` of any raw-window scorer (a rolling-K term function with rolling_k), traced with
  `conv`'s convolutions, compiled by
  IREE and written as the anofjax-iree-stream-v1 zip to out_path with `meta` (what the robot side needs
  beside the module: scaling, score settings, ...) added; returns its meta. compile_stream calls it
  with a workdir's scorer; bench/deploy.py with a random network."""
  with iree_build.traced(conv):
    exp, leaves = export_stream(score_fn, params, rule, streams, length, dims, rolling_k)
  vmfb, compiled = iree_build.compile_mlir(exp.mlir_module(), backend, cpu, extra_args, where, out_path)
  info = dict(meta or {}, **stream_signature(exp, leaves), **compiled, format=STREAM_FORMAT, kind="stream",
              streams=streams, length=length, dims=dict(dims), state=leaves, out_rows=list(OUT_ROWS),
              rolling_k=rolling_k, rule=rule.to_dict(), threshold=float(rule.level), conv=conv)
  if iree_build.checkable(backend, cpu):
    info["iree_check_max_abs_diff"] = _check_stream(exp, vmfb, compiled["function"], leaves, length, rolling_k,
                                                    f"{out_path} from {where}")
  return iree_build.write(out_path, info, vmfb)


def _define(fv: flags.FlagValues) -> None:
  export.define_flags(fv)
  flags.DEFINE_string("cpu", "host", "LLVM CPU of the robot computer (host: this machine's; e.g. x86-64-v3, generic)",
                      flag_values=fv)
  flags.DEFINE_bool("stream", False, "compile the streaming step (buffer, score, alarm rule: robot_scorer.load_stream) "
                    "instead of the batched scorer", flag_values=fv)
  flags.DEFINE_integer("rolling_k", None, "with --stream: rolling-K, one noise level per sample (K = the score's "
                       "number of timesteps)", lower_bound=1, flag_values=fv)
  flags.DEFINE_enum("conv", "matmul", iree_build.CONVS, "the U-Net's convolutions in the module: as matmuls (IREE "
                    "runs them faster) or XLA's", flag_values=fv)
  flags.DEFINE_string("alarm_rule", None, "with --stream: the alarm rule of online.json's alarm_rules of this kind "
                      "(e.g. cusum) instead of its threshold", flag_values=fv)


def main(argv=None) -> None:
  fv = cli.parse(_define, argv, "python -m anofjax.deploy", __doc__)
  settings = config_validation.score_settings(fv)
  if fv.stream:
    meta = compile_stream(fv.workdir, fv.out, fv.streams, fv.rolling_k, fv.alarm_rule, cpu=fv.cpu, conv=fv.conv,
                          **settings)
  elif fv.rolling_k is not None or fv.alarm_rule is not None:
    raise ValueError("--rolling_k and --alarm_rule are settings of the streaming step: add --stream")
  else:
    meta = export_workdir(fv.workdir, fv.out, fv.streams, cpu=fv.cpu, conv=fv.conv, **settings)
  print(json.dumps({k: v for k, v in meta.items() if k != "scaler"}))


if __name__ == "__main__":
  main()
