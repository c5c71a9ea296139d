#!/usr/bin/env python3
"""Synthetic rectified stereo pairs with exact dense disparity and occlusions.

A scene is a stack of layers seen by a rectified pair. Each layer has a
disparity surface d(u, y) (a slanted plane, plus a smooth bump field for the
background), a coverage mask (the background covers everything; foreground
objects are ellipses, polygons, stars, rectangles or noise blobs) and a texture,
all defined in left-image coordinates u over a domain wide enough for every
right-image pixel. A left pixel x shows the front-most (largest-disparity)
layer covering u = x; a right pixel x_r shows the front-most layer whose point
u with u - d(u, y) = x_r is covered (solved exactly for planes, by fixed-point
iteration for curved surfaces). Occlusions and disocclusions are therefore
right by construction: a disoccluded right pixel simply sees the layer behind.

Textures are crops of the natural photographs that scikit-image ships (never
its stereo pair), randomly scaled, rotated and recoloured, plus procedural
noise, stripes, checkers and flat (textureless) colours. The right view gets
its own gain, gamma, noise and blur. Everything is deterministic from a seed.

    python tools/synthetic_stereo.py --seed 0 --count 4 --out /tmp/synth   # writes PNGs + PFM to look at
"""

import argparse
import math
import os

import numpy as np
from scipy import ndimage

# Photographs bundled in scikit-image's wheel. The motorcycle stereo pair
# (Middlebury) is deliberately absent: it is an evaluation image.
PHOTO_FILES = [
    "astronaut.png", "brick.png", "camera.png", "cell.png", "chelsea.png", "clock_motion.png",
    "coffee.png", "coins.png", "color.png", "grass.png", "gravel.png", "hubble_deep_field.jpg",
    "ihc.png", "logo.png", "microaneurysms.png", "moon.png", "page.png", "retina.jpg",
    "rocket.jpg", "text.png",
]

_PHOTOS = None


def photos():
    """The texture photographs as float32 HxWx3 arrays in [0, 1] (loaded once)."""
    global _PHOTOS
    if _PHOTOS is None:
        import skimage.data
        import skimage.io

        root = os.path.dirname(skimage.data.__file__)
        imgs = []
        for name in PHOTO_FILES:
            img = skimage.io.imread(os.path.join(root, name)).astype(np.float32)
            img /= 255.0 if img.max() > 1.5 else 1.0
            if img.ndim == 2:
                img = np.repeat(img[:, :, None], 3, axis=2)
            imgs.append(np.ascontiguousarray(img[:, :, :3]))
        _PHOTOS = imgs
    return _PHOTOS


def bilinear(img, ys, xs):
    """Sample ``img`` (H x W x C) at float coordinates with edge clamping."""
    h, w = img.shape[:2]
    x0 = np.floor(xs).astype(np.int64)
    y0 = np.floor(ys).astype(np.int64)
    fx = (xs - x0)[..., None]
    fy = (ys - y0)[..., None]
    x0c, x1c = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    y0c, y1c = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    top = img[y0c, x0c] * (1 - fx) + img[y0c, x1c] * fx
    bot = img[y1c, x0c] * (1 - fx) + img[y1c, x1c] * fx
    return top * (1 - fy) + bot * fy


def smooth_noise(rng, h, w, scale, channels=1):
    """Low-frequency noise in [-1, 1]-ish: a coarse random grid, bicubic-ish upsampled."""
    gh, gw = max(2, int(h / scale) + 2), max(2, int(w / scale) + 2)
    grid = rng.standard_normal((gh, gw, channels)).astype(np.float32)
    ys = np.linspace(0, gh - 1.001, h, dtype=np.float32)
    xs = np.linspace(0, gw - 1.001, w, dtype=np.float32)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    grid = ndimage.gaussian_filter(grid, sigma=(0.7, 0.7, 0))
    return bilinear(grid, yy, xx)


