"""Everything the project logs to Rerun goes through here: styles, the default blueprint, the sinks
(live viewer, .rrd file, both) and the sink adapter for the recorder's core. The entity paths and
names are in services/recorder/entities.py.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import shutil
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from services.recorder.entities import (  # noqa: F401  (re-exported)
    APP_ID, ERROR_LEAVES, GLOBAL_EVENTS, JOINT_COLORS, JOINTS, POSITION_LEAVES, SEQ_TIMELINE, SERIES_NAMES,
    TIMELINE, TORQUE_LEAVES, arm_path, body_path, events_path, signal_path, stats_path, world_path,
    wrench_arrow_path,
)
from shared import children
from shared.config import require
from shared.net import wait_port


def series_style(leaf: str, width: int) -> rr.SeriesLines:
    names = SERIES_NAMES.get(leaf) or tuple(f"{leaf} {j}" for j in JOINTS[:width])
    colors = [JOINT_COLORS[i % 6] for i in range(width)]
    return rr.SeriesLines(names=list(names)[:width], colors=colors, widths=[1.5] * width)


# --- blueprint ------------------------------------------------------------------------------------
def blueprint(sampler_id: str = "s0", arm: int = 0) -> rrb.Blueprint:
    """3D view of every sampler's arms; a grid of per-joint plots of one arm; events; time panel."""
    def joint_view(j: int, title: str, leaves) -> rrb.TimeSeriesView:
        mask = [i == j for i in range(6)]
        paths = [signal_path(sampler_id, arm, leaf) for leaf in leaves]
        return rrb.TimeSeriesView(
            name=f"{JOINTS[j]} {title}", origin=arm_path(sampler_id, arm), contents=paths,
            overrides={p: rr.SeriesLines(visible_series=mask) for p in paths})

    rows = [("position", POSITION_LEAVES), ("torque", TORQUE_LEAVES), ("error", ERROR_LEAVES)]
    grid = rrb.Grid(*[joint_view(j, title, leaves) for title, leaves in rows for j in range(6)],
                    grid_columns=6, name=f"{sampler_id}/arm{arm} per joint")
    left = rrb.Vertical(
        rrb.Spatial3DView(name="arms", origin="/", contents=["/**"]),  # 3D views skip the scalars
        rrb.TextLogView(name="events", origin="/", contents=["/events", "/*/events"]),
        row_shares=[3, 1])
    return rrb.Blueprint(rrb.Horizontal(left, grid, column_shares=[1, 2]),
                         rrb.TimePanel(expanded=True), collapse_panels=False)


# --- sinks ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SinkConfig:
    """Where a program's Rerun stream goes: an .rrd file, a viewer it serves, a viewer it joins."""
    SECTION = "rerun"
    save_path: str = field(default="", metadata={"help": "write the stream to this .rrd file ('' = no file)"})
    serve: bool = field(default=False, metadata={"help": "serve a gRPC server + web viewer (rerun CLI child)"})
    viewer_url: str = field(default="", metadata={"help": "stream to a running viewer/server, e.g. "
                                                          "rerun+http://127.0.0.1:9876/proxy"})
    bind_address: str = field(default="127.0.0.1", metadata={"help": "address the served viewer binds"})
    grpc_port: int = field(default=9876, metadata={"help": "gRPC port of the served viewer"})
    web_port: int = field(default=9090, metadata={"help": "HTTP port of the served web viewer"})
    recording_id: str = field(default="", metadata={"help": "recording id shared by processes ('' = new)"})
    max_file_mb: float = field(default=256.0, metadata={
        "help": "rotate the .rrd file at this size: FILE.rrd becomes FILE.1.rrd (0 = never)"})
    keep_files: int = field(default=3, metadata={
        "help": "rotated files kept beside FILE.rrd (FILE.1.rrd newest); older ones are deleted"})

    def __post_init__(self):
        require(0 <= self.grpc_port < 65536 and 0 <= self.web_port < 65536, "ports must be in 0..65535")
        require(self.max_file_mb >= 0 and np.isfinite(self.max_file_mb), f"max_file_mb must be >= 0, got {self.max_file_mb}")
        require(self.keep_files >= 0, f"keep_files must be >= 0, got {self.keep_files}")
        require(not self.viewer_url or self.viewer_url.startswith(("rerun://", "rerun+http://", "rerun+https://")),
                f"viewer_url must be a rerun:// or rerun+http(s):// URL, got {self.viewer_url!r}")

    @property
    def any(self) -> bool:
        return bool(self.save_path or self.serve or self.viewer_url)


