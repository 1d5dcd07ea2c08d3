"""The hex socket and nut of the socket-mating task as MuJoCo box geoms (an M10 nut, 17 mm across flats).

Boxes rather than meshes: box-box contacts are fast and give several points per face.
"""

from __future__ import annotations

import numpy as np

NUT_AF2 = 0.0085  # half the nut's width across flats (apothem)
NUT_H = 0.008  # nut height
CLEAR = 0.00025  # radial clearance between socket flats and nut flats (a 17 mm socket measures ~17.5)
WALL = 0.0035  # socket wall thickness (a 17 mm socket is ~24.5 mm across its outer flats)
CHAMFER = 0.0015  # lead-in chamfer (45 degrees) at the socket mouth
DEPTH = 0.006  # hex depth: the roof rests on the nut top when the mouth is DEPTH below it


def _axes(xaxis, yaxis) -> str:
  return " ".join(f"{v:.9g}" for v in (*xaxis, *yaxis))


def _box(name, size, pos, xaxis, yaxis, cls) -> str:
  s = " ".join(f"{v:.9g}" for v in size)
  p = " ".join(f"{v:.9g}" for v in pos)
  return f'<geom name="{name}" class="{cls}" type="box" size="{s}" pos="{p}" xyaxes="{_axes(xaxis, yaxis)}"/>'


def socket_geoms(tcp_z: float) -> str:
  """Six chamfered walls and the roof of the hex socket, mouth centre at (0, 0, tcp_z) of the tool frame.

  Each wall is three boxes in its (radial, vertical) plane: the full-thickness wall above the chamfer,
  a thinner strip below it, and a 45-degree-rotated square whose inner face is the bevel. Boxes rather
  than a mesh because box-box contacts are fast and give several points per face: the rim resting flat
  on the nut top does not rock on a single contact point. The wall ends overlap at the corners (same
  body, so no self-contact) and fill the hexagonal ring exactly.
  """
  a = NUT_AF2 + CLEAR
  c, w = CHAMFER, WALL
  top = DEPTH + 0.002
  out = []
  for k in range(6):
    phi = np.deg2rad(30.0 + 60.0 * k)  # outward normal of wall k; the hex corners are at 0, 60, ... deg
    rad = np.array([np.cos(phi), np.sin(phi), 0.0])
    tan = np.array([-np.sin(phi), np.cos(phi), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    o = np.array([0.0, 0.0, tcp_z])
    out.append(_box(f"wall{k}", (w / 2, (a + w) / np.sqrt(3), (top - c) / 2),
                    o + rad * (a + w / 2) + z * (top + c) / 2, rad, tan, "wall"))
    out.append(_box(f"rim{k}", ((w - c) / 2, (a + w) / np.sqrt(3), c / 2),
                    o + rad * (a + (w + c) / 2) + z * c / 2, rad, tan, "rim"))
    bevel_x = (rad - z) / np.sqrt(2)  # the square's axes at 45 degrees in the (radial, z) plane
    out.append(_box(f"chamfer{k}", (c / np.sqrt(2), (a + c) / np.sqrt(3), c / np.sqrt(2)),
                    o + rad * (a + c) + z * c, bevel_x, tan, "wall"))
  out.append(_box("roof", (0.8 * a, 0.8 * a, 0.001), (0, 0, tcp_z + DEPTH + 0.001), (1, 0, 0), (0, 1, 0),
                  "wall"))
  return "\n      ".join(out)


def nut_geoms() -> str:
  """The hex nut as three overlapping boxes (0, 60, 120 degrees), top face at z = 0 of the bolt frame.

  A box of half-sizes (R/2, a) with R the circumradius and a the apothem has four hex corners as its
  corners; three of them rotated by 60 degrees cover the hexagon exactly.
  """
  r = 2 * NUT_AF2 / np.sqrt(3)
  out = []
  for k in range(3):
    th = np.deg2rad(60.0 * k)
    out.append(_box(f"nut{k}", (r / 2, NUT_AF2, NUT_H / 2), (0, 0, -NUT_H / 2),
                    (np.cos(th), np.sin(th), 0), (-np.sin(th), np.cos(th), 0), "nut"))
  return "\n      ".join(out)
