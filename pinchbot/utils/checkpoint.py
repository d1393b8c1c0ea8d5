"""Checkpoints that never unpickle code: safetensors weights + a JSON config beside them.

``save_weights(path, tensors, meta)`` writes ``path`` (.safetensors) atomically; ``meta`` (a JSON-able
dict) is stored in the safetensors header. ``load_weights(path)`` refuses anything that is not a
safetensors file (e.g. a pickled ``torch.save``) with a sentence saying so.
Weight files verify themselves like the stores' chunks: every write records the file's size and SHA-256
in ``weights.json`` beside it, and every load checks them first, so a damaged file (truncated, a block
zeroed) is a ``DamagedWeightsError`` naming it, never other weights loaded without a word.
``save_state`` / ``load_state``: a nested training state (optimiser, schedule, EMA, RNG) in one safetensors
file, tensors as tensors and the rest as JSON. ``load_state_dict_checked(module, state, what)`` loads with
strict name and shape checks and lists
every mismatch.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from pinchbot.utils.io import atomic_write_bytes, atomic_write_json

WEIGHTS_MANIFEST = "weights.json"  # beside the weight files: {"format", "files": {name: [[bytes, sha256]]}}
WEIGHTS_FORMAT = "pinchbot-weights"


class DamagedWeightsError(ValueError):
    """A weight file differs from what was written (size or SHA-256 against its folder's manifest)."""


def _manifest_path(folder: Path) -> Path:
    return folder / WEIGHTS_MANIFEST


def read_weights_manifest(folder: str | Path) -> dict:
    """{file name: [[bytes, sha256], ...]} of a folder's ``weights.json`` ({} when it has none)."""
    path = _manifest_path(Path(folder))
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise DamagedWeightsError(f"{path}: the weights manifest is not valid JSON ({e})") from e
    files = doc.get("files") if isinstance(doc, dict) else None
    if doc.get("format") != WEIGHTS_FORMAT or not isinstance(files, dict):
        raise DamagedWeightsError(f"{path}: not a PinchBot weights manifest")
    return files


def _digest_file(path: Path) -> list:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return [path.stat().st_size, h.hexdigest()]


def _write_manifest(folder: Path, files: dict) -> None:
    atomic_write_json(_manifest_path(folder), {"format": WEIGHTS_FORMAT, "files": files})


def write_verified(path: str | Path, data: bytes) -> None:
    """Write a weight file atomically and record its size and SHA-256 in the folder's manifest.

    While the new file replaces an old one the manifest accepts both (a kill in between leaves either,
    each one verifiable); afterwards only the new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    files = read_weights_manifest(path.parent)
    new = [len(data), hashlib.sha256(data).hexdigest()]
    if path.exists():
        old = files.get(path.name) or [_digest_file(path)]
        files[path.name] = [old[-1], new]
        _write_manifest(path.parent, files)
    atomic_write_bytes(path, data)
    files[path.name] = [new]
    _write_manifest(path.parent, files)


def verify_weights(path: str | Path) -> None:
    """Check a weight file against its folder's manifest (size, then SHA-256); a file the manifest does not
    list (a copy, a run written before manifests) passes unchecked. DamagedWeightsError names the file."""
    path = Path(path)
    accepted = read_weights_manifest(path.parent).get(path.name)
    if not accepted:
        return
    size = path.stat().st_size
    if all(size != e[0] for e in accepted):
        raise DamagedWeightsError(
            f"{path}: damaged: it has {size} bytes, {WEIGHTS_MANIFEST} says {accepted[-1][0]} (written so by "
            "PinchBot); restore the file or train again"
        )
    digest = _digest_file(path)
    if all(digest != list(e) for e in accepted):
        raise DamagedWeightsError(
            f"{path}: damaged: its SHA-256 is {digest[1][:12]}..., {WEIGHTS_MANIFEST} says "
            f"{accepted[-1][1][:12]}... (its content changed since it was written); restore the file or "
            "train again"
        )


def copy_verified(src: str | Path, dst: str | Path) -> None:
    """Copy a run's file atomically; a weight file (``.safetensors``) is verified first and recorded in
    ``dst``'s manifest, so the copy verifies itself too."""
    src, dst = Path(src), Path(dst)
    if src.suffix != ".safetensors":
        atomic_write_bytes(dst, src.read_bytes())
        return
    verify_weights(src)
    write_verified(dst, src.read_bytes())


def save_weights(path: str | Path, tensors: dict, meta: dict | None = None) -> None:
    """Write ``tensors`` (and ``meta`` in the header) as a safetensors file, recorded in the manifest."""
    import torch
    from safetensors.torch import save

    clean = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items() if isinstance(v, torch.Tensor)}
    header = {"pinchbot_meta": json.dumps(meta or {})}
    write_verified(path, save(clean, metadata=header))


