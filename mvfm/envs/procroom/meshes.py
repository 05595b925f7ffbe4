"""Procedural low-poly meshes for every ProcRoom category, composed from trimesh primitives.

A model is a list of :class:`Part` (triangles, colour, material). Each builder returns a model in object
space: base on ``y = 0``, centred on the origin in x/z, front facing ``-z`` (towards the room when the object
stands against a wall at larger z). Builders take an ``rng`` for per-instance variation (size and colour) and
keep triangle counts small: the software rasteriser's cost grows with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

# Materials interpreted by the fragment shader (procedural patterns on top of the vertex colour).
PLAIN, WOOD, TILE, STRIPES, CARPET, METAL, SCREEN, GLASS = range(8)
SECTIONS = 10  # cylinder/cone sides


@dataclass
class Part:
    """Triangles (T, 3, 3) in object space with one colour and one material."""

    triangles: np.ndarray
    color: tuple[float, float, float]
    material: int = PLAIN


Model = list[Part]


def _tris(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.asarray(mesh.vertices, np.float32)[np.asarray(mesh.faces)]


def box(size, center, color, material=PLAIN) -> Part:
    """Axis-aligned box of ``size`` (x, y, z) whose centre is ``center``."""
    m = trimesh.creation.box(extents=size)
    m.apply_translation(center)
    return Part(_tris(m), tuple(color), material)


def cylinder(radius, height, base, color, material=PLAIN, sections=SECTIONS, axis="y") -> Part:
    """Cylinder standing on ``base`` (its bottom centre) along ``axis``."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        m.apply_translation([height / 2, 0, 0])
    elif axis == "z":
        m.apply_translation([0, 0, height / 2])
    else:
        m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
        m.apply_translation([0, height / 2, 0])
    m.apply_translation(base)
    return Part(_tris(m), tuple(color), material)


def frustum(r_bottom, r_top, height, base, color, material=PLAIN, sections=SECTIONS) -> Part:
    """Truncated cone standing on ``base``, open neither end (capped)."""
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    bottom = np.stack([r_bottom * np.cos(a), np.zeros_like(a), r_bottom * np.sin(a)], 1)
    top = np.stack([r_top * np.cos(a), np.full_like(a, height), r_top * np.sin(a)], 1)
    verts = np.vstack([bottom, top, [[0, 0, 0], [0, height, 0]]])
    faces = []
    n = sections
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    m = trimesh.Trimesh(verts, faces, process=False)
    m.apply_translation(base)
    return Part(_tris(m), tuple(color), material)


def sphere(radius, center, color, scale=(1.0, 1.0, 1.0), material=PLAIN, subdivisions=1) -> Part:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_scale(scale)
    m.apply_translation(center)
    return Part(_tris(m), tuple(color), material)


def torus(major, minor, center, color, axis="y", material=PLAIN) -> Part:
    m = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=12, minor_sections=6)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    m.apply_translation(center)
    return Part(_tris(m), tuple(color), material)


def _jitter(rng: np.random.Generator, color, amount=0.08):
    c = np.clip(np.asarray(color) + rng.uniform(-amount, amount, 3), 0, 1)
    return tuple(float(x) for x in c)


def _pick(rng: np.random.Generator, colors):
    return _jitter(rng, colors[rng.integers(len(colors))], 0.05)


# --------------------------------------------------------------------------------------------------
# Navigation targets
# --------------------------------------------------------------------------------------------------
def fridge(rng):
    w, h, d = rng.uniform(0.65, 0.8), rng.uniform(1.7, 1.9), 0.7
    body = _pick(rng, [(0.92, 0.92, 0.9), (0.75, 0.77, 0.8), (0.2, 0.2, 0.22)])
    split = h * rng.uniform(0.6, 0.7)
    return [
        box((w, h, d), (0, h / 2, 0), body, METAL),
        box((w * 0.96, 0.02, 0.01), (0, split, -d / 2 - 0.005), (0.1, 0.1, 0.1)),
        box((0.03, 0.35, 0.04), (w * 0.38, split + 0.3, -d / 2 - 0.02), (0.6, 0.6, 0.6), METAL),
        box((0.03, 0.3, 0.04), (w * 0.38, split - 0.25, -d / 2 - 0.02), (0.6, 0.6, 0.6), METAL),
    ]


