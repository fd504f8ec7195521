"""Procedural indoor scenes: an axis-aligned room with composite furniture made of axis-aligned boxes.

World frame as SSCNet/NYUv2 (SSCNet ``matlab_code/perpareNYUdata.m``): metres, Z up, floor at ``z = 0``; the
room interior is ``[0, Lx] x [0, Ly] x [0, H]``; walls, floor and ceiling are slabs of thickness :data:`SHELL_THICKNESS`
outside it; everything beyond the slabs is "outside the room" (label 255).

Every box carries a *raw* NYU 36-class id (the ids of SSCNet's ``.bin`` labels); the 12-class label is obtained through
:func:`occbench.labels.nyu36_to_11_table`, exactly as MonoScene maps the SSCNet ``.bin`` labels.
Composites are built in a local frame (``u`` along the supporting wall, ``v`` away from it, ``z`` up)
and placed with a rotation by a multiple of 90 degrees, so the boxes stay axis-aligned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: thickness of the wall, floor and ceiling slabs (two 0.08 m voxels)
SHELL_THICKNESS: float = 0.16
#: how far a window box protrudes into the room, so that the ray cast hits it in front of the wall
WINDOW_PROTRUSION: float = 0.03

# raw NYU 36-class ids used for each kind of part (mapped to the 12 SSC ids by nyu36_to_11_table)
RAW_CEILING, RAW_FLOOR, RAW_WALL, RAW_WINDOW = 1, 2, 3, 4
RAW_CHAIR, RAW_BED, RAW_SOFA, RAW_TABLE, RAW_DESK = 6, 7, 8, 9, 10
RAW_CABINET, RAW_DRESSER, RAW_SHELVES, RAW_COUNTER = 11, 12, 13, 27
RAW_TV, RAW_MONITOR = 16, 33
RAW_PILLOW, RAW_BOOKS, RAW_LAMP, RAW_BOX, RAW_BAG, RAW_OBJECT = 18, 5, 35, 29, 21, 36


@dataclass
class Box:
    """An axis-aligned box ``[lo, hi]`` (world metres) with a raw NYU id and a base RGB colour in [0, 1]."""

    lo: np.ndarray
    hi: np.ndarray
    raw_id: int
    colour: np.ndarray


@dataclass
class Camera:
    """A pinhole camera: ``cam_pose`` (4, 4) camera->world (OpenCV axes: x right, y down, z forward)."""

    cam_pose: np.ndarray
    cam_k: np.ndarray  # (3, 3)
    voxel_origin: np.ndarray  # (3,) corner of the 4.8 x 4.8 x 2.88 m label volume


@dataclass
class Scene:
    """One room: interior size, boxes (windows and furniture parts) and lighting."""

    size: tuple[float, float, float]  # (Lx, Ly, H)
    boxes: list[Box]
    light_dir: np.ndarray  # (3,) unit vector towards the light
    room_kind: str
    wall_colour: np.ndarray = field(default_factory=lambda: np.array([0.78, 0.75, 0.68]))

    def box_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lo (n, 3) float64, hi (n, 3) float64, raw ids (n,) int64, colours (n, 3) float64)``."""
        if not self.boxes:
            z3 = np.zeros((0, 3))
            return z3, z3.copy(), np.zeros(0, dtype=np.int64), z3.copy()
        lo = np.array([b.lo for b in self.boxes], dtype=np.float64)
        hi = np.array([b.hi for b in self.boxes], dtype=np.float64)
        raw = np.array([b.raw_id for b in self.boxes], dtype=np.int64)
        col = np.array([b.colour for b in self.boxes], dtype=np.float64)
        return lo, hi, raw, col


