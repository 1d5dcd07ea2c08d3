"""The workdir as a place to write: checked writable before any work, locked against a second trainer,
and a full disk or read-only file system met while writing into it named with the file and the fix.

    workdir.check_writable("runs/socket")        # before minutes of scoring, not after them
    with workdir.lock("runs/socket"):            # a second trainer is refused, naming this process
      with workdir.writing("runs/socket/eval.json"):
        ...

The lock is `fcntl.flock` on WORKDIR/.lock, which holds the owner's pid, host, command and start time
for the message a second process gets. The kernel drops a flock when its process dies, SIGKILL
included, so a dead process's lock file blocks nothing; a clean exit removes it. Standard library only.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time

LOCK_FILE = ".lock"
# errno -> (what happened, the fix): a write that cannot succeed however often it is retried
_WRITE_ERRORS = {
    errno.ENOSPC: ("disk full", "free space or use another --workdir"),
    errno.EDQUOT: ("disk quota exceeded", "free space or use another --workdir"),
    errno.EROFS: ("read-only file system", "use a writable --workdir"),
    errno.EACCES: ("permission denied", "use a writable --workdir"),
}


class WorkdirError(OSError):
  """The workdir cannot be written (read-only, full) or is in use by another process; the message says
  which workdir or file, and what to do."""


def check_writable(workdir: str, fix: str = "copy it somewhere writable and pass that --workdir") -> None:
  """WorkdirError naming `workdir` and `fix` unless a file can be created, written and removed in it. A
  missing workdir passes: whoever reads it says it does not exist, and a trainer creates it."""
  if not os.path.isdir(workdir):
    return
  try:
    _probe(os.path.join(workdir, f".write-probe-{os.getpid()}"))
  except OSError as e:
    reason = _WRITE_ERRORS.get(e.errno, (e.strerror or type(e).__name__, ""))[0]
    raise WorkdirError(f"{workdir} is not writable ({reason}: cannot create a file in it), and results are written "
                       f"there; {fix}") from e


def _probe(path: str) -> None:
  fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
  try:
    os.write(fd, b"0")
  finally:
    os.close(fd)
    with contextlib.suppress(FileNotFoundError):
      os.unlink(path)


def write_error(e: BaseException) -> OSError | None:
  """The OSError of a full disk, quota, read-only file system or denied write behind `e` (itself or a
  cause: orbax and TensorStore wrap them), else None."""
  seen = set()
  while e is not None and id(e) not in seen:
    seen.add(id(e))
    if isinstance(e, OSError) and not isinstance(e, WorkdirError) and e.errno in _WRITE_ERRORS:
      return e
    if not isinstance(e, OSError):  # TensorStore reports a full disk in the text of a ValueError
      for code in _WRITE_ERRORS:
        if os.strerror(code) in str(e):
          return OSError(code, os.strerror(code))
    e = e.__cause__ or e.__context__
  return None


@contextlib.contextmanager
def writing(path: str):
  """Turn a full disk, quota or read-only file system met in the block into a WorkdirError that names
  the file (the error's own, else `path`) and the fix; other errors pass unchanged."""
  try:
    yield
  except WorkdirError:
    raise
  except Exception as e:  # noqa: BLE001  (write_error decides; everything else is re-raised as it was)
    os_error = write_error(e)
    if os_error is None:
      raise
    reason, fix = _WRITE_ERRORS[os_error.errno]
    raise WorkdirError(f"{reason} writing {os_error.filename or path}: {fix}") from e


_held: dict = {}  # (real path, thread) -> [fd, depth]: a flock is per open file, so re-entry must reuse it
_held_guard = threading.Lock()


@contextlib.contextmanager
def lock(workdir: str, enabled: bool = True):
  """Hold WORKDIR/.lock for the block; another process or thread holding it is a WorkdirError naming its
  pid, command, host and start time. A missing workdir is created, and removed again if still empty.
  Re-entrant in one thread (experiment.fit takes it, then train.train). enabled=False: a no-op
  (multi-host: process 0 locks)."""
  if not enabled:
    yield
    return
  key = (os.path.realpath(workdir), threading.get_ident())
  with _held_guard:
    entry = _held.get(key)
    if entry is not None:
      entry[1] += 1
  created = entry is None and not os.path.exists(workdir)
  if entry is None:
    entry = [_acquire(workdir), 1]
    with _held_guard:
      _held[key] = entry
  try:
    yield
  finally:
    with _held_guard:
      entry[1] -= 1
      last = entry[1] == 0
      if last:
        del _held[key]
    if last:
      with contextlib.suppress(FileNotFoundError):
        os.unlink(os.path.join(workdir, LOCK_FILE))  # before the unlock: the next owner locks a fresh file
      os.close(entry[0])
      if created:  # a run that failed before writing anything leaves no empty workdir behind
        with contextlib.suppress(OSError):
          os.rmdir(workdir)


def _acquire(workdir: str) -> int:
  path = os.path.join(workdir, LOCK_FILE)
  with writing(path):
    os.makedirs(workdir, exist_ok=True)
    while True:
      fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
      try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
      except BlockingIOError:
        holder = _read(fd)
        os.close(fd)
        raise WorkdirError(f"{workdir} is in use by {_describe(holder)}; wait for it or use another "
                           "--workdir") from None
      # The owner before us may have removed the file between our open and our lock: lock the one there now.
      try:
        if os.path.samestat(os.fstat(fd), os.stat(path)):
          break
      except FileNotFoundError:
        pass
      os.close(fd)
    owner = dict(pid=os.getpid(), host=socket.gethostname(),
                 command=os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python",
                 started=time.strftime("%Y-%m-%d %H:%M:%S"))
    os.ftruncate(fd, 0)
    os.write(fd, json.dumps(owner).encode())
    os.fsync(fd)
  return fd


def _read(fd: int) -> dict:
  try:
    os.lseek(fd, 0, os.SEEK_SET)
    return json.loads(os.read(fd, 4096).decode() or "{}")
  except (OSError, ValueError):  # the owner has locked but not yet written: no details to give
    return {}


def _describe(holder: dict) -> str:
  if "pid" not in holder:
    return "another process"
  host = holder.get("host")
  where = f" on {host}" if host and host != socket.gethostname() else ""
  return f"process {holder['pid']}{where} ({holder.get('command', '?')}, started {holder.get('started', '?')})"