def toaster(rng):
    w, h, d = 0.28, 0.19, 0.17
    c = _pick(rng, [(0.75, 0.75, 0.78), (0.8, 0.15, 0.12), (0.1, 0.1, 0.1), (0.9, 0.85, 0.7)])
    return [
        box((w, h, d), (0, h / 2, 0), c, METAL),
        box((w * 0.7, 0.01, 0.03), (0, h + 0.003, -0.035), (0.05, 0.05, 0.05)),
        box((w * 0.7, 0.01, 0.03), (0, h + 0.003, 0.035), (0.05, 0.05, 0.05)),
        box((0.02, 0.05, 0.02), (w / 2 + 0.01, h * 0.7, 0), (0.1, 0.1, 0.1)),
    ]


def microwave(rng):
    w, h, d = rng.uniform(0.45, 0.55), 0.3, 0.36
    c = _pick(rng, [(0.1, 0.1, 0.1), (0.9, 0.9, 0.9), (0.7, 0.7, 0.72)])
    return [
        box((w, h, d), (0, h / 2, 0), c, METAL),
        box((w * 0.62, h * 0.7, 0.01), (-w * 0.12, h / 2, -d / 2 - 0.005), (0.05, 0.07, 0.08), SCREEN),
        box((w * 0.18, h * 0.7, 0.01), (w * 0.36, h / 2, -d / 2 - 0.005), (0.3, 0.3, 0.32)),
    ]


def bottle(rng):
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.22, 0.3)
    c = _pick(rng, [(0.1, 0.45, 0.15), (0.45, 0.25, 0.08), (0.5, 0.75, 0.9)])
    return [
        cylinder(r, h * 0.7, (0, 0, 0), c, GLASS),
        frustum(r, r * 0.35, h * 0.12, (0, h * 0.7, 0), c, GLASS),
        cylinder(r * 0.35, h * 0.18, (0, h * 0.82, 0), c, GLASS),
        cylinder(r * 0.4, 0.015, (0, h, 0), (0.85, 0.7, 0.1)),
    ]


def coffee_maker(rng):
    c = _pick(rng, [(0.08, 0.08, 0.08), (0.75, 0.1, 0.1), (0.8, 0.8, 0.82)])
    return [
        box((0.22, 0.04, 0.26), (0, 0.02, 0), c),
        box((0.22, 0.34, 0.08), (0, 0.17, 0.09), c),
        box((0.22, 0.07, 0.26), (0, 0.335, 0), c),
        cylinder(0.07, 0.14, (0, 0.04, -0.03), (0.15, 0.1, 0.05), GLASS),
        box((0.03, 0.08, 0.03), (0.09, 0.12, -0.08), (0.05, 0.05, 0.05)),
    ]


def box_obj(rng):
    w, h, d = rng.uniform(0.25, 0.45), rng.uniform(0.18, 0.35), rng.uniform(0.25, 0.4)
    c = _jitter(rng, (0.72, 0.52, 0.3), 0.06)
    return [
        box((w, h, d), (0, h / 2, 0), c),
        box((0.06, 0.005, d + 0.002), (0, h + 0.002, 0), (0.85, 0.75, 0.5)),
    ]


def trash_can(rng):
    r, h = rng.uniform(0.14, 0.19), rng.uniform(0.35, 0.5)
    c = _pick(rng, [(0.25, 0.25, 0.27), (0.6, 0.62, 0.65), (0.15, 0.35, 0.7), (0.1, 0.1, 0.1)])
    return [
        frustum(r * 0.85, r, h, (0, 0, 0), c, METAL),
        cylinder(r * 1.05, 0.03, (0, h, 0), _jitter(rng, c, 0.1)),
        box((0.08, 0.02, 0.02), (0, h + 0.04, 0), (0.1, 0.1, 0.1)),
    ]