def photo_texture(rng, h, w):
    img = photos()[rng.integers(len(photos()))]
    ph, pw = img.shape[:2]
    scale = math.exp(rng.uniform(math.log(0.35), math.log(2.0)))
    angle = rng.uniform(-math.pi, math.pi) if rng.random() < 0.5 else rng.uniform(-0.3, 0.3)
    ca, sa = math.cos(angle) * scale, math.sin(angle) * scale
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cy, cx = rng.uniform(0, ph), rng.uniform(0, pw)
    sx = cx + ca * (xx - w / 2) - sa * (yy - h / 2)
    sy = cy + sa * (xx - w / 2) + ca * (yy - h / 2)
    # Mirror-wrap so large or rotated crops never run out of image.
    sx = np.abs(((sx / (pw - 1)) + 1) % 2 - 1) * (pw - 1)
    sy = np.abs(((sy / (ph - 1)) + 1) % 2 - 1) * (ph - 1)
    tex = bilinear(img, sy, sx)
    if rng.random() < 0.5:
        tex = tex[:, :, rng.permutation(3)]
    return tex


def procedural_texture(rng, h, w):
    kind = rng.choice(["noise", "stripes", "checker", "gradient"], p=[0.65, 0.15, 0.12, 0.08])
    c0, c1 = rng.random(3).astype(np.float32), rng.random(3).astype(np.float32)
    if kind == "noise":
        t = np.zeros((h, w, 1), np.float32)
        for octave in range(rng.integers(2, 5)):
            t += smooth_noise(rng, h, w, rng.uniform(2, 40) / (1.7 ** octave)) * (0.6 ** octave)
        a = 1 / (1 + np.exp(-2.0 * t))
    else:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ang = rng.uniform(0, math.pi)
        period = rng.uniform(3, 40)
        proj = (xx * math.cos(ang) + yy * math.sin(ang)) / period
        if kind == "stripes":
            a = 0.5 + 0.5 * np.sin(2 * math.pi * proj)
        elif kind == "checker":
            proj2 = (-xx * math.sin(ang) + yy * math.cos(ang)) / period
            a = ((np.floor(proj) + np.floor(proj2)) % 2).astype(np.float32)
        else:
            a = (proj - proj.min()) / max(1e-6, proj.max() - proj.min())
        a = a[:, :, None]
    return c0 * (1 - a) + c1 * a


def flat_texture(rng, h, w):
    """Textureless: one colour with faint low-frequency shading."""
    colour = rng.random(3).astype(np.float32)
    shade = 1 + 0.03 * smooth_noise(rng, h, w, rng.uniform(20, 80))
    return colour * shade


def texture(rng, h, w, difficulty, photo_share=0.65):
    r = rng.random()
    if r < photo_share:
        tex = photo_texture(rng, h, w)
    elif r < 0.94 - 0.04 * difficulty:
        tex = procedural_texture(rng, h, w)
    else:
        tex = flat_texture(rng, h, w)
    contrast = rng.uniform(0.5, 1.2)
    return np.clip((tex - 0.5) * contrast + 0.5 + rng.uniform(-0.15, 0.15), 0, 1).astype(np.float32)


