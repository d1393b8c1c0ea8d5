"""Checkpoints that never unpickle code: safetensors weights + a JSON config beside them.

``save_weights(path, tensors, meta)`` writes ``path`` (.safetensors) atomically; ``meta`` (a JSON-able
dict) is stored in the safetensors header. ``load_weights(path)`` refuses anything that is not a
safetensors file (e.g. a pickled ``torch.save``) with a sentence saying so.
``save_state`` / ``load_state``: a nested training state (optimiser, schedule, EMA, RNG) in one safetensors
file, tensors as tensors and the rest as JSON. ``load_state_dict_checked(module, state, what)`` loads with
strict name and shape checks and lists
every mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path

from pinchbot.utils.io import atomic_write_bytes


def save_weights(path: str | Path, tensors: dict, meta: dict | None = None) -> None:
    import torch
    from safetensors.torch import save

    clean = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items() if isinstance(v, torch.Tensor)}
    header = {"pinchbot_meta": json.dumps(meta or {})}
    atomic_write_bytes(path, save(clean, metadata=header))


def load_weights(path: str | Path) -> tuple[dict, dict]:
    """-> (tensors on CPU, meta dict). Raises ValueError for pickles and corrupt files."""
    from safetensors import safe_open

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint")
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