#: base colours (RGB in [0, 1]) per SSC class id, chosen to be distinct under shading
CLASS_BASE_COLOURS: dict[int, tuple[float, float, float]] = {
    1: (0.93, 0.93, 0.90),  # ceiling
    2: (0.55, 0.38, 0.24),  # floor (wood)
    3: (0.80, 0.76, 0.66),  # wall
    4: (0.55, 0.75, 0.95),  # window (sky)
    5: (0.80, 0.20, 0.15),  # chair
    6: (0.95, 0.85, 0.55),  # bed
    7: (0.35, 0.30, 0.65),  # sofa
    8: (0.30, 0.55, 0.35),  # table
    9: (0.08, 0.08, 0.10),  # tvs
    10: (0.90, 0.55, 0.20),  # furniture
    11: (0.85, 0.45, 0.80),  # objects
}

_RAW_TO_CLASS = {RAW_CEILING: 1, RAW_FLOOR: 2, RAW_WALL: 3, RAW_WINDOW: 4, RAW_CHAIR: 5, RAW_BED: 6,
                 RAW_SOFA: 7, RAW_TABLE: 8, RAW_DESK: 8, RAW_CABINET: 10, RAW_DRESSER: 10, RAW_SHELVES: 10,
                 RAW_COUNTER: 10, RAW_TV: 9, RAW_MONITOR: 9, RAW_PILLOW: 11, RAW_BOOKS: 11, RAW_LAMP: 11,
                 RAW_BOX: 11, RAW_BAG: 11, RAW_OBJECT: 11}


def _colour(rng: np.random.Generator, raw_id: int) -> np.ndarray:
    """Base colour of the class of ``raw_id`` with a per-object brightness/tint jitter (objects vary more)."""
    base = np.array(CLASS_BASE_COLOURS[_RAW_TO_CLASS[raw_id]])
    spread = 0.12 if _RAW_TO_CLASS[raw_id] == 11 else 0.06
    return np.clip(base * rng.uniform(0.85, 1.12) + rng.uniform(-spread, spread, 3), 0.02, 1.0)


# a part in the local frame: (u0, u1, v0, v1, z0, z1, raw id)
Part = tuple[float, float, float, float, float, float, int]