def shape_mask(rng, h, w, cy, cx, radius):
    """A random object outline as a float {0, 1} mask over (h, w)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dy, dx = yy - cy, xx - cx
    kind = rng.choice(["ellipse", "polygon", "star", "rect", "blob"])
    ang = rng.uniform(0, math.pi)
    ry = radius * rng.uniform(0.3, 1.0)
    ca, sa = math.cos(ang), math.sin(ang)
    u, v = dx * ca + dy * sa, -dx * sa + dy * ca
    if kind == "ellipse":
        m = (u / radius) ** 2 + (v / ry) ** 2 <= 1
    elif kind == "rect":
        m = (np.abs(u) <= radius) & (np.abs(v) <= ry)
    elif kind in ("polygon", "star"):
        n = rng.integers(3, 9)
        theta = np.arctan2(dy, dx)
        r = np.hypot(dx, dy)
        verts = np.sort(rng.uniform(0, 2 * math.pi, n))
        radii = radius * rng.uniform(0.5 if kind == "polygon" else 0.25, 1.0, n)
        # Radius of the outline at each angle: linear between vertices.
        t = np.concatenate([verts, verts[:1] + 2 * math.pi])
        rr = np.concatenate([radii, radii[:1]])
        if kind == "star":
            mid = (t[:-1] + t[1:]) / 2
            t = np.sort(np.concatenate([t, mid]))
            rr = np.interp(t, np.concatenate([verts, verts[:1] + 2 * math.pi]), np.concatenate([radii, radii[:1]]))
            rr[1::2] *= 0.4
        outline = np.interp(np.mod(theta - t[0], 2 * math.pi) + t[0], t, rr)
        m = r <= outline
    else:
        noise = smooth_noise(rng, h, w, max(4.0, radius / 2))[:, :, 0]
        falloff = 1 - np.hypot(u / radius, v / ry)
        m = noise * 0.5 + falloff * 1.5 > 0.3
    return m.astype(np.float32)


class Layer:
    """One surface: disparity d(u, y) = d0 + gx (u - cu) + gy (y - cy) + bump(u, y)."""

    def __init__(self, d0, gx, gy, cu, cy, tex, mask=None, bump=None):
        self.d0, self.gx, self.gy, self.cu, self.cy = d0, gx, gy, cu, cy
        self.tex, self.mask, self.bump = tex, mask, bump

    def disparity(self, u, y):
        d = self.d0 + self.gx * (u - self.cu) + self.gy * (y - self.cy)
        if self.bump is not None:
            d = d + bilinear(self.bump, y, u)[..., 0]
        return d

    def solve_u(self, xr, y):
        """Left coordinate u seen at right coordinate xr: u - d(u, y) = xr."""
        base = self.d0 - self.gx * self.cu + self.gy * (y - self.cy)
        u = (xr + base) / (1 - self.gx)
        if self.bump is not None:
            for _ in range(6):
                u = xr + self.disparity(u, y)
        return u

    def covers(self, u, y):
        if self.mask is None:
            return np.ones(u.shape, bool)
        h, w = self.mask.shape
        inside = (u >= 0) & (u <= w - 1)
        return inside & (bilinear(self.mask[:, :, None], y, u)[..., 0] >= 0.5)


def render(layers, h, w):
    """Z-buffer the layers into (colour, disparity) for both views."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out = {}
    for view in ("left", "right"):
        best_d = np.full((h, w), -np.inf, np.float32)
        colour = np.zeros((h, w, 3), np.float32)
        for layer in layers:
            u = xx if view == "left" else layer.solve_u(xx, yy)
            d = layer.disparity(u, yy)
            front = layer.covers(u, yy) & (d > best_d)
            if not front.any():
                continue
            best_d = np.where(front, d, best_d)
            colour[front] = bilinear(layer.tex, yy[front], u[front])
        out[view] = (colour, best_d)
    return out


def photometric(rng, img, strength):
    """Per-view gain, gamma, blur and sensor noise."""
    gain = rng.uniform(1 - 0.15 * strength, 1 + 0.15 * strength, 3).astype(np.float32)
    gamma = math.exp(rng.uniform(-0.2, 0.2) * strength)
    img = np.clip(img * gain, 0, 1) ** gamma
    if rng.random() < 0.5 * strength:
        img = ndimage.gaussian_filter(img, sigma=(rng.uniform(0.2, 0.9),) * 2 + (0,))
    img = img + rng.normal(0, rng.uniform(0, 0.02 * strength), img.shape).astype(np.float32)
    return np.clip(img, 0, 1)


