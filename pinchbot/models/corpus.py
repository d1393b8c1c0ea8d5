"""Built-in offline pre-training corpus: procedural shapes (+ random clay states from the simulator).

No download needed. Every procedural shape is a triangle mesh sampled to a dense cloud, in the
*canonical frame* used by all pre-training sources: z up, bottom at z = 0, centred in xy, largest
extent (the diameter of the vertical bounding cylinder, or the height) = 1. ``pinchbot.models.sources``
later gives each shape a physical size (5-13 cm by default), a yaw, and a place on the stage.

Families (chosen uniformly): cylinders, frusta/cones, domes and ellipsoids, tori, boxes, bowls
(hollow, flared or straight walls), and pots/vases (hollow or solid, random smooth radius profile).
Half of the round shapes get a random low-frequency "lumpy" deformation, like hand-worked clay.

Clay states: when ``pinchbot.sim`` is importable, ``clay_fraction`` of the corpus are clay states
along scripted demonstrations (cylinder -> bowl), kept at their physical size (``Shape.size_m``).
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinchbot.frames import BOWL_DIAMETER_RANGE_M, CYLINDER_HEIGHT_RANGE_M
from pinchbot.sim import demonstrator
from pinchbot.utils.io import atomic_write_bytes

DENSE_POINTS = 4096


@dataclass
class Shape:
    """A dense cloud (K, 3) float32 in the canonical frame; ``size_m`` is its own physical largest
    extent [m] when it has one (clay states), else None (a size is drawn when it is placed)."""

    points: np.ndarray
    size_m: float | None = None


def sample_mesh_surface(verts: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Area-uniform samples (n, 3) of a triangle mesh: verts (V, 3), faces (F, 3) int."""
    tri = verts[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("the mesh has no surface area (degenerate triangles)")
    choice = rng.choice(len(faces), size=n, p=area / total)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[choice]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def revolve(r: np.ndarray, z: np.ndarray, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution of the profile polyline (r_i, z_i) about the z axis -> (verts, faces)."""
    theta = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = np.stack(
        [
            r[:, None] * np.cos(theta)[None],
            r[:, None] * np.sin(theta)[None],
            np.broadcast_to(z[:, None], (len(r), segments)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    i = np.arange(len(r) - 1)[:, None] * segments
    j = np.arange(segments)[None]
    a, b = i + j, i + (j + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return verts, faces


def _smooth_profile(rng: np.random.Generator, n: int, amplitude: float) -> np.ndarray:
    """A smooth random positive factor over t in [0, 1] (n samples), 1 +- amplitude."""
    t = np.linspace(0, 1, n)
    f = np.ones(n)
    for k in range(1, 4):
        f += amplitude / k * rng.uniform(-1, 1) * np.sin(np.pi * k * t + rng.uniform(0, np.pi))
    return np.clip(f, 0.3, None)


def _hollow(r_out: np.ndarray, z_out: np.ndarray, wall: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Close an outer profile (base -> rim) into a hollow vessel with a wall and a floor."""
    r_in = np.clip(r_out[::-1] - wall, 0.02, None)
    z_in = np.clip(z_out[::-1], floor, None)
    r = np.concatenate([[0.0], r_out, r_in, [0.0]])
    z = np.concatenate([[0.0], z_out, z_in, [floor]])
    return r, z


def _family_mesh(family: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    u = rng.uniform
    if family == "cylinder":
        rad, h = u(0.3, 1.0), u(0.3, 1.5)
        return revolve(np.array([0, rad, rad, 0]), np.array([0, 0, h, h]))
    if family == "frustum":
        r0, r1, h = u(0.2, 1.0), u(0.0, 1.0), u(0.3, 1.5)
        return revolve(np.array([0, r0, r1, 0]), np.array([0, 0, h, h]))
    if family == "dome":
        a = np.linspace(u(-np.pi / 2, 0), np.pi / 2, 24)
        rad, squash = u(0.4, 1.0), u(0.4, 1.5)
        z = squash * rad * (np.sin(a) - np.sin(a[0]))
        return revolve(np.concatenate([[0], rad * np.cos(a)]), np.concatenate([[0], z]))
    if family == "torus":
        big, small = u(0.4, 0.8), u(0.1, 0.35)
        a = np.linspace(-np.pi / 2, 3 * np.pi / 2, 25)
        return revolve(big + small * np.cos(a), small + small * np.sin(a))
    if family == "box":
        sx, sy, sz = u(0.3, 1.0), u(0.3, 1.0), u(0.2, 1.0)
        v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (0, sz)], dtype=np.float64)
        f = np.array(
            [
                [0, 1, 3],
                [0, 3, 2],
                [4, 6, 7],
                [4, 7, 5],
                [0, 4, 5],
                [0, 5, 1],
                [2, 3, 7],
                [2, 7, 6],
                [0, 2, 6],
                [0, 6, 4],
                [1, 5, 7],
                [1, 7, 3],
            ]
        )
        return v, f
    t = np.linspace(0, 1, 24)
    if family == "bowl":
        base, rim, h = u(0.25, 0.6), u(0.6, 1.0), u(0.25, 0.8)
        curve = u(0.3, 2.5)  # <1 bulges outward early, >1 flares late
        r_out = base + (rim - base) * t**curve
        r, z = _hollow(r_out, h * t, wall=u(0.04, 0.15), floor=u(0.04, 0.15))
        return revolve(r, z)
    # pot / vase: random smooth profile, hollow or solid
    h = u(0.5, 1.5)
    r_out = u(0.3, 0.8) * _smooth_profile(rng, 24, u(0.1, 0.6))
    if rng.random() < 0.7:
        r, z = _hollow(r_out, h * t, wall=u(0.04, 0.12), floor=u(0.04, 0.12))
    else:
        r, z = np.concatenate([[0], r_out, [0]]), np.concatenate([[0], h * t, [h]])
    return revolve(r, z)


FAMILIES = ("cylinder", "frustum", "dome", "torus", "box", "bowl", "pot")


def canonicalise(points: np.ndarray, up: str = "z") -> np.ndarray:
    """Bring a cloud to the canonical frame (z up, bottom z = 0, xy-centred, largest extent 1).

    The extent is the larger of the height and the diameter of the vertical bounding cylinder.

    ``up="y"`` first turns a y-up shape (ShapeNet's convention) z-up. Raises ValueError for a
    cloud with no extent.
    """
    p = np.asarray(points, dtype=np.float64)
    if up == "y":
        p = np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)
    elif up != "z":
        raise ValueError(f"up axis must be 'y' or 'z', got {up!r}")
    lo, hi = p.min(0), p.max(0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    # The bounding cylinder's diameter, not the box's: a yaw must not change the size.
    extent = max(2.0 * np.linalg.norm(p[:, :2] - centre[:2], axis=1).max(), hi[2] - lo[2])
    if not extent > 0:
        raise ValueError("the shape has zero extent (all points coincide)")
    return ((p - centre) / extent).astype(np.float32)


def _lumpy(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random low-frequency radial deformation r *= 1 + sum_k a_k cos(k theta + phi_k) (1 + b z)."""
    theta = np.arctan2(points[:, 1], points[:, 0])
    factor = np.ones(len(points))
    for k in range(1, 5):
        factor += (
            rng.uniform(0, 0.08)
            * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
            * (1 + rng.uniform(-1, 1) * points[:, 2])
        )
    out = points.copy()
    out[:, :2] *= factor[:, None]
    return out


def procedural_shape(rng: np.random.Generator, dense_points: int = DENSE_POINTS) -> Shape:
    """One random procedural shape, canonical frame."""
    family = FAMILIES[rng.integers(len(FAMILIES))]
    verts, faces = _family_mesh(family, rng)
    pts = sample_mesh_surface(verts, faces, dense_points, rng)
    if family != "box":
        pts[:, :2] *= rng.uniform(0.75, 1.0, size=2)  # slightly oval
        if rng.random() < 0.5:
            pts = _lumpy(pts, rng)
    return Shape(canonicalise(pts))


def clay_shapes(n: int, seed: int, dense_points: int = DENSE_POINTS) -> list[Shape]:
    """``n`` clay states from the simulator: states along scripted demonstrations (random cylinder
    height 5-8 cm, bowl diameter 7-12 cm), from the cylinder to the finished bowl, at their own size.

    Empty (with a warning saying why) if the simulator fails. Cached on disk
    (``$PINCHBOT_CACHE_DIR``, default ``~/.cache/pinchbot``) keyed by the arguments and the simulator's
    source, because a demonstration takes seconds.
    """
    if n <= 0:
        return []
    cache = _cache_path(n, seed, dense_points, Path(demonstrator.__file__).parent)
    if cache.exists():
        with np.load(cache, allow_pickle=False) as z:
            return [Shape(p, float(s)) for p, s in zip(z["points"], z["sizes"])]
    rng = np.random.default_rng([seed, 7919])
    states: list[np.ndarray] = []
    try:
        while len(states) < 2 * n:
            ep = demonstrator.demonstrate(
                height_m=float(rng.uniform(*CYLINDER_HEIGHT_RANGE_M)),
                diameter_m=float(rng.uniform(*BOWL_DIAMETER_RANGE_M)),
                seed=int(rng.integers(2**31)),
                n_points=dense_points,
            )
            states.extend(np.asarray(c, dtype=np.float64) for c in ep.clouds)
    except Exception as e:  # the simulator is optional here; say why it was skipped
        warnings.warn(
            f"built-in corpus: skipped simulator clay states ({type(e).__name__}: {e})", stacklevel=2
        )
        return []
    pick = rng.choice(len(states), size=n, replace=False)
    out = [Shape(canonicalise(states[i]), float(np.max(states[i].max(0) - states[i].min(0)))) for i in pick]
    buf = io.BytesIO()
    np.savez(buf, points=np.stack([s.points for s in out]), sizes=np.array([s.size_m for s in out]))
    atomic_write_bytes(cache, buf.getvalue())
    return out


def _cache_path(n: int, seed: int, dense_points: int, sim_dir: Path) -> Path:
    digest = hashlib.sha1(f"{n}-{seed}-{dense_points}".encode())
    for f in sorted(sim_dir.glob("*.py")):
        digest.update(f.read_bytes())
    root = Path(os.environ.get("PINCHBOT_CACHE_DIR", Path.home() / ".cache" / "pinchbot"))
    return root / f"clay-states-{digest.hexdigest()[:16]}.npz"


def builtin_corpus(
    n_shapes: int = 512, seed: int = 0, clay_fraction: float = 0.25, dense_points: int = DENSE_POINTS
) -> list[Shape]:
    """``n_shapes`` shapes: ``clay_fraction`` clay states (if the simulator exists), the rest procedural.

    The same (n_shapes, seed, clay_fraction) always gives the same corpus; another seed gives other shapes.
    """
    if not 0.0 <= clay_fraction <= 1.0:
        raise ValueError(f"clay_fraction must be in [0, 1], got {clay_fraction}")
    shapes = (
        clay_shapes(int(round(n_shapes * clay_fraction)), seed, dense_points) if clay_fraction > 0 else []
    )
    rng = np.random.default_rng([seed, 104729])
    shapes += [procedural_shape(rng, dense_points) for _ in range(n_shapes - len(shapes))]
    return shapes