class _Placer:
    """Places composites in a room without overlapping footprints (rejection sampling)."""

    def __init__(self, rng: np.random.Generator, size: tuple[float, float, float]) -> None:
        self.rng = rng
        self.lx, self.ly, self.h = size
        self.footprints: list[tuple[float, float, float, float]] = []
        self.boxes: list[Box] = []
        #: supporting tops (x0, x1, y0, y1, z, free height above) for small objects
        self.surfaces: list[tuple[float, float, float, float, float, float]] = []
        #: (wall side, start, end, sill height) of each window: nothing taller than the sill goes there
        self.window_spans: list[tuple[int, float, float, float]] = []

    @staticmethod
    def _transform(parts: list[Part], rot: int, ax: float, ay: float) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """Local (u, v) -> world (x, y) for rotation ``rot`` (quarter turns CCW) about anchor (ax, ay)."""
        out = []
        for u0, u1, v0, v1, z0, z1, raw in parts:
            us, vs = np.array([u0, u1]), np.array([v0, v1])
            if rot == 0:
                xs, ys = ax + us, ay + vs
            elif rot == 1:
                xs, ys = ax - vs, ay + us
            elif rot == 2:
                xs, ys = ax - us, ay - vs
            else:
                xs, ys = ax + vs, ay - us
            out.append((np.array([xs.min(), ys.min(), z0]), np.array([xs.max(), ys.max(), z1]), raw))
        return out

    def _free(self, rect: tuple[float, float, float, float], margin: float) -> bool:
        x0, x1, y0, y1 = rect
        if x0 < -1e-9 or y0 < -1e-9 or x1 > self.lx + 1e-9 or y1 > self.ly + 1e-9:
            return False
        for a0, a1, b0, b1 in self.footprints:
            if x0 < a1 + margin and x1 > a0 - margin and y0 < b1 + margin and y1 > b0 - margin:
                return False
        return True

    def place(self, parts: list[Part], rot: int, ax: float, ay: float, *, margin: float = 0.08,
              tops: list[tuple[float, float, float, float, float]] | None = None,
              clearance: float = 0.35) -> bool:
        """Place ``parts`` if their footprint is free; register their boxes and supporting ``tops``.

        ``clearance`` is the free height above each top (objects placed there are no taller).
        """
        world = self._transform(parts, rot, ax, ay)
        lo = np.min([w[0] for w in world], axis=0)
        hi = np.max([w[1] for w in world], axis=0)
        rect = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        if not self._free(rect, margin):
            return False
        self.footprints.append(rect)
        for blo, bhi, raw in world:
            self.boxes.append(Box(blo, bhi, raw, _colour(self.rng, raw)))
        for u0, u1, v0, v1, z in tops or []:
            (tlo, thi, _), = self._transform([(u0, u1, v0, v1, z, z, 0)], rot, ax, ay)
            self.surfaces.append((float(tlo[0]), float(thi[0]), float(tlo[1]), float(thi[1]), z, clearance))
        return True

    def against_wall(self, parts: list[Part], width: float, depth: float, *, tries: int = 30,
                     tops: list[tuple[float, float, float, float, float]] | None = None,
                     wall: int | None = None, clearance: float = 0.35) -> bool:
        """Place a composite of footprint ``width`` x ``depth`` with its ``v = 0`` side against a wall."""
        for _ in range(tries):
            side = int(self.rng.integers(4)) if wall is None else wall
            along = self.lx if side in (0, 2) else self.ly
            if along < width + 0.1:
                continue
            a = float(self.rng.uniform(0.05, along - width - 0.05))
            top = max(part[5] for part in parts)
            if any(s == side and a < a1 + 0.05 and a + width > a0 - 0.05 and top > sill
                   for s, a0, a1, sill in self.window_spans):
                continue
            if side == 0:
                ok = self.place(parts, 0, a, 0.0, tops=tops, clearance=clearance)
            elif side == 1:
                ok = self.place(parts, 1, self.lx, a, tops=tops, clearance=clearance)
            elif side == 2:
                ok = self.place(parts, 2, a + width, self.ly, tops=tops, clearance=clearance)
            else:
                ok = self.place(parts, 3, 0.0, a + width, tops=tops, clearance=clearance)
            if ok:
                return True
        return False

    def free_standing(self, parts: list[Part], width: float, depth: float, *, tries: int = 40,
                      margin: float = 0.3, tops: list[tuple[float, float, float, float, float]] | None = None
                      ) -> bool:
        """Place a composite anywhere in the room, at least ``margin`` from walls and other footprints."""
        for _ in range(tries):
            rot = int(self.rng.integers(2))
            w, d = (width, depth) if rot == 0 else (depth, width)
            if self.lx < w + 2 * margin or self.ly < d + 2 * margin:
                continue
            x = float(self.rng.uniform(margin, self.lx - w - margin))
            y = float(self.rng.uniform(margin, self.ly - d - margin))
            anchor = (x, y) if rot == 0 else (x + w, y)
            if self.place(parts, rot, anchor[0], anchor[1], margin=margin, tops=tops):
                return True
        return False


# ------------------------------------------------------------------------------------------ composites
def _legs(w: float, d: float, z1: float, t: float, raw: int, inset: float = 0.02) -> list[Part]:
    return [(u, u + t, v, v + t, 0.0, z1, raw)
            for u in (inset, w - inset - t) for v in (inset, d - inset - t)]


def table_parts(rng: np.random.Generator, w: float, d: float, raw: int = RAW_TABLE) -> tuple[list[Part], float]:
    """A table: a 4-6 cm top on four legs; returns (parts, top height)."""
    top_h = float(rng.uniform(0.70, 0.78))
    thick = float(rng.uniform(0.04, 0.06))
    parts = [(0.0, w, 0.0, d, top_h - thick, top_h, raw)] + _legs(w, d, top_h - thick, 0.06, raw)
    return parts, top_h


