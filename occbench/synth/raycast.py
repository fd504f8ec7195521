"""Ray casting of a :class:`~occbench.synth.layout.Scene` into RGB, metric depth and a class map (numba).

One ray per pixel centre: pixel ``(u, v)`` looks along ``d_cam = ((u - cx)/fx, (v - cy)/fy, 1)``, so a point
projects back to the pixel ``round(fx x/z + cx)`` of :func:`occbench.geometry.vox2pix`. Because
``d_cam`` has unit z, the ray parameter ``t`` of a hit *is* the camera-frame depth ``z`` stored in NYU and
ScanNet depth maps (not the Euclidean range).

Hits: the slab test against every box whose projected bounding rectangle covers the pixel (a box with a
corner behind the camera covers the whole image), then the exit of the room interior, which is the
floor (``z = 0``), the ceiling (``z = H``) or a wall. Shading is Lambertian (a directional light plus an
ambient term and a soft ceiling light) times a class-dependent texture from a hashed value noise of the
hit point, so that every class has its own colour and texture.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from occbench.synth.layout import CLASS_BASE_COLOURS, Scene, raw_to_class

#: (noise amplitude, noise cell size in metres, stripe period in metres or 0) per SSC class id
CLASS_TEXTURES: dict[int, tuple[float, float, float]] = {
    1: (0.03, 0.20, 0.0), 2: (0.18, 0.05, 0.18), 3: (0.06, 0.03, 0.0), 4: (0.10, 0.25, 0.0),
    5: (0.12, 0.02, 0.0), 6: (0.10, 0.03, 0.12), 7: (0.16, 0.02, 0.0), 8: (0.14, 0.04, 0.06),
    9: (0.05, 0.10, 0.0), 10: (0.14, 0.05, 0.10), 11: (0.20, 0.02, 0.0),
}


@njit(cache=True, nogil=True)
def _hash01(ix: int, iy: int, iz: int, salt: int) -> float:  # pragma: no cover - jit
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ (salt * 2654435761)
    h = h & 0xFFFFFFFF
    h = ((h ^ (h >> 15)) * 2246822519) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 3266489917) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFF) / 65535.0


@njit(cache=True, nogil=True)
def _box_rects(lo: np.ndarray, hi: np.ndarray, w2c: np.ndarray, fx: float, fy: float, cx: float, cy: float,
               width: int, height: int) -> np.ndarray:  # pragma: no cover - jit
    """Pixel rectangle (u0, u1, v0, v1), inclusive-exclusive, covering each box's projection.

    A box entirely behind the camera gets an empty rectangle; one straddling the camera plane the whole image.
    """
    n = lo.shape[0]
    rects = np.zeros((n, 4), dtype=np.int64)
    for b in range(n):
        umin, umax, vmin, vmax = 1e18, -1e18, 1e18, -1e18
        behind = False
        n_behind = 0
        for c in range(8):
            px = lo[b, 0] if (c & 1) == 0 else hi[b, 0]
            py = lo[b, 1] if (c & 2) == 0 else hi[b, 1]
            pz = lo[b, 2] if (c & 4) == 0 else hi[b, 2]
            x = w2c[0, 0] * px + w2c[0, 1] * py + w2c[0, 2] * pz + w2c[0, 3]
            y = w2c[1, 0] * px + w2c[1, 1] * py + w2c[1, 2] * pz + w2c[1, 3]
            z = w2c[2, 0] * px + w2c[2, 1] * py + w2c[2, 2] * pz + w2c[2, 3]
            if z < 1e-3:
                behind = True
                n_behind += 1
                continue
            u = fx * x / z + cx
            v = fy * y / z + cy
            umin, umax = min(umin, u), max(umax, u)
            vmin, vmax = min(vmin, v), max(vmax, v)
        if n_behind == 8:  # entirely behind the camera: no ray can hit it
            rects[b, 0], rects[b, 1], rects[b, 2], rects[b, 3] = 0, 0, 0, 0
        elif behind:  # straddles the camera plane: test every pixel
            rects[b, 0], rects[b, 1], rects[b, 2], rects[b, 3] = 0, width, 0, height
        else:
            rects[b, 0] = max(0, int(np.floor(umin)) - 1)
            rects[b, 1] = min(width, int(np.ceil(umax)) + 2)
            rects[b, 2] = max(0, int(np.floor(vmin)) - 1)
            rects[b, 3] = min(height, int(np.ceil(vmax)) + 2)
    return rects


@njit(cache=True, nogil=True)
def _cast(c2w: np.ndarray, fx: float, fy: float, cx: float, cy: float, width: int, height: int,
          room: np.ndarray, lo: np.ndarray, hi: np.ndarray, rects: np.ndarray,
          depth: np.ndarray, hit_box: np.ndarray, hit_axis: np.ndarray) -> None:  # pragma: no cover - jit
    """Fill depth (z), the hit box index (-1 floor, -2 ceiling, -3 wall) and the hit face axis."""
    ox, oy, oz = c2w[0, 3], c2w[1, 3], c2w[2, 3]
    for v in range(height):
        for u in range(width):
            dcx = (u - cx) / fx
            dcy = (v - cy) / fy
            dx = c2w[0, 0] * dcx + c2w[0, 1] * dcy + c2w[0, 2]
            dy = c2w[1, 0] * dcx + c2w[1, 1] * dcy + c2w[1, 2]
            dz = c2w[2, 0] * dcx + c2w[2, 1] * dcy + c2w[2, 2]
            # exit of the room interior [0, Lx] x [0, Ly] x [0, H] (the camera is inside)
            tbest = 1e18
            axis = 0
            label = -3
            if dx > 1e-12:
                t = (room[0] - ox) / dx
                if t < tbest:
                    tbest, axis, label = t, 0, -3
            elif dx < -1e-12:
                t = -ox / dx
                if t < tbest:
                    tbest, axis, label = t, 0, -3
            if dy > 1e-12:
                t = (room[1] - oy) / dy
                if t < tbest:
                    tbest, axis, label = t, 1, -3
            elif dy < -1e-12:
                t = -oy / dy
                if t < tbest:
                    tbest, axis, label = t, 1, -3
            if dz > 1e-12:
                t = (room[2] - oz) / dz
                if t < tbest:
                    tbest, axis, label = t, 2, -2
            elif dz < -1e-12:
                t = -oz / dz
                if t < tbest:
                    tbest, axis, label = t, 2, -1
            depth[v, u] = tbest
            hit_box[v, u] = label
            hit_axis[v, u] = axis
    inv = np.empty(3)
    orig = np.array([ox, oy, oz])
    for b in range(lo.shape[0]):
        for v in range(rects[b, 2], rects[b, 3]):
            for u in range(rects[b, 0], rects[b, 1]):
                dcx = (u - cx) / fx
                dcy = (v - cy) / fy
                inv[0] = c2w[0, 0] * dcx + c2w[0, 1] * dcy + c2w[0, 2]
                inv[1] = c2w[1, 0] * dcx + c2w[1, 1] * dcy + c2w[1, 2]
                inv[2] = c2w[2, 0] * dcx + c2w[2, 1] * dcy + c2w[2, 2]
                tnear, tfar = -1e18, 1e18
                near_axis = 0
                miss = False
                for a in range(3):
                    da = inv[a]
                    if abs(da) < 1e-12:
                        if orig[a] < lo[b, a] or orig[a] > hi[b, a]:
                            miss = True
                            break
                        continue
                    t1 = (lo[b, a] - orig[a]) / da
                    t2 = (hi[b, a] - orig[a]) / da
                    if t1 > t2:
                        t1, t2 = t2, t1
                    if t1 > tnear:
                        tnear, near_axis = t1, a
                    if t2 < tfar:
                        tfar = t2
                if miss or tnear > tfar or tnear <= 1e-6:
                    continue
                if tnear < depth[v, u]:
                    depth[v, u] = tnear
                    hit_box[v, u] = b
                    hit_axis[v, u] = near_axis


@njit(cache=True, nogil=True)
def _shade(c2w: np.ndarray, fx: float, fy: float, cx: float, cy: float, room: np.ndarray,
           depth: np.ndarray, hit_box: np.ndarray, hit_axis: np.ndarray, box_class: np.ndarray,
           box_colour: np.ndarray, shell_colour: np.ndarray, textures: np.ndarray, light: np.ndarray,
           salt: int, rgb: np.ndarray, cls: np.ndarray) -> None:  # pragma: no cover - jit
    height, width = depth.shape
    lamp = np.array([room[0] * 0.5, room[1] * 0.5, room[2] - 0.05])
    n = np.zeros(3)
    p = np.zeros(3)
    for v in range(height):
        for u in range(width):
            dcx = (u - cx) / fx
            dcy = (v - cy) / fy
            d0 = c2w[0, 0] * dcx + c2w[0, 1] * dcy + c2w[0, 2]
            d1 = c2w[1, 0] * dcx + c2w[1, 1] * dcy + c2w[1, 2]
            d2 = c2w[2, 0] * dcx + c2w[2, 1] * dcy + c2w[2, 2]
            t = depth[v, u]
            p[0], p[1], p[2] = c2w[0, 3] + t * d0, c2w[1, 3] + t * d1, c2w[2, 3] + t * d2
            b = hit_box[v, u]
            a = hit_axis[v, u]
            da = d0 if a == 0 else (d1 if a == 1 else d2)
            n[0], n[1], n[2] = 0.0, 0.0, 0.0
            n[a] = -1.0 if da > 0 else 1.0  # the face looks back at the camera
            if b >= 0:
                c = box_class[b]
                base0, base1, base2 = box_colour[b, 0], box_colour[b, 1], box_colour[b, 2]
                obj = b + 1
            else:
                c = 2 if b == -1 else (1 if b == -2 else 3)
                base0, base1, base2 = shell_colour[c, 0], shell_colour[c, 1], shell_colour[c, 2]
                obj = 0
            cls[v, u] = c
            amp, cell, stripe = textures[c, 0], textures[c, 1], textures[c, 2]
            # texture: two octaves of hashed value noise, plus planks/stripes for some classes
            q0 = int(np.floor(p[0] / cell))
            q1 = int(np.floor(p[1] / cell))
            q2 = int(np.floor(p[2] / cell))
            tex = 0.6 * _hash01(q0, q1, q2, salt + obj) + 0.4 * _hash01(q0 // 4, q1 // 4, q2 // 4, salt + 7 * obj)
            if stripe > 0:
                # planks along the face's first free axis, each with its own brightness
                ax = 1 if a == 0 else 0
                k = int(np.floor(p[ax] / stripe))
                tex = 0.5 * tex + 0.5 * _hash01(k, 0, a, salt + 13 * obj + 3)
            factor = 1.0 + amp * 2.0 * (tex - 0.5)
            # lighting: ambient + sun-like directional + ceiling lamp with distance falloff
            lam = max(0.0, n[0] * light[0] + n[1] * light[1] + n[2] * light[2])
            l0, l1, l2 = lamp[0] - p[0], lamp[1] - p[1], lamp[2] - p[2]
            ld = np.sqrt(l0 * l0 + l1 * l1 + l2 * l2) + 1e-6
            lamp_term = max(0.0, (n[0] * l0 + n[1] * l1 + n[2] * l2) / ld) / (1.0 + 0.15 * ld * ld)
            shade = (0.42 + 0.33 * lam + 0.45 * lamp_term) * factor
            if c == 4:  # windows glow: they are lit from outside
                shade = 0.95 * factor
            rgb[v, u, 0] = min(1.0, base0 * shade)
            rgb[v, u, 1] = min(1.0, base1 * shade)
            rgb[v, u, 2] = min(1.0, base2 * shade)


def render(scene: Scene, cam_pose: np.ndarray, cam_k: np.ndarray, image_size: tuple[int, int] = (640, 480),
           salt: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast one view.

    Args:
        scene: the room.
        cam_pose: (4, 4) camera->world.
        cam_k: (3, 3) intrinsics.
        image_size: (W, H).
        salt: seed of the texture noise (per scene, so that textures differ between rooms).

    Returns:
        ``(rgb (H, W, 3) uint8, depth (H, W) float32 metres (camera z), classes (H, W) uint8)``.
    """
    width, height = image_size
    c2w = np.asarray(cam_pose, dtype=np.float64)
    w2c = np.linalg.inv(c2w)
    k = np.asarray(cam_k, dtype=np.float64)
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    lo, hi, raw, col = scene.box_arrays()
    room = np.array(scene.size, dtype=np.float64)
    rects = _box_rects(lo, hi, w2c, fx, fy, cx, cy, width, height)
    depth = np.empty((height, width), dtype=np.float64)
    hit_box = np.empty((height, width), dtype=np.int64)
    hit_axis = np.empty((height, width), dtype=np.int64)
    _cast(c2w, fx, fy, cx, cy, width, height, room, lo, hi, rects, depth, hit_box, hit_axis)
    box_class = np.array([raw_to_class(int(r)) for r in raw], dtype=np.int64)
    shell = np.zeros((12, 3))
    for c, rgbc in CLASS_BASE_COLOURS.items():
        shell[c] = rgbc
    shell[3] = scene.wall_colour
    textures = np.zeros((12, 3))
    for c, tex in CLASS_TEXTURES.items():
        textures[c] = tex
    rgb = np.empty((height, width, 3), dtype=np.float64)
    cls = np.empty((height, width), dtype=np.uint8)
    _shade(c2w, fx, fy, cx, cy, room, depth, hit_box, hit_axis, box_class, col, shell, textures,
           np.asarray(scene.light_dir, dtype=np.float64), int(salt), rgb, cls)
    image = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
    return image, depth.astype(np.float32), cls
