r"""ROS 2 bags -> one CSV episode of the project's layout (anofjax/data/csv_source.py). Optional extra:
pip install -e ".[ros]" (the `rosbags` package; no ROS installation needed).

python -m anofjax.data.rosbag_import --bag BAG_DIR --wrench_topic /ft_sensor/wrench \
    --pose_topic /tool_pose [--label_spans=3.2:4.0,7.5:8.1] --out ROOT/test/run07.csv

The wrench topic (geometry_msgs/msg/WrenchStamped) sets the time base: one row per wrench message, at
its header stamp. The pose topic (geometry_msgs/msg/PoseStamped, e.g. the gripper relative to the
object) is held from its latest message at or before each wrench stamp; wrench samples before the
first pose are dropped. Columns: time (s from the first row), fx fy fz tx ty tz, px py pz, qx qy qz qw,
label (1 inside any --label_spans interval, seconds from the first row; a span that labels no row, e.g.
one given in bag time or past the end, is refused). Use them with configs/csv.py:
--config.data.columns.state="('px','py','pz')" --config.data.columns.quaternions="(('qx','qy','qz','qw'),)".
"""

from __future__ import annotations

import os

import numpy as np
from absl import flags

from anofjax import cli

COLUMNS = ("time", "fx", "fy", "fz", "tx", "ty", "tz", "px", "py", "pz", "qx", "qy", "qz", "qw", "label")


def _stamp(msg) -> float:
  return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _messages(reader, typestore, topic: str, msgtype: str, bag: str):
  conns = [c for c in reader.connections if c.topic == topic]
  if not conns:
    raise ValueError(f"{bag}: no topic {topic!r}; the bag has {sorted({c.topic for c in reader.connections})}")
  if conns[0].msgtype != msgtype:
    raise ValueError(f"{bag}: topic {topic!r} carries {conns[0].msgtype}, expected {msgtype}")
  return [typestore.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


def read_bag(bag: str, wrench_topic: str, pose_topic: str) -> np.ndarray:
  """[T, 14] rows: time, wrench (6), position (3), quaternion (4, x y z w), sorted by wrench stamp."""
  from rosbags.rosbag2 import Reader
  from rosbags.typesys import Stores, get_typestore

  typestore = get_typestore(Stores.ROS2_HUMBLE)
  with Reader(bag) as reader:
    wrenches = _messages(reader, typestore, wrench_topic, "geometry_msgs/msg/WrenchStamped", bag)
    poses = _messages(reader, typestore, pose_topic, "geometry_msgs/msg/PoseStamped", bag)
  if not wrenches or not poses:
    raise ValueError(f"{bag}: {len(wrenches)} wrench and {len(poses)} pose messages; both topics need data")
  w = np.array([[_stamp(m), m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                 m.wrench.torque.y, m.wrench.torque.z] for m in wrenches])
  p = np.array([[_stamp(m), m.pose.position.x, m.pose.position.y, m.pose.position.z, m.pose.orientation.x,
                 m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w] for m in poses])
  w, p = w[np.argsort(w[:, 0], kind="stable")], p[np.argsort(p[:, 0], kind="stable")]
  held = np.searchsorted(p[:, 0], w[:, 0], side="right") - 1  # latest pose at or before each wrench
  keep = held >= 0
  if not keep.any():
    raise ValueError(f"{bag}: every wrench message precedes the first pose on {pose_topic!r}")
  return np.column_stack([w[keep], p[held[keep], 1:]])


def parse_spans(text: str) -> list[tuple[float, float]]:
  spans = []
  for part in filter(None, (text or "").split(",")):
    a, _, b = part.partition(":")
    try:
      lo, hi = float(a), float(b)
    except ValueError:
      raise ValueError(f"--label_spans: {part!r} is not START:END in seconds") from None
    if hi <= lo:
      raise ValueError(f"--label_spans: {part!r} ends before it starts")
    spans.append((lo, hi))
  return spans


def labels(rows: np.ndarray, spans) -> np.ndarray:
  """[T] 0/1: 1 at the rows [T, 14] whose time from the first row lies in a span [lo, hi) s, or ValueError
  naming a span that labels no row, the recording's time range and the fix."""
  t = rows[:, 0] - rows[0, 0]
  label = np.zeros(len(t))
  for lo, hi in spans:
    inside = (t >= lo) & (t < hi)
    if not inside.any():
      stamped = rows[0, 0] <= lo <= rows[-1, 0]
      hint = (f"; {lo:g} lies within the bag's own stamps ({rows[0, 0]:.3f} .. {rows[-1, 0]:.3f}): subtract the "
              f"first row's stamp {rows[0, 0]:.3f}") if stamped else ""
      raise ValueError(f"--label_spans: {lo:g}:{hi:g} labels no row: the recording runs 0 .. {t[-1]:.3f} s "
                       f"({len(t)} rows, seconds from the first row){hint}; give each span as START:END in seconds "
                       "from the first row, inside the recording and at least one sample step long")
    label[inside] = 1
  return label


def to_csv(rows: np.ndarray, spans, path: str) -> int:
  """Write rows [T, 14] and their labels to `path`; the number of labelled rows."""
  t = rows[:, 0] - rows[0, 0]
  label = labels(rows, spans)  # before anything is written: a refused span leaves no file
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  out = np.column_stack([t, rows[:, 1:], label])
  np.savetxt(path, out, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g")
  return int(label.sum())


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("bag", None, "ROS 2 bag directory", required=True, flag_values=fv)
  flags.DEFINE_string("wrench_topic", None, "geometry_msgs/msg/WrenchStamped topic, e.g. /ft_sensor/wrench",
                      required=True, flag_values=fv)
  flags.DEFINE_string("pose_topic", None, "geometry_msgs/msg/PoseStamped topic, e.g. /tool_pose", required=True,
                      flag_values=fv)
  flags.DEFINE_string("label_spans", "", "anomalous intervals, s from the first row: 3.2:4.0,7.5:8.1",
                      flag_values=fv)
  flags.DEFINE_string("out", None, "CSV file, e.g. ROOT/test/run07.csv", required=True, flag_values=fv)


def main(argv=None) -> None:
  args = cli.parse(_define, argv, "python -m anofjax.data.rosbag_import", __doc__)
  rows = read_bag(args.bag, args.wrench_topic, args.pose_topic)
  spans = parse_spans(args.label_spans)
  labelled = to_csv(rows, spans, args.out)
  print(f"{args.out}: {len(rows)} rows, {rows[-1, 0] - rows[0, 0]:.2f} s, {labelled} labelled anomalous "
        f"({len(spans)} span{'' if len(spans) == 1 else 's'})")


if __name__ == "__main__":
  main()