def bowl(rng):
    r = rng.uniform(0.08, 0.11)
    c = _pick(rng, [(0.95, 0.95, 0.92), (0.2, 0.35, 0.75), (0.8, 0.2, 0.15), (0.95, 0.8, 0.3)])
    return [frustum(r * 0.45, r, r * 0.6, (0, 0, 0), c), cylinder(r * 0.85, 0.006, (0, r * 0.55, 0), (0.3, 0.2, 0.1))]


def laptop(rng):
    w, d = rng.uniform(0.32, 0.38), rng.uniform(0.22, 0.26)
    c = _pick(rng, [(0.75, 0.76, 0.78), (0.12, 0.12, 0.13), (0.3, 0.3, 0.35)])
    screen = box((w, d, 0.012), (0, 0, 0), c, METAL)
    face = box((w * 0.9, d * 0.85, 0.004), (0, 0, -0.008), (0.15, 0.35, 0.75), SCREEN)
    rot = trimesh.transformations.rotation_matrix(np.deg2rad(-15), [1, 0, 0])
    parts = [box((w, 0.02, d), (0, 0.01, 0), c, METAL), box((w * 0.85, 0.003, d * 0.5), (0, 0.021, -0.02), (0.2, 0.2, 0.2))]
    for p in (screen, face):
        t = p.triangles.reshape(-1, 3)
        t = (t @ rot[:3, :3].T) + np.array([0, 0.02 + d / 2 * np.cos(np.deg2rad(15)), d / 2 + 0.02])
        parts.append(Part(t.reshape(-1, 3, 3).astype(np.float32), p.color, p.material))
    return parts


def pillow(rng):
    c = _pick(rng, [(0.85, 0.3, 0.3), (0.3, 0.5, 0.8), (0.95, 0.85, 0.4), (0.4, 0.7, 0.45), (0.9, 0.9, 0.85)])
    w = rng.uniform(0.38, 0.5)
    return [sphere(0.5, (0, 0.08, 0), c, scale=(w, 0.16, w * 0.75), material=CARPET)]


def tv(rng):
    w = rng.uniform(0.9, 1.3)
    h = w * 0.58
    return [
        box((0.3, 0.02, 0.2), (0, 0.01, 0), (0.1, 0.1, 0.1)),
        box((0.06, 0.12, 0.04), (0, 0.08, 0.02), (0.1, 0.1, 0.1)),
        box((w, h, 0.05), (0, 0.14 + h / 2, 0.02), (0.05, 0.05, 0.06)),
        box((w * 0.94, h * 0.9, 0.005), (0, 0.14 + h / 2, -0.006), (0.08, 0.12, 0.2), SCREEN),
    ]


def vase(rng):
    r, h = rng.uniform(0.06, 0.09), rng.uniform(0.22, 0.35)
    c = _pick(rng, [(0.2, 0.4, 0.7), (0.85, 0.85, 0.8), (0.6, 0.2, 0.2), (0.3, 0.6, 0.5)])
    return [
        frustum(r * 0.7, r, h * 0.55, (0, 0, 0), c, GLASS),
        frustum(r, r * 0.45, h * 0.3, (0, h * 0.55, 0), c, GLASS),
        frustum(r * 0.45, r * 0.7, h * 0.15, (0, h * 0.85, 0), c, GLASS),
    ]


def keychain(rng):
    c = _pick(rng, [(0.9, 0.75, 0.2), (0.75, 0.75, 0.78)])
    return [
        torus(0.03, 0.007, (0, 0.007, 0), c, axis="y", material=METAL),
        box((0.09, 0.01, 0.025), (0.075, 0.005, 0), c, METAL),
        box((0.04, 0.012, 0.03), (-0.05, 0.006, 0), _pick(rng, [(0.8, 0.1, 0.1), (0.1, 0.3, 0.8)])),
    ]