def chair_parts(rng: np.random.Generator, facing: int) -> list[Part]:
    """A chair of footprint 0.44 x 0.44: seat, four legs and a back on the side opposite ``facing``.

    ``facing`` is the local direction the sitter looks at: 0 = +v, 1 = -v, 2 = +u, 3 = -u.
    """
    s = 0.44
    seat_h = float(rng.uniform(0.43, 0.48))
    back_h = seat_h + float(rng.uniform(0.38, 0.48))
    parts = [(0.0, s, 0.0, s, seat_h - 0.05, seat_h, RAW_CHAIR)] + _legs(s, s, seat_h - 0.05, 0.04, RAW_CHAIR)
    back = {0: (0.0, s, 0.0, 0.05), 1: (0.0, s, s - 0.05, s), 2: (0.0, 0.05, 0.0, s), 3: (s - 0.05, s, 0.0, s)}
    u0, u1, v0, v1 = back[facing]
    parts.append((u0, u1, v0, v1, seat_h, back_h, RAW_CHAIR))
    return parts


def small_objects(rng: np.random.Generator, surface: tuple[float, float, float, float, float, float], n: int,
                  max_size: float = 0.3) -> list[Box]:
    """Up to ``n`` small boxes (cups, books, boxes, lamps) resting on a horizontal ``surface``.

    ``surface`` is ``(x0, x1, y0, y1, z, clearance)``; no object is taller than the clearance.
    """
    x0, x1, y0, y1, z, clearance = surface
    out: list[Box] = []
    rects: list[tuple[float, float, float, float]] = []
    for _ in range(n * 4):
        if len(out) >= n:
            break
        sx = float(rng.uniform(0.08, max_size))
        sy = float(rng.uniform(0.08, max_size))
        sz = float(rng.uniform(0.06, 0.35)) * min(1.0, clearance / 0.35)
        if x1 - x0 < sx + 0.04 or y1 - y0 < sy + 0.04:
            continue
        px = float(rng.uniform(x0 + 0.02, x1 - sx - 0.02))
        py = float(rng.uniform(y0 + 0.02, y1 - sy - 0.02))
        if any(px < b1 + 0.03 and px + sx > b0 - 0.03 and py < c1 + 0.03 and py + sy > c0 - 0.03
               for b0, b1, c0, c1 in rects):
            continue
        rects.append((px, px + sx, py, py + sy))
        raw = int(rng.choice([RAW_BOOKS, RAW_LAMP, RAW_BOX, RAW_OBJECT, RAW_BAG]))
        out.append(Box(np.array([px, py, z]), np.array([px + sx, py + sy, z + sz]), raw, _colour(rng, raw)))
    return out


def _bed(p: _Placer) -> None:
    rng = p.rng
    w, d = float(rng.uniform(1.0, 1.9)), float(rng.uniform(1.95, 2.1))
    frame_h, top = float(rng.uniform(0.25, 0.35)), float(rng.uniform(0.48, 0.58))
    parts: list[Part] = [(0.0, w, 0.0, d, 0.0, frame_h, RAW_BED),
                         (0.03, w - 0.03, 0.06, d - 0.03, frame_h, top, RAW_BED),
                         (0.0, w, 0.0, 0.08, 0.0, float(rng.uniform(0.9, 1.2)), RAW_BED)]
    n_pillows = 2 if w > 1.3 else 1
    pw = (w - 0.2) / n_pillows
    for i in range(n_pillows):
        parts.append((0.1 + i * pw + 0.03, 0.1 + (i + 1) * pw - 0.03, 0.12, 0.5, top, top + 0.14, RAW_PILLOW))
    if p.against_wall(parts, w, d):
        ns = [(0.0, 0.45, 0.0, 0.40, 0.0, 0.55, RAW_DRESSER)]
        p.against_wall(ns, 0.45, 0.40, tops=[(0.0, 0.45, 0.0, 0.40, 0.55)])


def _wardrobe(p: _Placer) -> None:
    rng = p.rng
    w, d, h = float(rng.uniform(0.8, 2.0)), float(rng.uniform(0.5, 0.62)), float(rng.uniform(1.8, 2.2))
    p.against_wall([(0.0, w, 0.0, d, 0.0, h, RAW_CABINET)], w, d)


