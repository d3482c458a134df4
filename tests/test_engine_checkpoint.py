"""Checkpoints: atomic layout, retention, corrupt / foreign files, weight loading errors."""

import json

import pytest
import torch
from safetensors.torch import save_file
from torch import nn

from leapbot_lite.engine import TrainConfig, Trainer
from leapbot_lite.engine.checkpoint import (
    CheckpointError,
    list_checkpoints,
    load_checkpoint,
    load_model_weights,
    remove_temporaries,
    save_model_weights,
)
from leapbot_lite.engine.toy import RegressionDataset, ToyRegressor


def train(out, steps=6, ckpt_every=2, keep_last=2, hidden=8):
    torch.manual_seed(0)
    model = ToyRegressor(4, hidden, 0.0)
    tc = TrainConfig(steps=steps, batch_size=4, ckpt_every=ckpt_every, keep_last=keep_last)
    Trainer(model, RegressionDataset(16, 4, 0.0, 0), tc, out).fit(progress=False)
    return model


def test_layout_and_retention(tmp_path):
    train(tmp_path, steps=10, ckpt_every=2, keep_last=3)
    ckpts = list_checkpoints(tmp_path / "checkpoints")
    assert [p.name for p in ckpts] == ["step_00000006", "step_00000008", "step_00000010"]
    files = sorted(p.name for p in ckpts[-1].iterdir())
    assert files == ["meta.json", "model.safetensors", "state.pt"]
    # the training state loads with weights_only=True (no pickled code)
    state = torch.load(ckpts[-1] / "state.pt", weights_only=True)
    assert state["step"] == 10 and state["sampler"]["pos"] == (10 * 4) % 16
    assert load_checkpoint(ckpts[-1])["step"] == 10


def test_temporary_directories_are_never_listed_and_get_cleaned(tmp_path):
    train(tmp_path, steps=4)
    root = tmp_path / "checkpoints"
    tmp = root / ".step_00000006.999.tmp"
    tmp.mkdir()
    (tmp / "model.safetensors").write_bytes(b"half")
    assert [p.name for p in list_checkpoints(root)] == ["step_00000002", "step_00000004"]
    assert remove_temporaries(root) == [tmp] and not tmp.exists()


def _resume(out):
    torch.manual_seed(0)
    tc = TrainConfig(steps=6, batch_size=4, ckpt_every=2)
    return Trainer(ToyRegressor(4, 8, 0.0), RegressionDataset(16, 4, 0.0, 0), tc, out).fit(
        resume=True
    )