def lamp(rng, floor: bool = False):
    h = rng.uniform(1.4, 1.6) if floor else rng.uniform(0.4, 0.55)
    base_c = _pick(rng, [(0.15, 0.15, 0.15), (0.7, 0.6, 0.4), (0.8, 0.8, 0.8)])
    shade_c = _pick(rng, [(0.98, 0.92, 0.7), (0.95, 0.95, 0.95), (0.85, 0.7, 0.5)])
    rb = 0.16 if floor else 0.08
    shade_h = 0.3 if floor else 0.18
    return [
        cylinder(rb, 0.03, (0, 0, 0), base_c, METAL),
        cylinder(0.015, h - shade_h * 0.6, (0, 0.03, 0), base_c, METAL),
        frustum(rb * 1.5, rb * 0.9, shade_h, (0, h - shade_h, 0), shade_c),
    ]


def floor_lamp(rng):
    return lamp(rng, floor=True)


def ball(rng):
    r = rng.uniform(0.1, 0.13)
    c = _pick(rng, [(0.95, 0.45, 0.1), (0.85, 0.1, 0.1), (0.1, 0.4, 0.9), (0.95, 0.95, 0.95)])
    return [sphere(r, (0, r, 0), c, subdivisions=2), torus(r * 1.0, 0.006, (0, r, 0), (0.1, 0.1, 0.1), axis="x")]


def racket(rng):
    c = _pick(rng, [(0.1, 0.3, 0.8), (0.85, 0.1, 0.1), (0.1, 0.1, 0.1)])
    head = torus(0.5, 0.06, (0, 0, 0), c, axis="y", material=METAL)
    t = head.triangles.reshape(-1, 3) * np.array([0.22, 0.25, 0.3])
    head = Part((t + np.array([0, 0.02, 0.12])).reshape(-1, 3, 3).astype(np.float32), c, METAL)
    return [
        head,
        box((0.2, 0.004, 0.26), (0, 0.02, 0.12), (0.9, 0.9, 0.85), STRIPES),
        cylinder(0.016, 0.32, (0, 0.018, -0.42), (0.15, 0.15, 0.15), axis="z"),
    ]


def cellphone(rng):
    c = _pick(rng, [(0.05, 0.05, 0.05), (0.85, 0.85, 0.88), (0.2, 0.3, 0.6)])
    return [box((0.075, 0.012, 0.155), (0, 0.006, 0), c, METAL), box((0.065, 0.002, 0.135), (0, 0.013, 0), (0.1, 0.25, 0.55), SCREEN)]


def mug(rng):
    r, h = 0.045, rng.uniform(0.09, 0.11)
    c = _pick(rng, [(0.95, 0.95, 0.92), (0.8, 0.15, 0.15), (0.2, 0.4, 0.8), (0.2, 0.2, 0.2), (0.95, 0.8, 0.2)])
    return [
        cylinder(r, h, (0, 0, 0), c),
        cylinder(r * 0.85, 0.004, (0, h, 0), (0.25, 0.15, 0.05)),
        torus(0.03, 0.008, (r + 0.012, h * 0.5, 0), c, axis="z"),
    ]


def plant(rng, floor: bool = True):
    s = rng.uniform(1.0, 1.5) if floor else rng.uniform(0.45, 0.6)
    pot = _pick(rng, [(0.75, 0.38, 0.2), (0.9, 0.9, 0.88), (0.2, 0.2, 0.22)])
    leaf = _pick(rng, [(0.15, 0.55, 0.15), (0.25, 0.5, 0.2), (0.1, 0.4, 0.25)])
    return [
        frustum(0.11 * s, 0.15 * s, 0.25 * s, (0, 0, 0), pot),
        sphere(0.2 * s, (0, 0.42 * s, 0), leaf, scale=(1.0, 1.2, 1.0), material=CARPET),
        sphere(0.13 * s, (0.1 * s, 0.62 * s, 0.05 * s), _jitter(rng, leaf), material=CARPET),
    ]