def _shelf(p: _Placer) -> None:
    rng = p.rng
    w, d, h = float(rng.uniform(0.7, 1.3)), float(rng.uniform(0.3, 0.38)), float(rng.uniform(1.4, 2.0))
    n = int(rng.integers(3, 6))
    parts: list[Part] = [(0.0, 0.03, 0.0, d, 0.0, h, RAW_SHELVES), (w - 0.03, w, 0.0, d, 0.0, h, RAW_SHELVES),
                         (0.0, w, 0.0, 0.02, 0.0, h, RAW_SHELVES)]
    tops = []
    for i in range(n + 1):
        z = i * (h - 0.03) / n
        parts.append((0.0, w, 0.0, d, z, z + 0.03, RAW_SHELVES))
        if i < n:
            tops.append((0.04, w - 0.04, 0.03, d - 0.02, z + 0.03))
    p.against_wall(parts, w, d, tops=tops, clearance=(h - 0.03) / n - 0.03 - 0.03)


def _sofa_corner(p: _Placer) -> None:
    rng = p.rng
    w, d = float(rng.uniform(1.5, 2.6)), float(rng.uniform(0.85, 0.98))
    seat, back, arm = float(rng.uniform(0.40, 0.46)), float(rng.uniform(0.78, 0.9)), float(rng.uniform(0.55, 0.65))
    parts: list[Part] = [(0.0, w, 0.0, d, 0.0, seat, RAW_SOFA), (0.0, w, 0.0, 0.22, seat, back, RAW_SOFA),
                         (0.0, 0.2, 0.22, d, seat, arm, RAW_SOFA), (w - 0.2, w, 0.22, d, seat, arm, RAW_SOFA)]
    if rng.random() < 0.6:
        parts.append((0.3, 0.72, 0.22, 0.38, seat, seat + 0.35, RAW_PILLOW))
    if p.against_wall(parts, w, d) and rng.random() < 0.85:
        tw, td = min(w * 0.6, 1.2), float(rng.uniform(0.5, 0.7))
        h = float(rng.uniform(0.38, 0.46))
        parts_t = [(0.0, tw, 0.0, td, h - 0.04, h, RAW_TABLE)] + _legs(tw, td, h - 0.04, 0.05, RAW_TABLE)
        p.free_standing(parts_t, tw, td, margin=0.35, tops=[(0.0, tw, 0.0, td, h)])


def _tv(p: _Placer) -> None:
    rng = p.rng
    sw = float(rng.uniform(0.8, 1.4))
    sh = sw * 0.58
    if rng.random() < 0.5:  # on a stand (furniture) against a wall
        w, d, h = sw + float(rng.uniform(0.2, 0.6)), 0.42, float(rng.uniform(0.45, 0.6))
        u0 = (w - sw) / 2
        parts: list[Part] = [(0.0, w, 0.0, d, 0.0, h, RAW_CABINET),
                             (u0 + sw * 0.35, u0 + sw * 0.65, 0.12, 0.30, h, h + 0.04, RAW_TV),
                             (u0, u0 + sw, 0.16, 0.22, h + 0.04, h + 0.04 + sh, RAW_TV)]
        p.against_wall(parts, w, d, tops=[(0.02, u0 - 0.02, 0.05, d - 0.05, h)] if u0 > 0.2 else None)
    else:  # mounted on a wall
        z0 = float(rng.uniform(0.9, 1.3))
        p.against_wall([(0.0, sw, 0.0, 0.06, z0, z0 + sh, RAW_TV)], sw, 0.06)


