"""Pre-training data sources and how shapes are brought to the policy's scale.

A SOURCE string names one of:

* ``builtin`` (options: ``builtin:seed=7,n=512,clay=0.25``): the offline corpus of
  ``pinchbot.models.corpus``; a different seed gives different (held-out) shapes.
* a ShapeNet55 folder in the Point-BERT / Point-MAE layout: ``train.txt`` and ``test.txt`` list
  ``.npy`` clouds (8192 x 3, y up). The lists may sit in the folder or in ``ShapeNet-55/`` below it,
  the clouds beside the lists, in ``shapenet_pc/`` below the folder, or in ``../shapenet_pc``.
  ``--data`` reads the train list, ``--eval-data`` the test list.
* a folder of meshes (``.obj``, ``.ply``, ``.stl``, ``.off``, searched recursively), each sampled to
  4096 surface points; every mesh is used for training and for evaluation.

Folder options follow a colon: ``PATH:up=y,max=1000`` (``up``: the shape's up axis, ``y`` for
ShapeNet by default, ``z`` for meshes; ``max``: use at most this many shapes).

Scale (``place_on_stage``): each canonical shape is scaled to a physical largest extent drawn
uniformly in [5, 13] cm (clay states keep their own size, +-10 %), turned by a random yaw, set on the
stage (bottom at ``STAGE_TOP_Z_M``, centre at ``STAGE_CENTER_XY_M`` +- 5 mm) and normalised exactly
as the policy's input: ``(p - REFERENCE_CLOUD_CENTER_M) * REFERENCE_CLOUD_SCALE``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pinchbot.frames import REFERENCE_CLOUD_CENTER_M, REFERENCE_CLOUD_SCALE, STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.models.corpus import DENSE_POINTS, Shape, builtin_corpus, canonicalise, sample_mesh_surface

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off")
_OPTIONS = re.compile(r"^\w+=[^,:=]*(,\w+=[^,:=]*)*$")


def parse_source(spec: str) -> tuple[str, dict]:
    """``"builtin:seed=7"`` -> ``("builtin", {"seed": "7"})``; ``"/data/x"`` -> ``("/data/x", {})``."""
    head, sep, tail = spec.rpartition(":")
    if sep and _OPTIONS.match(tail):
        return head, dict(kv.split("=", 1) for kv in tail.split(","))
    return spec, {}


class ShapeSource:
    """An indexable set of canonical shapes; ``get(i) -> Shape``. ``describe`` says what it is."""

    def __init__(
        self, describe: str, shapes: list[Shape] | None = None, files: list[Path] | None = None, up: str = "y"
    ):
        self.describe = describe
        self._shapes = shapes
        self._files = files
        self._up = up

    def __len__(self) -> int:
        return len(self._shapes) if self._shapes is not None else len(self._files)

    def get(self, i: int) -> Shape:
        if self._shapes is not None:
            return self._shapes[i]
        path = self._files[i]
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as e:
            raise ValueError(f"{path}: not a readable .npy point cloud ({e})") from e
        _check_cloud(arr, path)
        try:
            return Shape(canonicalise(arr, self._up))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e


def _check_cloud(arr: np.ndarray, path: Path) -> None:
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 16:
        raise ValueError(f"{path}: expected a point cloud of shape (N >= 16, 3), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: the point cloud holds non-numeric or NaN/inf values")


def _options(opts: dict, allowed: tuple[str, ...], spec: str) -> None:
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise ValueError(f"data source {spec!r}: unknown option(s) {unknown}; allowed: {list(allowed)}")


def open_source(spec: str, split: str = "train") -> ShapeSource:
    """A SOURCE string (see the module docstring) -> ShapeSource. ``split`` is "train" or "test"."""
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    target, opts = parse_source(spec)
    if target == "builtin":
        _options(opts, ("seed", "n", "clay"), spec)
        seed, n, clay = int(opts.get("seed", 0)), int(opts.get("n", 512)), float(opts.get("clay", 0.25))
        return ShapeSource(f"builtin corpus (seed={seed}, n={n}, clay={clay})", builtin_corpus(n, seed, clay))
    _options(opts, ("up", "max"), spec)
    root = Path(target).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"data source {spec!r}: {root} is not a folder (and not 'builtin')")
    limit = int(opts["max"]) if "max" in opts else None
    lists = _shapenet_lists(root)
    if lists is not None:
        return _open_shapenet(root, lists, split, opts.get("up", "y"), limit)
    meshes = sorted(p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if meshes:
        return _open_meshes(root, meshes[:limit], opts.get("up", "z"))
    raise ValueError(
        f"data source {spec!r}: {root} holds neither train.txt/test.txt (ShapeNet55 layout) nor meshes "
        f"({', '.join(MESH_SUFFIXES)})"
    )


def _shapenet_lists(root: Path) -> Path | None:
    for folder in (root, root / "ShapeNet-55"):
        if (folder / "train.txt").exists() and (folder / "test.txt").exists():
            return folder
    return None


def _open_shapenet(root: Path, lists: Path, split: str, up: str, limit: int | None) -> ShapeSource:
    names = [line.strip() for line in (lists / f"{split}.txt").read_text().splitlines() if line.strip()]
    if not names:
        raise ValueError(f"{lists / f'{split}.txt'}: the list is empty")
    names = names[:limit]
    candidates = [lists, root / "shapenet_pc", root.parent / "shapenet_pc"]
    cloud_dir = next((c for c in candidates if (c / names[0]).exists()), None)
    if cloud_dir is None:
        raise FileNotFoundError(
            f"{lists / f'{split}.txt'} lists {names[0]!r}, found in none of {[str(c) for c in candidates]}"
        )
    files = [cloud_dir / n for n in names]
    for f in files:  # cheap header check now, so a bad file is named before training starts
        if not f.exists():
            raise FileNotFoundError(f"{f}: listed in {split}.txt but missing")
        try:
            arr = np.load(f, mmap_mode="r", allow_pickle=False)
        except Exception as e:
            raise ValueError(f"{f}: not a readable .npy point cloud ({e})") from e
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"{f}: expected a point cloud of shape (N, 3), got shape {arr.shape}")
    return ShapeSource(
        f"ShapeNet55 {split} split at {cloud_dir} ({len(files)} clouds, up={up})", files=files, up=up
    )


def _open_meshes(root: Path, meshes: list[Path], up: str) -> ShapeSource:
    import open3d as o3d

    shapes = []
    for i, path in enumerate(meshes):
        mesh = o3d.io.read_triangle_mesh(str(path))
        verts, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles)
        if len(faces) == 0 or len(verts) < 3:
            raise ValueError(
                f"{path}: could not read a triangle mesh from it (no triangles); is the file corrupt?"
            )
        if not np.all(np.isfinite(verts)):
            raise ValueError(f"{path}: the mesh has NaN/inf vertices")
        try:
            pts = sample_mesh_surface(verts, faces, DENSE_POINTS, np.random.default_rng([i, 31]))
            shapes.append(Shape(canonicalise(pts, up)))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e
    return ShapeSource(f"mesh folder {root} ({len(shapes)} meshes, up={up})", shapes=shapes)


def place_on_stage(
    shape: Shape, n_points: int, rng: np.random.Generator, size_range_m: tuple[float, float] = (0.05, 0.13)
) -> np.ndarray:
    """A canonical shape -> normalised policy-input cloud (n_points, 3) float32 (see the module docstring)."""
    pts = shape.points
    pick = rng.choice(len(pts), size=n_points, replace=len(pts) < n_points)
    p = pts[pick].astype(np.float64)
    size = shape.size_m * rng.uniform(0.9, 1.1) if shape.size_m is not None else rng.uniform(*size_range_m)
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    p = p * size
    p[:, :2] = p[:, :2] @ np.array([[c, s], [-s, c]])
    p[:, 0] += STAGE_CENTER_XY_M[0] + rng.uniform(-0.005, 0.005)
    p[:, 1] += STAGE_CENTER_XY_M[1] + rng.uniform(-0.005, 0.005)
    p[:, 2] += STAGE_TOP_Z_M
    return ((p - np.asarray(REFERENCE_CLOUD_CENTER_M)) * REFERENCE_CLOUD_SCALE).astype(np.float32)


def sample_batch(
    source: ShapeSource,
    batch_size: int,
    n_points: int,
    rng: np.random.Generator,
    size_range_m: tuple[float, float] = (0.05, 0.13),
) -> np.ndarray:
    """A random training batch (batch_size, n_points, 3) float32, normalised."""
    idx = rng.integers(len(source), size=batch_size)
    return np.stack([place_on_stage(source.get(int(i)), n_points, rng, size_range_m) for i in idx])


def fixed_eval_set(
    source: ShapeSource,
    n_shapes: int,
    n_points: int,
    seed: int = 12345,
    size_range_m: tuple[float, float] = (0.05, 0.13),
) -> np.ndarray:
    """A deterministic held-out set (min(n_shapes, len), n_points, 3) float32, normalised."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(source))[:n_shapes]
    return np.stack([place_on_stage(source.get(int(i)), n_points, rng, size_range_m) for i in order])