def add_sink_args(parser: argparse.ArgumentParser) -> None:
    """The Rerun flags every program shares (as in Rerun's examples: --save / --serve / --connect)."""
    g = parser.add_argument_group("Rerun sinks")
    g.add_argument("--save", dest="save_path", default=None, metavar="FILE.rrd", help="write an .rrd file")
    g.add_argument("--serve", dest="serve", action="store_const", const=True, default=None,
                   help="serve a live gRPC server and web viewer (bound to --bind)")
    g.add_argument("--viewer-url", dest="viewer_url", default=None, metavar="URL",
                   help="stream to a running viewer (the Zenoh flags own --connect)")
    g.add_argument("--bind", dest="bind_address", default=None, help="bind address of --serve (default 127.0.0.1)")
    g.add_argument("--grpc-port", dest="grpc_port", type=int, default=None, help="gRPC port of --serve (9876)")
    g.add_argument("--web-port", dest="web_port", type=int, default=None, help="web viewer port of --serve (9090)")
    g.add_argument("--recording-id", dest="recording_id", default=None, help="shared recording id")
    g.add_argument("--max-file-mb", dest="max_file_mb", type=float, default=None,
                   help="rotate the --save file at this size (256; 0 = never)")
    g.add_argument("--keep-files", dest="keep_files", type=int, default=None,
                   help="rotated files kept (3): the disk used is at most (keep + 1) x max-file-mb")