def make_pair(seed, height, width, maxdisp=192, difficulty=1.0):
    """One stereo pair: dict with ``left``/``right`` (HxWx3 float32 in [0, 1]),
    ``disp`` (HxW float32 left disparity, px) and ``nonocc`` (HxW bool: the
    left pixel is visible in the right view)."""
    rng = np.random.default_rng(seed)
    h, w = height, width
    limit = min(maxdisp - 2.0, 0.8 * w)
    scene_max = limit * rng.uniform(0.15, 1.0) ** (1.5 - 0.5 * difficulty)
    # Texture domain: every right pixel maps to u in [0, w + scene_max + margin).
    dom_w = int(w + scene_max * 1.6 + 8)
    cu, cy = w / 2, h / 2

    bg_d = rng.uniform(0.5, 0.5 * scene_max)
    slope = 0.4 * scene_max / w
    bg_gx, bg_gy = rng.uniform(-slope, slope), rng.uniform(-slope, slope) * h / w
    bump = None
    if rng.random() < 0.5:
        bump = (smooth_noise(rng, h, dom_w, rng.uniform(30, 120)) * rng.uniform(0, 0.08) * scene_max).astype(np.float32)
    # Keep every disparity of the background positive over the whole domain.
    corners = [bg_gx * (u - cu) + bg_gy * (y - cy) for u in (0, dom_w) for y in (0, h)]
    lowest = min(corners) + (float(bump.min()) if bump is not None else 0.0)
    bg_d = max(bg_d, 0.5 - lowest)
    layers = [Layer(bg_d, bg_gx, bg_gy, cu, cy, texture(rng, h, dom_w, difficulty, photo_share=0.8), bump=bump)]

    n_obj = int(rng.integers(1, 4 + 14 * difficulty))
    for _ in range(n_obj):
        ocy, ocx = rng.uniform(-0.1 * h, 1.1 * h), rng.uniform(-0.1 * w, 1.1 * w)
        radius = min(h, w) * math.exp(rng.uniform(math.log(0.04), math.log(0.45)))
        base = max(0.5, float(layers[0].disparity(np.float32(ocx), np.float32(ocy))))
        d0 = max(base + 0.5, min(limit, base + rng.uniform(1.0, max(2.0, scene_max - base))))
        s = 0.3 * d0 / max(radius * 4, 1.0)
        gx = float(np.clip(rng.uniform(-s, s), -0.25, 0.25))
        gy = rng.uniform(-s, s)
        mask = shape_mask(rng, h, dom_w, ocy, ocx, radius)
        layers.append(Layer(d0, gx, gy, ocx, ocy, texture(rng, h, dom_w, difficulty), mask=mask))

    views = render(layers, h, w)
    left, disp = views["left"]
    right, right_d = views["right"]
    # Disparities are positive by construction; values >= maxdisp stay as they
    # are (the loss and the metrics mask them out).
    disp = disp.astype(np.float32)
    # Visible in the right view: its right position is inside the image and
    # the right view shows a surface at (about) the same disparity there.
    xr = np.arange(w, dtype=np.float32)[None, :] - disp
    xi = np.clip(np.round(xr).astype(np.int64), 0, w - 1)
    seen = right_d[np.arange(h)[:, None], xi]
    nonocc = (xr >= 0) & (np.abs(seen - disp) < 1.0)

    strength = 0.3 + 0.7 * difficulty
    common_gamma = math.exp(rng.uniform(-0.25, 0.25))
    left = photometric(rng, left ** common_gamma, 0.5 * strength)
    right = photometric(rng, right ** common_gamma, strength)
    return {"left": left, "right": right, "disp": disp, "nonocc": nonocc}


def write_pfm(path, disp):
    """Write a single-channel PFM (bottom-to-top rows, little endian)."""
    h, w = disp.shape
    with open(path, "wb") as f:
        f.write(f"Pf\n{w} {h}\n-1.0\n".encode())
        f.write(np.flipud(disp).astype("<f4").tobytes())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--count", type=int, default=4)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--difficulty", type=float, default=1.0)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    from PIL import Image

    os.makedirs(args.out, exist_ok=True)
    for i in range(args.count):
        s = make_pair(args.seed + i, args.height, args.width, difficulty=args.difficulty)
        for k in ("left", "right"):
            Image.fromarray((s[k] * 255 + 0.5).astype(np.uint8)).save(os.path.join(args.out, f"{i:03d}_{k}.png"))
        write_pfm(os.path.join(args.out, f"{i:03d}_disp.pfm"), s["disp"])
        vis = (s["disp"] / max(1.0, s["disp"].max()) * 255).astype(np.uint8)
        Image.fromarray(vis).save(os.path.join(args.out, f"{i:03d}_disp.png"))
        print(f"{i}: disparity {s['disp'].min():.1f}..{s['disp'].max():.1f}, non-occluded {s['nonocc'].mean() * 100:.0f} %")


if __name__ == "__main__":
    main()
