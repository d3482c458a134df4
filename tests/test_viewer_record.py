"""Offline playback: .viser recording + standalone HTML, notebook display."""

import base64
import re

import msgspec
import numpy as np
import pytest
import zstandard

from leapbot_lite.config import ConfigError
from leapbot_lite.viewer.bench import synthetic_plan
from leapbot_lite.viewer.record import client_html_bytes, record_episode, show_recording
from tests.viewer_fixtures import synthetic_episode, toy_arm_model, toy_arm_signature, write_dataset

SIG = toy_arm_signature()


def decode_viser(raw: bytes) -> dict:
    """The msgpack payload of a .viser file (8-byte size, zstd(8-byte len, msgpack, buffers))."""
    inner = zstandard.ZstdDecompressor().decompress(
        raw[8:], max_output_size=int.from_bytes(raw[:8], "little"))
    n = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8:8 + n])


@pytest.fixture(scope="module")
def model():
    return toy_arm_model()


def test_recording_holds_every_frame_and_the_page_embeds_it(tmp_path, model):
    T = 30
    ep = synthetic_episode(model, steps=T)
    out = record_episode(ep, tmp_path / "rec.html", synthetic_plan(ep), model=model, signature=SIG)
    assert out == tmp_path / "rec.html"
    raw = (tmp_path / "rec.viser").read_bytes()
    rec = decode_viser(raw)
    assert rec["durationSeconds"] == pytest.approx(T / 10)        # control_hz = 10
    msgs = rec["messages"]
    names = {m.get("name") for _, m in msgs}
    for body in ("base", "link1", "link2", "link3", "cube"):
        assert f"/world/{body}" in names
    assert {"/cameras/third", "/cameras/wrist", "/info", "/overlay/plan/d0004"} <= names
    times = sorted({t for t, m in msgs if m["type"] == "SetOrientationMessage"
                    and m["name"] == "/world/link3"})
    np.testing.assert_allclose(times, np.arange(T) / 10, atol=1e-9)  # one pose per step
    assert not any(m["type"].startswith("Gui") for _, m in msgs)   # GUI is not recorded
    label = next(m for _, m in msgs if m.get("name") == "/info" and m["type"] == "LabelMessage")
    assert "pick up the red cube" in str(label) and "success" in str(label)
    page = out.read_text()
    embedded = re.search(r'window.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', page).group(1)
    assert decode_viser(base64.b64decode(embedded))["messages"] == msgs
    assert len(page) > client_html_bytes()


def test_images_can_be_left_out_and_dataset_episode_is_picked(tmp_path, model):
    d = write_dataset(tmp_path / "demos", model, n=2, steps=10)
    with_img = record_episode(d, tmp_path / "a.html", episode=1, model=model, signature=SIG)
    no_img = record_episode(d, tmp_path / "b.html", episode=1, model=model, signature=SIG,
                            images=False)
    a = decode_viser(with_img.with_suffix(".viser").read_bytes())
    b = decode_viser(no_img.with_suffix(".viser").read_bytes())
    assert any(m.get("name") == "/cameras/wrist" for _, m in a["messages"])
    assert not any(m.get("name") == "/cameras/wrist" for _, m in b["messages"])
    assert "put fruit 1 in the bowl" in str(a["messages"])
    size = {p: p.with_suffix(".viser").stat().st_size for p in (with_img, no_img)}
    assert size[no_img] < size[with_img]


def test_bad_recording_inputs(tmp_path, model):
    ep = synthetic_episode(model, steps=4)
    with pytest.raises(ConfigError, match="out_html"):
        record_episode(ep, tmp_path / "rec.viser", model=model, signature=SIG)
    with pytest.raises(ConfigError, match="model_signature"):
        record_episode(ep, tmp_path / "rec.html", model=model, signature="another")
    assert not (tmp_path / "rec.html").exists()


def test_show_recording_returns_inline_html(tmp_path, model):
    ep = synthetic_episode(model, steps=4)
    out = record_episode(ep, tmp_path / "rec.html", model=model, signature=SIG)
    obj = show_recording(out, height=300)
    html = obj.data
    assert html.startswith("<div><iframe srcdoc=") and 'height="300"' in html
    assert "__VISER_EMBED_DATA__" in html and "<script" not in html  # escaped into srcdoc
    with pytest.raises(ConfigError, match="path"):
        show_recording(tmp_path / "missing.html")