def load_weights(path: str | Path) -> tuple[dict, dict]:
    """-> (tensors on CPU, meta dict). Raises ValueError for pickles, corrupt files and files that differ
    from their manifest entry (``DamagedWeightsError``)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    verify_weights(path)
    with open(path, "rb") as f:
        head = f.read(9)
    # safetensors: an 8-byte little-endian header length, then the JSON header.
    header_len = int.from_bytes(head[:8], "little") if len(head) == 9 else -1
    is_safetensors = head[8:9] == b"{" and 0 < header_len < path.stat().st_size
    if not is_safetensors and (head[:2] == b"PK" or head[:1] == b"\x80"):
        raise ValueError(
            f"{path}: this is a pickled (torch.save) checkpoint; PinchBot only loads safetensors"
        )
    try:
        tensors = {}
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = json.loads((f.metadata() or {}).get("pinchbot_meta", "{}"))
            for key in f.keys():
                tensors[key] = f.get_tensor(key)
    except Exception as e:  # safetensors raises several types for corrupt files
        raise ValueError(f"{path}: not a valid safetensors file ({e})") from e
    return tensors, meta


def load_state_dict_checked(module, state: dict, what: str = "checkpoint") -> None:
    """``module.load_state_dict`` with every missing, unexpected or mis-shaped entry named."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in sorted(set(own) & set(state))
        if tuple(state[k].shape) != tuple(own[k].shape)
    ]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} (e.g. {missing[:5]})")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} (e.g. {unexpected[:5]})")
    if shapes:
        problems.append(f"shape mismatches {len(shapes)} (e.g. {shapes[:5]})")
    if problems:
        raise ValueError(f"{what} does not match the model: " + "; ".join(problems))
    module.load_state_dict(state, strict=True)


def save_state(path: str | Path, tree, meta: dict | None = None) -> None:
    """Write a nested training state (dicts / lists / tuples of tensors and plain numbers: optimiser,
    LR schedule, EMA, RNG states) as one safetensors file: the tensors as tensors, the rest as JSON in
    the header. Read back with :func:`load_state`; nothing is pickled either way."""
    tensors: dict = {}
    skeleton = _encode(tree, tensors)
    save_weights(path, tensors, {**(meta or {}), "state": skeleton})


def load_state(path: str | Path):
    """-> (the tree written by :func:`save_state`, its meta dict without the state)."""
    tensors, meta = load_weights(path)
    if "state" not in meta:
        raise ValueError(f"{path}: not a PinchBot training state (no 'state' in its header)")
    tree = _decode(meta.pop("state"), tensors, path)
    return tree, meta


def _encode(x, tensors: dict):
    import torch

    if isinstance(x, torch.Tensor):
        key = f"t{len(tensors)}"
        tensors[key] = x.detach().clone()
        return {"__tensor__": key}
    if isinstance(x, dict):
        if not all(isinstance(k, (str, int)) for k in x):
            raise TypeError(f"state keys must be str or int, got {[type(k).__name__ for k in x]}")
        return {"__dict__": [[k, _encode(v, tensors)] for k, v in x.items()]}
    if isinstance(x, (list, tuple)):
        return {"__tuple__" if isinstance(x, tuple) else "__list__": [_encode(v, tensors) for v in x]}
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    raise TypeError(f"cannot store a {type(x).__name__} in a training state (tensors and plain values only)")


def _decode(x, tensors: dict, path):
    if isinstance(x, dict):
        if "__tensor__" in x:
            if x["__tensor__"] not in tensors:
                raise ValueError(f"{path}: the training state refers to a missing tensor {x['__tensor__']}")
            return tensors[x["__tensor__"]]
        if "__dict__" in x:
            return {k: _decode(v, tensors, path) for k, v in x["__dict__"]}
        if "__tuple__" in x:
            return tuple(_decode(v, tensors, path) for v in x["__tuple__"])
        if "__list__" in x:
            return [_decode(v, tensors, path) for v in x["__list__"]]
        raise ValueError(f"{path}: malformed training state")
    return x