def desk_plant(rng):
    return plant(rng, floor=False)


def book(rng):
    w, h, d = rng.uniform(0.14, 0.19), rng.uniform(0.03, 0.05), rng.uniform(0.2, 0.25)
    c = _pick(rng, [(0.7, 0.1, 0.1), (0.1, 0.3, 0.6), (0.1, 0.5, 0.2), (0.9, 0.7, 0.1), (0.4, 0.2, 0.5)])
    return [box((w, h, d), (0, h / 2, 0), c), box((w * 0.96, h * 0.8, 0.004), (0.004, h / 2, -d / 2 - 0.001), (0.95, 0.93, 0.85))]


def alarm_clock(rng):
    c = _pick(rng, [(0.85, 0.1, 0.1), (0.1, 0.1, 0.1), (0.2, 0.5, 0.85), (0.95, 0.95, 0.9)])
    return [
        cylinder(0.065, 0.05, (0, 0.07, 0.025), c, axis="z"),
        cylinder(0.055, 0.004, (0, 0.07, 0.021), (0.97, 0.97, 0.95), axis="z"),
        sphere(0.025, (-0.045, 0.135, 0.0), (0.8, 0.8, 0.3), material=METAL),
        sphere(0.025, (0.045, 0.135, 0.0), (0.8, 0.8, 0.3), material=METAL),
        box((0.08, 0.02, 0.04), (0, 0.01, 0), (0.2, 0.2, 0.2)),
    ]


def sink(rng):
    """A basin with a faucet; stands on a vanity cabinet top (base at the basin bottom)."""
    w = rng.uniform(0.45, 0.6)
    return [
        box((w, 0.14, 0.42), (0, 0.07, 0), (0.96, 0.96, 0.97)),
        box((w * 0.8, 0.01, 0.3), (0, 0.141, 0.01), (0.7, 0.75, 0.8), METAL),
        cylinder(0.015, 0.2, (0, 0.14, 0.18), (0.75, 0.75, 0.78), METAL),
        box((0.03, 0.03, 0.12), (0, 0.33, 0.13), (0.75, 0.75, 0.78), METAL),
    ]


def soap_bottle(rng):
    c = _pick(rng, [(0.3, 0.6, 0.9), (0.9, 0.5, 0.7), (0.5, 0.8, 0.4), (0.95, 0.9, 0.8)])
    return [
        box((0.07, 0.13, 0.05), (0, 0.065, 0), c, GLASS),
        cylinder(0.012, 0.04, (0, 0.13, 0), (0.95, 0.95, 0.95)),
        box((0.04, 0.012, 0.012), (0.015, 0.17, 0), (0.95, 0.95, 0.95)),
    ]


def toilet_paper(rng):
    return [cylinder(0.058, 0.11, (0, 0, 0), (0.97, 0.97, 0.95), CARPET), cylinder(0.022, 0.112, (0, 0, 0), (0.6, 0.45, 0.3))]


def towel(rng):
    c = _pick(rng, [(0.95, 0.95, 0.95), (0.3, 0.5, 0.85), (0.9, 0.5, 0.5), (0.5, 0.8, 0.6), (0.95, 0.85, 0.5)])
    w = rng.uniform(0.4, 0.6)
    return [box((w, 0.55, 0.04), (0, 0.275, 0), c, CARPET), box((w, 0.03, 0.045), (0, 0.08, 0), _jitter(rng, c, 0.2), CARPET)]


