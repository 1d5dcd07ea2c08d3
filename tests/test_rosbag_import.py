"""ROS 2 bag import: a bag written here with rosbags becomes a CSV episode that the CSV loader reads,
pose held at each wrench stamp, labels from the spans; wrong topics are clear errors."""

import numpy as np
import pytest

pytest.importorskip("rosbags")

from anofjax import configs  # noqa: E402
from anofjax.data import csv_source, rosbag_import  # noqa: E402


def _write_bag(path, n=60, rate=100.0, pose_rate=25.0):
  from rosbags.rosbag2 import Writer
  from rosbags.typesys import Stores, get_typestore

  ts = get_typestore(Stores.ROS2_HUMBLE)
  T = ts.types
  Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
  Vector3, Wrench = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Wrench"]
  Point, Quat, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Pose"]
  WS, PS = T["geometry_msgs/msg/WrenchStamped"], T["geometry_msgs/msg/PoseStamped"]
  t0 = 1000.0

  def header(t):
    sec = int(t)
    return Header(stamp=Time(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="tool")

  with Writer(path, version=8) as w:
    cw = w.add_connection("/ft", WS.__msgtype__, typestore=ts)
    cp = w.add_connection("/pose", PS.__msgtype__, typestore=ts)
    for i in range(int(n * pose_rate / rate)):
      t = t0 + 0.005 + i / pose_rate  # the first pose comes after the first wrench sample
      msg = PS(header=header(t), pose=Pose(position=Point(x=float(i), y=0.0, z=0.5),
                                           orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
      w.write(cp, int(t * 1e9), ts.serialize_cdr(msg, PS.__msgtype__))
    for i in range(n):
      t = t0 + i / rate
      msg = WS(header=header(t), wrench=Wrench(force=Vector3(x=float(i), y=1.0, z=2.0),
                                               torque=Vector3(x=0.0, y=0.0, z=0.1)))
      w.write(cw, int(t * 1e9), ts.serialize_cdr(msg, WS.__msgtype__))


def test_bag_to_csv_episode_round_trip(tmp_path):
  bag = str(tmp_path / "run")
  _write_bag(bag)
  out = str(tmp_path / "rec" / "test" / "run.csv")
  rosbag_import.main(["--bag", bag, "--wrench_topic", "/ft", "--pose_topic", "/pose", "--label_spans", "0.1:0.2",
                      "--out", out])
  data = np.loadtxt(out, delimiter=",", skiprows=1)
  assert data.shape == (59, 15)  # the wrench sample before the first pose is dropped
  np.testing.assert_allclose(data[:, 0], np.arange(59) / 100.0, atol=1e-6)  # time from the first row
  np.testing.assert_allclose(data[:, 1], np.arange(1, 60))  # fx of wrench i
  # pose i arrives at 0.005 + i / 25 s: wrench at 0.01 + k / 100 s holds pose floor((k + 0.5) / 4)
  np.testing.assert_allclose(data[:, 7], np.floor((np.arange(59) + 0.5) / 4))
  np.testing.assert_allclose(data[:, 13], 1.0)  # qw
  assert data[:, 14].sum() == 10 and data[10, 14] == 1 and data[9, 14] == 0
  cols = configs.get_config(task="csv").data.columns
  cols.state, cols.quaternions = ("px", "py", "pz"), (("qx", "qy", "qz", "qw"),)
  ep = csv_source.read_episode(out, cols, "test", length=16)
  assert ep["force"].shape == (59, 6) and ep["state"].shape == (59, 9) and ep["label"].sum() == 10


def test_wrong_topics_and_spans_are_clear_errors(tmp_path):
  bag = str(tmp_path / "run")
  _write_bag(bag)
  with pytest.raises(ValueError, match="no topic '/wrench'.*'/ft'"):
    rosbag_import.read_bag(bag, "/wrench", "/pose")
  with pytest.raises(ValueError, match="carries geometry_msgs/msg/PoseStamped, expected .*WrenchStamped"):
    rosbag_import.read_bag(bag, "/pose", "/pose")
  with pytest.raises(ValueError, match="ends before it starts"):
    rosbag_import.parse_spans("2:1")