def rerun_cli() -> list[str]:
    """The rerun binary itself. The `rerun` script on PATH is a Python wrapper that runs the binary
    as its child; stopping the wrapper would leave the binary running on its ports."""
    try:
        import rerun_cli as _cli
        exe = os.path.join(os.path.dirname(_cli.__file__), "rerun")
    except ImportError:
        exe = None
    if exe is None or not os.access(exe, os.X_OK):
        exe = shutil.which("rerun", path=str(__import__("pathlib").Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        raise RuntimeError("the rerun CLI (from rerun-sdk) is not installed")
    return [exe]


class ServedViewer:
    """A `rerun --serve-web` child bound to one address: the SDK's own serve_grpc/serve_web_viewer
    bind 0.0.0.0 in 0.41 (checked), the CLI takes --bind."""

    def __init__(self, bind_address: str, grpc_port: int, web_port: int, log: logging.Logger | None = None):
        cmd = rerun_cli() + ["--serve-web", "--bind", bind_address, "--port", str(grpc_port),
                             "--web-viewer-port", str(web_port)]
        self.proc = children.spawn(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        self.grpc_url = f"rerun+http://{bind_address}:{grpc_port}/proxy"
        self.web_url = f"http://{bind_address}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{bind_address}%3A{grpc_port}%2Fproxy"
        try:
            wait_port(grpc_port, host=bind_address)
        except BaseException:
            children.stop(self.proc)
            raise
        if log:
            log.info("live viewer: open %s (native: rerun --connect %s)", self.web_url, self.grpc_url)

    def close(self) -> None:
        children.stop(self.proc)


def _sinks(cfg: SinkConfig, served) -> list:
    sinks = [rr.FileSink(cfg.save_path)] if cfg.save_path else []
    if served is not None:
        sinks.append(rr.GrpcSink(served.grpc_url))
    if cfg.viewer_url:
        sinks.append(rr.GrpcSink(cfg.viewer_url))
    return sinks


def open_recording(cfg: SinkConfig, default_blueprint=None, log: logging.Logger | None = None,
                   app_id: str = APP_ID):
    """A RecordingStream with the sinks cfg asks for; returns (recording, ServedViewer | None)."""
    rec = rr.RecordingStream(app_id, recording_id=cfg.recording_id or str(uuid.uuid4()))
    served = ServedViewer(cfg.bind_address, cfg.grpc_port, cfg.web_port, log) if cfg.serve else None
    sinks = _sinks(cfg, served)
    if not sinks:
        raise ValueError("no Rerun sink: give --save FILE.rrd, --serve or --viewer-url URL")
    rec.set_sinks(*sinks, default_blueprint=default_blueprint)
    return rec, served


def rotated_path(path: str, n: int) -> str:
    """FILE.rrd's n-th rotated file, FILE.n.rrd (1 = the newest)."""
    stem, ext = os.path.splitext(path)
    return f"{stem}.{n}{ext or '.rrd'}"


def shift_rotated(path: str, keep: int) -> list[str]:
    """Make room for a new FILE.rrd: FILE.(keep).rrd is deleted, FILE.n.rrd becomes FILE.(n+1).rrd
    and FILE.rrd becomes FILE.1.rrd (keep 0: FILE.rrd is deleted). Returns the paths deleted."""
    deleted = []
    oldest = rotated_path(path, keep) if keep > 0 else path
    if os.path.exists(oldest):
        os.remove(oldest)
        deleted.append(oldest)
    for n in range(keep - 1, 0, -1):
        if os.path.exists(rotated_path(path, n)):
            os.replace(rotated_path(path, n), rotated_path(path, n + 1))
    if keep > 0 and os.path.exists(path):
        os.replace(path, rotated_path(path, 1))
    return deleted


class FileRotation:
    """Keeps a recording's --save file under max_file_mb: past it, the file is closed as
    FILE.1.rrd (older ones shifted, beyond keep_files deleted) and a new FILE.rrd is started with
    the recording's static data (blueprint, styles, robot, geometry) logged again, so each file
    opens on its own; all carry the same recording id, so the viewer merges those opened together.
    The disk used is at most (keep_files + 1) x max_file_mb, plus what one flush writes."""

    def __init__(self, rec: rr.RecordingStream, sink: "RerunSink", cfg: SinkConfig, served=None,
                 default_blueprint=None):
        self.rec, self.sink, self.cfg, self.served, self.blueprint = rec, sink, cfg, served, default_blueprint
        self.max_bytes = int(cfg.max_file_mb * 1e6)
        self.rotations = 0
        self.deleted = 0

    @property
    def enabled(self) -> bool:
        return bool(self.cfg.save_path) and self.max_bytes > 0

    def file_bytes(self) -> int:
        try:
            return os.path.getsize(self.cfg.save_path)
        except OSError:
            return 0

    def check(self) -> bool:
        """Rotate if the file is past its size (call after a flush); True when it rotated."""
        if not self.enabled or self.file_bytes() < self.max_bytes:
            return False
        self.rec.flush()
        # The old file sink still holds FILE.rrd open: renamed, it finishes writing into FILE.1.rrd.
        self.deleted += len(shift_rotated(self.cfg.save_path, self.cfg.keep_files))
        self.rec.set_sinks(*_sinks(self.cfg, self.served), default_blueprint=self.blueprint)
        self.sink.log_statics_again()
        self.rotations += 1
        return True

    def stats(self) -> dict:
        return {"file_rotations": self.rotations, "files_deleted": self.deleted, "file_bytes": self.file_bytes()}


# --- the recorder core's sink, on Rerun ------------------------------------------------------------
_LEVELS = {"info": rr.TextLogLevel.INFO, "warn": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR,
           "debug": rr.TextLogLevel.DEBUG}


class RerunSink:
    """What services/recorder/core.py flushes into (its Sink interface), written with send_columns."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self._styled = set()
        self._statics: dict[tuple[str, int], object] = {}   # (path, slot) -> archetype, for a new file

    def _static(self, path: str, arch, slot: int = 0) -> None:
        self._statics[(path, slot)] = arch
        self.rec.log(path, arch, static=True)

    def log_statics_again(self) -> None:
        """Everything logged statically so far, again (into a new file after a rotation)."""
        for (path, _), arch in self._statics.items():
            self.rec.log(path, arch, static=True)

    @staticmethod
    def _indexes(times_s, seqs):
        idx = [rr.TimeColumn(TIMELINE, duration=np.asarray(times_s, dtype=float))]
        if seqs is not None:
            idx.append(rr.TimeColumn(SEQ_TIMELINE, sequence=np.asarray(seqs, dtype=np.int64)))
        return idx

    def scalars(self, path: str, times_s, seqs, values) -> None:
        values = np.asarray(values, dtype=float)
        leaf = path.rsplit("/", 1)[-1]
        if path not in self._styled:
            self._styled.add(path)
            self._static(path, series_style(leaf, values.shape[1]))
        self.rec.send_columns(path, indexes=self._indexes(times_s, seqs),
                              columns=rr.Scalars.columns(scalars=values))

    def transforms(self, path: str, times_s, translations, quats_xyzw) -> None:
        self.rec.send_columns(path, indexes=self._indexes(times_s, None),
                              columns=rr.Transform3D.columns(translation=translations, quaternion=quats_xyzw))

    def arrows(self, path: str, times_s, origins, vectors) -> None:
        """origins, vectors: (N, K, 3): K arrows per row."""
        n, k, _ = np.shape(origins)
        cols = rr.Arrows3D.columns(origins=np.reshape(origins, (-1, 3)), vectors=np.reshape(vectors, (-1, 3)))
        self.rec.send_columns(path, indexes=self._indexes(times_s, None), columns=cols.partition([k] * n))

    def event(self, path: str, time_s: float, text: str, level: str = "info") -> None:
        self.rec.set_time(TIMELINE, duration=float(time_s))
        self.rec.log(path, rr.TextLog(text, level=_LEVELS.get(level, rr.TextLogLevel.INFO)))

    def static_transform(self, path: str, translation, quat_xyzw) -> None:
        self._static(path, rr.Transform3D(translation=translation, quaternion=quat_xyzw))

    def geometry(self, path: str, geom) -> None:
        """geom: a core.GeomSpec (shape, size, pos, quat_xyzw, rgba), logged once, statically."""
        color = [int(round(255 * c)) for c in geom.rgba]
        if geom.shape == "capsule":
            half, r = geom.size[1], geom.size[0]
            arch = rr.Capsules3D(lengths=[2 * half], radii=[r], translations=[[0, 0, -half]], colors=[color],
                                 fill_mode="solid")
        elif geom.shape == "cylinder":
            arch = rr.Cylinders3D(lengths=[2 * geom.size[1]], radii=[geom.size[0]], centers=[[0, 0, 0]],
                                  colors=[color], fill_mode="solid")
        elif geom.shape == "sphere":
            arch = rr.Ellipsoids3D(half_sizes=[[geom.size[0]] * 3], colors=[color], fill_mode="solid")
        elif geom.shape == "box":
            arch = rr.Boxes3D(half_sizes=[geom.size[:3]], colors=[color], fill_mode="solid")
        else:
            return
        self._static(path, rr.Transform3D(translation=geom.pos, quaternion=geom.quat_xyzw), 0)
        self._static(path, arch, 1)

    def document(self, path: str, text: str) -> None:
        self._static(path, rr.TextDocument(text, media_type=rr.MediaType.TEXT))

    def flush(self) -> None:
        self.rec.flush()