def toilet(rng):
    white = (0.96, 0.96, 0.97)
    return [
        frustum(0.14, 0.19, 0.38, (0, 0, -0.05), white),
        sphere(0.5, (0, 0.4, -0.08), (0.9, 0.9, 0.92), scale=(0.38, 0.05, 0.5)),
        box((0.42, 0.38, 0.18), (0, 0.55, 0.2), white),
        box((0.44, 0.03, 0.2), (0, 0.755, 0.2), (0.92, 0.92, 0.94)),
        box((0.05, 0.02, 0.02), (0.15, 0.68, 0.1), (0.7, 0.7, 0.72), METAL),
    ]


# --------------------------------------------------------------------------------------------------
# Furniture (structure of the room; surfaces carry the small objects)
# --------------------------------------------------------------------------------------------------
def counter(rng, length=1.8, depth=0.6, height=0.9, top=(0.3, 0.3, 0.32), body=(0.85, 0.85, 0.8)):
    parts = [
        box((length, height - 0.04, depth - 0.02), (0, (height - 0.04) / 2, 0.01), body, WOOD),
        box((length, 0.04, depth), (0, height - 0.02, 0), top, TILE),
    ]
    n_doors = max(1, int(length / 0.6))
    for i in range(n_doors):
        x = -length / 2 + (i + 0.5) * length / n_doors
        parts.append(box((0.1, 0.02, 0.02), (x, height - 0.2, -depth / 2 + 0.005), (0.55, 0.55, 0.55), METAL))
    return parts


def table(rng, w=1.2, d=0.8, h=0.75, color=(0.55, 0.35, 0.2)):
    t = 0.04
    parts = [box((w, t, d), (0, h - t / 2, 0), color, WOOD)]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(box((0.05, h - t, 0.05), (sx * (w / 2 - 0.06), (h - t) / 2, sz * (d / 2 - 0.06)), color, WOOD))
    return parts


def chair(rng, color=(0.5, 0.3, 0.18)):
    parts = [box((0.42, 0.04, 0.42), (0, 0.45, 0), color, WOOD), box((0.42, 0.45, 0.04), (0, 0.7, 0.19), color, WOOD)]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(box((0.04, 0.43, 0.04), (sx * 0.18, 0.215, sz * 0.18), color, WOOD))
    return parts


def sofa(rng, w=2.0, d=0.9, color=(0.35, 0.4, 0.55)):
    return [
        box((w, 0.4, d), (0, 0.2, 0), color, CARPET),
        box((w, 0.45, 0.2), (0, 0.6, d / 2 - 0.1), _jitter(rng, color, 0.03), CARPET),
        box((0.18, 0.25, d), (-w / 2 + 0.09, 0.52, 0), _jitter(rng, color, 0.03), CARPET),
        box((0.18, 0.25, d), (w / 2 - 0.09, 0.52, 0), _jitter(rng, color, 0.03), CARPET),
    ]


def tv_stand(rng, w=1.4, d=0.45, h=0.5, color=(0.2, 0.18, 0.16)):
    return [box((w, h, d), (0, h / 2, 0), color, WOOD), box((w * 0.9, 0.01, 0.01), (0, h * 0.5, -d / 2), (0.5, 0.5, 0.5))]


def shelf(rng, w=1.0, d=0.35, h=1.8, levels=(0.45, 0.95, 1.45), color=(0.6, 0.45, 0.3)):
    parts = [
        box((0.03, h, d), (-w / 2 + 0.015, h / 2, 0), color, WOOD),
        box((0.03, h, d), (w / 2 - 0.015, h / 2, 0), color, WOOD),
        box((w, h, 0.02), (0, h / 2, d / 2 - 0.01), _jitter(rng, color, 0.05), WOOD),
        box((w, 0.03, d), (0, 0.05, 0), color, WOOD),
        box((w, 0.03, d), (0, h - 0.015, 0), color, WOOD),
    ]
    for y in levels:
        parts.append(box((w, 0.03, d), (0, y - 0.015, 0), color, WOOD))
    return parts


def side_table(rng, s=0.5, h=0.55, color=(0.45, 0.3, 0.2)):
    return table(rng, s, s, h, color)