def _dining(p: _Placer) -> None:
    rng = p.rng
    w, d = float(rng.uniform(0.9, 1.8)), float(rng.uniform(0.75, 1.0))
    parts, top = table_parts(rng, w, d)
    # chairs around the table in the same local frame (0.46 m off each side), facing the table
    chairs: list[Part] = []
    n_side = max(1, int(w // 0.6))
    for i in range(n_side):
        uc = (i + 0.5) * w / n_side - 0.22
        if rng.random() < 0.85:
            chairs += [(a + uc, b + uc, c - 0.50, e - 0.50, z0, z1, r)
                       for a, b, c, e, z0, z1, r in chair_parts(rng, facing=0)]
        if rng.random() < 0.85:
            chairs += [(a + uc, b + uc, c + d + 0.06, e + d + 0.06, z0, z1, r)
                       for a, b, c, e, z0, z1, r in chair_parts(rng, facing=1)]
    if rng.random() < 0.5:
        chairs += [(a - 0.50, b - 0.50, c + d / 2 - 0.22, e + d / 2 - 0.22, z0, z1, r)
                   for a, b, c, e, z0, z1, r in chair_parts(rng, facing=2)]
    # shift everything so that the group's footprint starts at (0, 0)
    allp = parts + chairs
    umin = min(q[0] for q in allp)
    vmin = min(q[2] for q in allp)
    shifted = [(a - umin, b - umin, c - vmin, e - vmin, z0, z1, r) for a, b, c, e, z0, z1, r in allp]
    gw = max(q[1] for q in shifted)
    gd = max(q[3] for q in shifted)
    p.free_standing(shifted, gw, gd, margin=0.25, tops=[(-umin, w - umin, -vmin, d - vmin, top)])


def _desk(p: _Placer) -> None:
    rng = p.rng
    w, d = float(rng.uniform(1.0, 1.6)), float(rng.uniform(0.6, 0.75))
    parts, top = table_parts(rng, w, d, raw=RAW_DESK)
    mw = float(rng.uniform(0.45, 0.65))
    mu = float(rng.uniform(0.05, w - mw - 0.05))
    parts += [(mu + mw * 0.4, mu + mw * 0.6, 0.08, 0.2, top, top + 0.12, RAW_MONITOR),
              (mu, mu + mw, 0.12, 0.16, top + 0.12, top + 0.12 + mw * 0.6, RAW_MONITOR)]
    cu = float(rng.uniform(0.1, w - 0.54))
    parts += [(a + cu, b + cu, c + d + 0.02, e + d + 0.02, z0, z1, r)
              for a, b, c, e, z0, z1, r in chair_parts(rng, facing=1)]
    free_u = (0.02, mu - 0.02) if mu > 0.3 else (mu + mw + 0.02, w - 0.02)
    p.against_wall(parts, w, d + 0.5, tops=[(free_u[0], free_u[1], 0.05, d - 0.05, top)])


def _kitchen(p: _Placer) -> None:
    rng = p.rng
    along = p.lx if p.lx > p.ly else p.ly
    w = float(min(along - 0.2, rng.uniform(1.6, 3.6)))
    d, h = 0.62, float(rng.uniform(0.86, 0.92))
    parts: list[Part] = [(0.0, w, 0.0, d, 0.0, h, RAW_COUNTER)]
    if rng.random() < 0.8:
        uz0 = float(rng.uniform(1.4, 1.55))
        parts.append((0.0, w, 0.0, 0.35, uz0, min(uz0 + 0.7, p.h - 0.05), RAW_CABINET))
    wall = (0 if rng.random() < 0.5 else 2) if p.lx > p.ly else (1 if rng.random() < 0.5 else 3)
    p.against_wall(parts, w, d, wall=wall, tops=[(0.05, w - 0.05, 0.36, d - 0.03, h)])


def _floor_clutter(p: _Placer) -> None:
    rng = p.rng
    s = float(rng.uniform(0.25, 0.5))
    h = float(rng.uniform(0.3, 0.9))
    raw = int(rng.choice([RAW_BOX, RAW_BAG, RAW_OBJECT]))
    if not p.against_wall([(0.0, s, 0.0, s, 0.0, h, raw)], s, s, tries=10):
        p.free_standing([(0.0, s, 0.0, s, 0.0, h, raw)], s, s, tries=10, margin=0.4)


#: room kinds: (probability, size ranges (Lx, Ly), composites in placement order)
ROOM_KINDS: dict[str, tuple[float, tuple[tuple[float, float], tuple[float, float]], tuple]] = {
    "bedroom": (0.28, ((3.0, 4.8), (3.2, 5.0)), (_bed, _wardrobe, _tv, _desk, _shelf, _floor_clutter)),
    "living": (0.30, ((4.0, 7.5), (3.6, 6.5)), (_sofa_corner, _tv, _shelf, _dining, _wardrobe,
                                                   _floor_clutter, _floor_clutter)),
    "kitchen": (0.22, ((2.2, 3.2), (3.4, 5.5)), (_kitchen, _dining, _shelf, _floor_clutter)),
    "office": (0.20, ((2.8, 4.6), (2.8, 4.6)), (_desk, _desk, _shelf, _wardrobe, _sofa_corner, _floor_clutter)),
}


def _windows(rng: np.random.Generator, size: tuple[float, float, float]
             ) -> tuple[list[Box], list[tuple[int, float, float, float]]]:
    """1-3 windows embedded in the wall slabs, protruding :data:`WINDOW_PROTRUSION` into the room.

    Returns the boxes and their (wall side, start, end, sill height) spans.
    """
    lx, ly, h = size
    t, e = SHELL_THICKNESS, WINDOW_PROTRUSION
    out: list[Box] = []
    spans: list[tuple[int, float, float, float]] = []
    for side in rng.permutation(4)[: int(rng.integers(1, 4))]:
        along = lx if side in (0, 2) else ly
        ww = float(min(along - 0.6, rng.uniform(0.7, 2.0)))
        if ww < 0.5:
            continue
        a = float(rng.uniform(0.3, along - ww - 0.3))
        z0 = float(rng.uniform(0.7, 1.0))
        z1 = float(min(h - 0.2, z0 + rng.uniform(0.9, 1.5)))
        if side == 0:
            lo, hi = (a, -t, z0), (a + ww, e, z1)
        elif side == 2:
            lo, hi = (a, ly - e, z0), (a + ww, ly + t, z1)
        elif side == 1:
            lo, hi = (lx - e, a, z0), (lx + t, a + ww, z1)
        else:
            lo, hi = (-t, a, z0), (e, a + ww, z1)
        out.append(Box(np.array(lo), np.array(hi), RAW_WINDOW, _colour(rng, RAW_WINDOW)))
        spans.append((int(side), a, a + ww, z0))
    return out, spans


def generate_scene(rng: np.random.Generator) -> tuple[Scene, list[tuple[float, float, float, float]]]:
    """A random room; returns the scene and the furniture footprints (for camera placement)."""
    kinds = list(ROOM_KINDS)
    probs = np.array([ROOM_KINDS[k][0] for k in kinds])
    kind = kinds[int(rng.choice(len(kinds), p=probs / probs.sum()))]
    _, (rx, ry), composites = ROOM_KINDS[kind]
    lx, ly = float(rng.uniform(*rx)), float(rng.uniform(*ry))
    if rng.random() < 0.5:
        lx, ly = ly, lx
    size = (lx, ly, float(rng.uniform(2.4, 2.7)))
    placer = _Placer(rng, size)
    windows, placer.window_spans = _windows(rng, size)
    for make in composites:
        if rng.random() < 0.85:
            make(placer)
    boxes = list(placer.boxes)
    for surface in placer.surfaces:
        boxes += small_objects(rng, surface, int(rng.integers(0, 4)))
    boxes = windows + boxes
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    wall_colour = np.clip(np.array(CLASS_BASE_COLOURS[3]) * rng.uniform(0.9, 1.08), 0, 1)
    return Scene(size, boxes, light / np.linalg.norm(light), kind, wall_colour), placer.footprints


def look_at_pose(position: np.ndarray, yaw: float, pitch_down: float, roll: float) -> np.ndarray:
    """Camera->world (4, 4) float64 for OpenCV axes (x right, y down, z forward), world Z up.

    ``forward = (cos p cos y, cos p sin y, -sin p)``, ``right = (sin y, -cos y, 0)``, ``down = forward x right``,
    then a roll about ``forward``; columns of R are (right, down, forward) as in SSCNet's NYU poses.
    """
    cp, sp = math.cos(pitch_down), math.sin(pitch_down)
    fwd = np.array([cp * math.cos(yaw), cp * math.sin(yaw), -sp])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    cr, sr = math.cos(roll), math.sin(roll)
    right, down = cr * right + sr * down, -sr * right + cr * down
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, fwd, position
    return pose


def _free_distance(lx: float, ly: float, x: float, y: float, yaw: float) -> float:
    """Horizontal distance from (x, y) to the room boundary along ``yaw``."""
    dx, dy = math.cos(yaw), math.sin(yaw)
    ts = []
    if dx > 1e-9:
        ts.append((lx - x) / dx)
    if dx < -1e-9:
        ts.append(-x / dx)
    if dy > 1e-9:
        ts.append((ly - y) / dy)
    if dy < -1e-9:
        ts.append(-y / dy)
    return min(ts)


def sample_cameras(rng: np.random.Generator, scene: Scene, footprints: list[tuple[float, float, float, float]],
                   n_views: int, cam_k: np.ndarray) -> list[Camera]:
    """``n_views`` cameras at human height (1.2-1.7 m), pitch 5 degrees up to 30 down, varied yaw, small roll.

    Each camera aims at a piece of furniture (or a random point) 1.8-5 m away, with at least 1.8 m of free
    floor ahead before the wall.

    The 4.8 x 4.8 x 2.88 m label volume (world-axis aligned, as the grids of both datasets) is placed in
    front of the camera: its centre lies along the horizontal viewing direction so that the camera sits
    0.3-0.9 m behind the volume's near face (the real NYUv2 sample frame has 0.89 m), and its bottom is
    one voxel below the floor (``z0 = -0.08``) so that the floor is the first voxel layer.
    """
    lx, ly, _ = scene.size
    cams: list[Camera] = []
    for _ in range(n_views):
        for attempt in range(400):
            x, y = float(rng.uniform(0.3, lx - 0.3)), float(rng.uniform(0.3, ly - 0.3))
            if any(a0 - 0.25 < x < a1 + 0.25 and b0 - 0.25 < y < b1 + 0.25 for a0, a1, b0, b1 in footprints) \
                    and attempt < 300:
                continue
            # aim at a piece of furniture (3 times out of 4) or a random point, 1.8-5 m away
            if footprints and rng.random() < 0.75:
                a0, a1, b0, b1 = footprints[int(rng.integers(len(footprints)))]
                tx, ty = (a0 + a1) / 2, (b0 + b1) / 2
            else:
                tx, ty = float(rng.uniform(0.2, lx - 0.2)), float(rng.uniform(0.2, ly - 0.2))
            if not 1.8 <= math.hypot(tx - x, ty - y) <= 5.0 and attempt < 350:
                continue
            yaw = math.atan2(ty - y, tx - x) + float(rng.uniform(-0.3, 0.3))
            if _free_distance(lx, ly, x, y, yaw) < 1.8 and attempt < 390:
                continue
            break
        height = float(rng.uniform(1.2, 1.7))
        pitch = math.radians(float(rng.uniform(-5.0, 30.0)))
        roll = math.radians(float(rng.uniform(-3.0, 3.0)))
        pose = look_at_pose(np.array([x, y, height]), yaw, pitch, roll)
        fx, fy = math.cos(yaw), math.sin(yaw)
        dist = 2.4 / max(abs(fx), abs(fy)) + float(rng.uniform(0.3, 0.9))
        centre = (x + fx * dist, y + fy * dist)
        origin = np.array([centre[0] - 2.4, centre[1] - 2.4, -0.08])
        cams.append(Camera(pose.astype(np.float32), cam_k.copy(), np.round(origin, 4).astype(np.float32)))
    return cams


def raw_to_class(raw_id: int) -> int:
    """The SSC class id of one of the raw ids used here."""
    return _RAW_TO_CLASS[raw_id]
