import pickle

import pytest
import torch

from pinchbot.utils.checkpoint import load_state_dict_checked, load_weights, save_weights


def test_safetensors_load_whatever_their_header_length_starts_with(tmp_path):
    # The first byte of the header length is 0x80 (a pickle's first byte) for some lengths.
    seen_0x80 = False
    for pad in range(0, 300, 7):
        path = tmp_path / f"w{pad}.safetensors"
        save_weights(path, {"w": torch.arange(3.0)}, {"pad": "x" * pad})
        seen_0x80 |= path.read_bytes()[0] == 0x80
        tensors, meta = load_weights(path)
        assert torch.equal(tensors["w"], torch.arange(3.0)) and meta["pad"] == "x" * pad
    assert seen_0x80


def test_pickled_checkpoints_are_refused(tmp_path):
    zipped = tmp_path / "model.safetensors"
    torch.save({"w": torch.zeros(2)}, zipped)
    legacy = tmp_path / "legacy.safetensors"
    legacy.write_bytes(pickle.dumps({"w": 1}))
    for path in (zipped, legacy):
        with pytest.raises(ValueError, match="pickled"):
            load_weights(path)


def test_state_dict_mismatches_are_named():
    model = torch.nn.Linear(2, 3)
    state = {"weight": torch.zeros(3, 3), "extra": torch.zeros(1)}
    with pytest.raises(ValueError, match=r"missing 1.*bias.*unexpected 1.*extra.*shape mismatches 1.*weight"):
        load_state_dict_checked(model, state, "test checkpoint")