def bed(rng, w=1.5, length=2.0, color=(0.5, 0.35, 0.25), sheet=(0.9, 0.9, 0.95)):
    return [
        box((w, 0.3, length), (0, 0.15, 0), color, WOOD),
        box((w - 0.04, 0.22, length - 0.05), (0, 0.41, -0.01), sheet, CARPET),
        box((w, 0.9, 0.06), (0, 0.45, length / 2 - 0.03), color, WOOD),
        box((w - 0.1, 0.05, length * 0.55), (0, 0.545, -length * 0.2), _jitter(rng, (0.4, 0.5, 0.75), 0.2), CARPET),
    ]


def nightstand(rng, s=0.45, h=0.55, color=(0.5, 0.35, 0.22)):
    return [box((s, h, s), (0, h / 2, 0), color, WOOD), box((s * 0.8, 0.01, 0.01), (0, h * 0.7, -s / 2), (0.3, 0.3, 0.3))]


def desk(rng, w=1.2, d=0.6, h=0.75, color=(0.75, 0.7, 0.6)):
    return [
        box((w, 0.04, d), (0, h - 0.02, 0), color, WOOD),
        box((0.04, h - 0.04, d), (-w / 2 + 0.02, (h - 0.04) / 2, 0), color, WOOD),
        box((0.4, h - 0.04, d), (w / 2 - 0.2, (h - 0.04) / 2, 0), _jitter(rng, color, 0.05), WOOD),
    ]


def dresser(rng, w=1.0, d=0.5, h=0.9, color=(0.55, 0.4, 0.28)):
    parts = [box((w, h, d), (0, h / 2, 0), color, WOOD)]
    for i in range(3):
        parts.append(box((w * 0.9, 0.01, 0.01), (0, h * (i + 1) / 4, -d / 2), (0.25, 0.2, 0.15)))
    return parts


def bathtub(rng, length=1.6, w=0.75, h=0.55):
    return [
        box((length, h, w), (0, h / 2, 0), (0.95, 0.95, 0.96)),
        box((length - 0.12, 0.01, w - 0.12), (0, h + 0.001, 0), (0.75, 0.82, 0.9), GLASS),
    ]


def towel_rack(rng, w=0.7, h=1.1):
    c = (0.7, 0.7, 0.72)
    return [
        box((0.03, h, 0.03), (-w / 2, h / 2, 0), c, METAL),
        box((0.03, h, 0.03), (w / 2, h / 2, 0), c, METAL),
        box((w, 0.025, 0.025), (0, h, 0), c, METAL),
        box((w + 0.1, 0.02, 0.3), (0, 0.01, 0), c, METAL),
    ]


def cabinet(rng, w=0.8, d=0.5, h=0.8, color=(0.8, 0.78, 0.72), top=(0.9, 0.88, 0.85)):
    return [box((w, h - 0.03, d), (0, (h - 0.03) / 2, 0), color, WOOD), box((w + 0.02, 0.03, d + 0.02), (0, h - 0.015, 0), top, TILE)]


BUILDERS: dict[str, Callable[[np.random.Generator], Model]] = {
    "fridge": fridge, "toaster": toaster, "microwave": microwave, "bottle": bottle, "coffee maker": coffee_maker,
    "box": box_obj, "trash can": trash_can, "bowl": bowl, "laptop": laptop, "pillow": pillow, "tv": tv,
    "vase": vase, "keychain": keychain, "lamp": lamp, "ball": ball, "racket": racket, "cellphone": cellphone,
    "mug": mug, "plant": plant, "book": book, "alarm clock": alarm_clock, "sink": sink,
    "soap bottle": soap_bottle, "toilet paper": toilet_paper, "towel": towel, "toilet": toilet,
}
"""Builders for every navigation target (variants such as floor lamps are chosen by the floor plan)."""


def model_bounds(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Object-space (min, max) corners of a model."""
    pts = np.concatenate([p.triangles.reshape(-1, 3) for p in model])
    return pts.min(0), pts.max(0)
