"""Headless Chromium loads our web viewer for a recording; the screenshot is not blank."""
import logging

import numpy as np
import pytest

from services.recorder.core import RecorderConfig, RecorderCore
from lab.screenshot import ServedFile, find_chromium, image_stats, screenshot_url
from shared import codec
from shared.codec import Kind
from services.recorder.rerun_log import RerunSink, SinkConfig, blueprint, open_recording
from shared.service import Rejections

pytestmark = pytest.mark.integration


def write_recording(path):
    """Two seconds of one arm swinging, through the recorder's core and Rerun sink."""
    rec, _ = open_recording(SinkConfig(save_path=str(path)), blueprint("s0", 0))
    core = RecorderCore(RecorderConfig(pose_rate_hz=30), RerunSink(rec), Rejections(logging.getLogger("t")))
    for i in range(1000):
        t = 0.002 * i
        q = np.array([np.sin(t), -1.2 + 0.3 * np.sin(2 * t), 1.0, -1.5, 0.5, 0.0])[None]
        core.handle("s0", "state", codec.encode(Kind.STATE, i, t, q, q * 0, q * 10, np.zeros((1, 6))))
        core.handle("s0", "torque", codec.encode(Kind.TORQUE, i, t, q * 10))
        if i % 100 == 99:
            core.flush()
    core.flush()
    rec.flush()


def test_web_viewer_shows_a_recording(tmp_path):
    if find_chromium() is None:
        pytest.fail("chromium is missing: run the set-up script (.ci/run) or `apt-get install -y chromium`")
    rrd, png = tmp_path / "run.rrd", tmp_path / "viewer.png"
    write_recording(rrd)
    with ServedFile(rrd) as served:
        std = screenshot_url(served.url, str(png), timeout_s=240.0)
    assert png.stat().st_size > 5000
    std2, _ = image_stats(png.read_bytes())
    assert std == pytest.approx(std2) and std > 20.0, f"screenshot looks blank (pixel std {std:.1f})"