def test_corrupt_checkpoint_names_the_file(tmp_path):
    train(tmp_path)
    last = list_checkpoints(tmp_path / "checkpoints")[-1]
    data = bytearray((last / "model.safetensors").read_bytes())
    data[-3] ^= 0xFF  # flip bits inside a tensor: still parses, checksum catches it
    (last / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(
        CheckpointError, match=r"step_00000006/model\.safetensors: checksum mismatch"
    ):
        _resume(tmp_path)


def test_truncated_state_and_missing_meta_are_errors(tmp_path):
    train(tmp_path)
    last = list_checkpoints(tmp_path / "checkpoints")[-1]
    meta = json.loads((last / "meta.json").read_text())
    (last / "state.pt").write_bytes((last / "state.pt").read_bytes()[:100])
    meta["sha256"].pop("state.pt")  # even without the checksum, a torn file is caught
    (last / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"state\.pt: not loadable with weights_only=True"):
        load_checkpoint(last)
    (last / "meta.json").unlink()
    with pytest.raises(CheckpointError, match=r"meta\.json: expected .*, got no such file"):
        _resume(tmp_path)


def test_foreign_checkpoint_directory(tmp_path):
    root = tmp_path / "checkpoints" / "step_00000003"
    root.mkdir(parents=True)
    (root / "meta.json").write_text(json.dumps({"format": "someone-elses", "step": 3}))
    with pytest.raises(
        CheckpointError, match=r"meta\.json: format: expected 'leapbot-lite-checkpoint'"
    ):
        _resume(tmp_path)


def test_load_model_weights_round_trip_and_errors(tmp_path):
    model = train(tmp_path / "run")
    other = ToyRegressor(4, 8, 0.0)
    load_model_weights(other, tmp_path / "run")  # directory -> model.safetensors
    assert all(
        torch.equal(a, b) for a, b in zip(model.state_dict().values(), other.state_dict().values())
    )
    with pytest.raises(
        CheckpointError, match=r"net\.0\.weight: expected shape \(16, 4\), got \(8, 4\)"
    ):
        load_model_weights(ToyRegressor(4, 16, 0.0), tmp_path / "run" / "model.safetensors")
    with pytest.raises(CheckpointError, match="missing keys"):
        load_model_weights(nn.Sequential(nn.Linear(4, 8)), tmp_path / "run")
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(CheckpointError, match=r"foreign\.safetensors: format"):
        load_model_weights(other, foreign)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(
        CheckpointError, match=r"junk\.safetensors: not a readable safetensors file"
    ):
        load_model_weights(other, junk)
    with pytest.raises(CheckpointError, match="no such weights file"):
        load_model_weights(other, tmp_path / "nowhere.safetensors")


class Tied(nn.Module):
    """Embedding and output layer sharing one weight (tied weights)."""

    def __init__(self):
        super().__init__()
        self.emb = nn.Embedding(5, 3)
        self.head = nn.Linear(3, 5, bias=False)
        self.head.weight = self.emb.weight


def test_tied_weights_are_stored_once(tmp_path):
    a = Tied()
    save_model_weights(a, tmp_path / "t.safetensors")
    b = Tied()
    load_model_weights(b, tmp_path / "t.safetensors")
    assert torch.equal(b.emb.weight, a.emb.weight) and b.head.weight is b.emb.weight


def _header(path):
    blob = path.read_bytes()
    return json.loads(blob[8 : 8 + int.from_bytes(blob[:8], "little")])


def test_weights_files_are_byte_identical_with_sorted_metadata(tmp_path):
    torch.manual_seed(0)
    model = ToyRegressor(4, 8, 0.0)
    meta = {f"k{i}": str(i) for i in (7, 3, 9, 1, 5)}  # enough keys to expose hash-map order
    a = save_model_weights(model, tmp_path / "a.safetensors", **meta)
    b = save_model_weights(model, tmp_path / "b.safetensors", **meta)
    assert a.read_bytes() == b.read_bytes()
    keys = list(_header(a)["__metadata__"])
    assert keys == sorted(keys) and {"format", "version", "aliases"} <= set(keys)


def test_views_of_one_buffer_are_stored_by_offset(tmp_path):
    """Same storage, different offsets: two tensors; same offset, shape and stride: one alias."""
    from leapbot_lite.engine.checkpoint import WEIGHTS_FORMAT, load_tensors, save_tensors

    buf = torch.arange(6.0)
    save_tensors(tmp_path / "v.safetensors", {"a": buf[:3], "b": buf[3:], "c": buf[:3]},
                 WEIGHTS_FORMAT)
    header = _header(tmp_path / "v.safetensors")
    assert sorted(k for k in header if k != "__metadata__") == ["a", "b"]
    assert json.loads(header["__metadata__"]["aliases"]) == {"c": "a"}
    tensors, _ = load_tensors(tmp_path / "v.safetensors", WEIGHTS_FORMAT)
    assert tensors["a"].tolist() == [0, 1, 2] and tensors["b"].tolist() == [3, 4, 5]
    assert tensors["c"] is tensors["a"]


def test_a_file_with_an_aliases_entry_loads_tied_weights(tmp_path):
    """A weights file stored once with ``aliases`` metadata (the on-disk format) loads strict."""
    from safetensors.torch import save as safetensors_bytes

    w = torch.randn(5, 3)
    meta = {"format": "leapbot-lite-weights", "version": "1",
            "aliases": json.dumps({"head.weight": "emb.weight"})}
    (tmp_path / "old.safetensors").write_bytes(safetensors_bytes({"emb.weight": w}, meta))
    model = load_model_weights(Tied(), tmp_path / "old.safetensors")
    assert torch.equal(model.emb.weight, w) and model.head.weight is model.emb.weight
