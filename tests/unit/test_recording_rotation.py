"""The recorder's file stays bounded: rotated at max_file_mb, keep_files kept, each file whole."""
import json

import numpy as np
from rerun.chunk import RrdReader

from services.recorder.rerun_log import FileRotation, RerunSink, SinkConfig, open_recording, rotated_path, shift_rotated


def _contents(path) -> tuple[int, list[str]]:
    """(rows of /x, static text documents) of one .rrd file."""
    rows, docs = 0, []
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == "/x" and not chunk.is_static:
            rows += batch.num_rows
        for name in batch.schema.names:
            if chunk.is_static and name.endswith(":text"):
                value = batch.column(name)[0].as_py()
                docs.append(value[0] if isinstance(value, list) else value)
    return rows, docs


def test_shift_keeps_the_newest_files(tmp_path):
    path = str(tmp_path / "rec.rrd")
    for name, text in ((path, "new"), (rotated_path(path, 1), "one"), (rotated_path(path, 2), "two")):
        open(name, "w").write(text)
    assert shift_rotated(path, keep=2) == [rotated_path(path, 2)]
    assert open(rotated_path(path, 1)).read() == "new" and open(rotated_path(path, 2)).read() == "one"
    assert not (tmp_path / "rec.rrd").exists() and rotated_path(path, 1).endswith("rec.1.rrd")
    open(path, "w").write("x")
    assert shift_rotated(path, keep=0) == [path] and sorted(p.name for p in tmp_path.iterdir()) == ["rec.1.rrd", "rec.2.rrd"]


def test_a_long_recording_rotates_and_every_kept_file_opens_on_its_own(tmp_path):
    path = tmp_path / "rec.rrd"
    cfg = SinkConfig(save_path=str(path), max_file_mb=0.05, keep_files=2, recording_id="rot")
    rec, _ = open_recording(cfg)
    sink = RerunSink(rec)
    rotation = FileRotation(rec, sink, cfg)
    sink.document("/robot", json.dumps({"profile": "ur5"}))
    logged, t = 0, 0.0
    while rotation.rotations < 4:
        n = 500
        sink.scalars("/x", t + np.arange(n) * 0.002, np.arange(logged, logged + n), np.ones((n, 6)))
        logged, t = logged + n, t + n * 0.002
        sink.flush()
        rotation.check()
        assert logged < 200_000, "never rotated"
    rec.flush()
    assert rotation.deleted == 2 and rotation.stats()["file_rotations"] == 4
    del rec, sink, rotation      # the last file sink closes
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["rec.1.rrd", "rec.2.rrd", "rec.rrd"]
    for p in tmp_path.iterdir():
        rows, docs = _contents(p)
        assert json.loads(docs[0]) == {"profile": "ur5"}, p.name   # the robot, in each file
        assert p.stat().st_size < 0.05e6 + 200_000, p.name          # the cap plus at most one flush
    rows_kept = sum(_contents(p)[0] for p in tmp_path.iterdir())
    assert 0 < rows_kept < logged                                    # the oldest rows went with their file
