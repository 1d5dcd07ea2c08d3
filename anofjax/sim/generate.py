"""Generate a dataset of simulated episodes, in parallel processes, reproducibly.

Each episode draws from its own seed sequence (seed, episode index, attempt), so the file does not
depend on how many worker processes ran it, and a diverged episode is re-drawn with the next attempt
instead of being recorded. The workers run on the reference numeric platform (sim/numerics.py), so on
x86-64 it does not depend on the CPU either.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import subprocess
import sys
import sysconfig

import numpy as np
import tqdm

from anofjax import sim
from anofjax.data import episodes as episodes_lib
from anofjax.sim import numerics, runner, version2, version3
from anofjax.sim import tasks as tasks_lib
from anofjax.sim.tasks import base

# Cached datasets are keyed by version (anofjax/sim/__init__.py): a change to a version's data needs a new one.
VERSIONS, LATEST, DEFAULT = sim.VERSIONS, sim.LATEST, sim.DEFAULT
MAX_ATTEMPTS = 20
# Mix of anomaly kinds among anomalous episodes, per version.
ANOMALY_MIX = {1: {"push": 0.5, "push_state": 0.2, "obstruction": 0.3}, 2: version2.MIX, 3: version3.MIX}


def check_version(version: int) -> int:
  if version not in VERSIONS:
    raise ValueError(f"data.sim_version={version!r}: the simulation has versions {VERSIONS} (the latest: {LATEST})")
  return int(version)


def episode_kinds(n_normal: int, n_anomalous: int, seed: int, version: int = DEFAULT) -> list[str]:
  """Kinds of the episodes in file order: normal ones first, then a shuffled anomaly mix."""
  mix = ANOMALY_MIX[check_version(version)]
  rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA70]))
  kinds = list(rng.choice(list(mix), size=n_anomalous, p=list(mix.values())))
  return ["normal"] * n_normal + [str(k) for k in kinds]


def simulate_one(task_name: str, kind: str, seed: int, index: int, version: int = DEFAULT,
                 noise: float = 1.0) -> dict:
  """Simulate episode `index` of kind `kind`; re-draw (new attempt) on divergence.

  noise: versions 2 and 3: a factor on the sensor noise's std; the physics and every draw stay the same.
  Version 3 records the anomaly's physical magnitude (version3.magnitude) and re-draws an episode whose
  magnitude is below its kind's floor (Task.floor_v3).
  """
  task = tasks_lib.get(task_name)
  last = None
  for attempt in range(MAX_ATTEMPTS):
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, attempt]))
    params = task.sample(rng)
    if version >= 2:
      params, anomaly = (version3 if version >= 3 else version2).sample(task, params, rng, kind)
      params["sensor"]["noise"] = noise
    else:
      anomaly = base.sample_anomaly(task, params, rng, kind)
    try:
      rec = runner.run_episode(task, params, anomaly, rng, version)
    except runner.Diverged as e:
      last = e
      continue
    if kind != "normal" and rec.label.sum() == 0:
      # The anomaly never took hold (e.g. an obstacle the tool missed): re-draw, don't mislabel.
      last = RuntimeError(f"{kind} episode {index} produced no labelled step")
      continue
    if kind == "normal" and rec.info.get("stopped"):
      # A protective stop in a normal run is a false stop, not normal data: its limits are drawn too low.
      last = RuntimeError(f"normal episode {index} tripped the protective stop")
      continue
    a = rec.anomaly
    magnitude = a.magnitude
    if version >= 3 and kind != "normal":
      magnitude = version3.magnitude(task, params, a, rec.info)
      floor, unit, what = task.floor_v3[kind]
      if magnitude < floor:
        last = RuntimeError(f"{kind} episode {index}: {what} {magnitude:.3g} {unit} is below the floor {floor:g}")
        continue
    return dict(force=rec.force, state=rec.state, cond=rec.cond, label=rec.label, kind=kind,
                onset=a.onset, duration=a.duration, magnitude=magnitude,
                info=dict(rec.info, index=index, attempt=attempt))
  raise RuntimeError(f"{task_name} episode {index} ({kind}) failed {MAX_ATTEMPTS} times: {last}")


def _job(args):
  return simulate_one(*args)


def _ignore_interrupt() -> None:
  # Ctrl-C reaches the whole process group: the parent stops the pool, the workers print nothing.
  signal.signal(signal.SIGINT, signal.SIG_IGN)


def simulate_here(jobs: list[tuple], workers: int):
  """Yields simulate_one(*job) for each job, in order, from this process and its forked children."""
  if workers <= 1:
    yield from map(_job, jobs)
    return
  # fork keeps startup cheap (episodes share no state), but is unsafe once JAX's threads exist.
  ctx = mp.get_context("spawn" if "jax" in sys.modules else "fork")
  with ctx.Pool(max(1, min(workers, len(jobs))), initializer=_ignore_interrupt) as pool:
    yield from pool.imap(_job, jobs, chunksize=1)


def simulate_pinned(jobs: list[tuple], workers: int):
  """Like simulate_here, from a process started on the reference platform (anofjax/sim/worker.py)."""
  env = dict(os.environ, **numerics.reference_env())
  root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  site = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
  if root not in site:  # a checkout, run in place or installed editable: the worker imports this copy
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
  cmd = [sys.executable, "-m", "anofjax.sim.worker"]
  with subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env) as proc:
    try:
      pickle.dump((jobs, workers), proc.stdin)
      proc.stdin.close()
      for _ in jobs:
        ok, value = pickle.load(proc.stdout)
        if not ok:
          raise value
        yield value
    except (BrokenPipeError, EOFError):
      raise RuntimeError(f"the simulation worker ({' '.join(cmd)}) exited with {proc.wait()}: "
                         "its error is printed above") from None


def generate(task_name: str, n_normal: int, n_anomalous: int, seed: int, workers: int | None = None,
             progress: bool = True, version: int = DEFAULT, noise: float = 1.0) -> episodes_lib.Episodes:
  """Simulate `n_normal` normal and `n_anomalous` anomalous episodes of a task.

  Args:
    workers: processes to run episodes in (default: all cores). The result does not depend on it, nor
      on the CPU: unless this process started on the reference platform (sim/numerics.py), they run
      in a process started on it, even where workers=1.
    version: of the simulation (VERSIONS).
    noise: versions 2 and 3: a factor on the sensor noise (simulate_one).
  """
  if noise != 1.0 and version < 2:
    raise ValueError(f"data.sim_noise={noise}: only simulation versions 2 and 3 scale their sensor noise")
  if not noise > 0:
    raise ValueError(f"data.sim_noise={noise}: must be > 0")
  task = tasks_lib.get(task_name)
  kinds = episode_kinds(n_normal, n_anomalous, seed, version)
  jobs = [(task_name, k, seed, i, version, noise) for i, k in enumerate(kinds)]
  workers = workers or os.cpu_count() or 1
  bar = tqdm.tqdm(total=len(jobs), desc=f"simulating {task_name}", unit="ep", disable=not progress)
  simulate = simulate_here if numerics.active() else simulate_pinned
  recs = []
  for r in simulate(jobs, workers):
    recs.append(r)
    bar.update()
  bar.close()
  meta = dict(
      task=task_name, rate_hz=runner.RATE_HZ, generator="anofjax.sim", generator_version=version,
      seed=seed, force_names=list(runner.FORCE_NAMES),
      state_names=list(version3.state_names(task) if version >= 3 else task.state_names),
      cond_names=list(task.cond_names), platform=numerics.name(),
      kinds={k: kinds.count(k) for k in dict.fromkeys(kinds)},
      episodes=[r["info"] for r in recs])
  if version >= 3:
    meta.update(kind_shares=dict(task.test_shares_v3), noise=noise, magnitude_floor=version3.floors(task))
  elif version >= 2:
    meta.update(kind_shares=dict(task.test_shares), noise=noise)
  return episodes_lib.concatenate(recs, meta)
