"""Screenshot of our web viewer showing a recording, taken with headless Chromium (software WebGL).

    python -m lab.screenshot run.rrd docs/img/viewer.png [--timeout-s 90]

Starts `rerun --serve-web` for the file (bound to 127.0.0.1), drives Chromium over the DevTools
protocol, and keeps taking screenshots until one is drawn (enough pixel variance, and no longer
changing much) or the timeout passes. Needs Debian's `chromium` (apt-get install -y chromium).
"""
import argparse
import asyncio
import base64
import functools
import http.server
import io
import json
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np

from lab import add_other_config_args, config_or_exit
from services.recorder.rerun_log import rerun_cli
from shared import children
from shared.config import require
from shared.net import free_port, wait_port

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--no-first-run", "--disable-dev-shm-usage"]


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def image_stats(png: bytes) -> tuple[float, np.ndarray]:
    """(pixel standard deviation over all channels, small grey thumbnail) of a PNG."""
    from PIL import Image   # pillow: matplotlib's dependency, not one of ours

    img = Image.open(io.BytesIO(png)).convert("RGB")
    arr = np.asarray(img, dtype=float)
    thumb = np.asarray(img.convert("L").resize((64, 40)), dtype=float)
    return float(arr.std()), thumb


async def _cdp_screenshots(ws_url: str, url: str, timeout_s: float, min_std: float, log, out_png=None):
    import websockets   # optional (the dev extra)

    async with websockets.connect(ws_url, max_size=64 * 2 ** 20) as ws:
        ids = iter(range(1, 1 << 30))

        async def call(method, **params):
            i = next(ids)
            await ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == i:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})

        await call("Page.enable")
        await call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        best, prev_thumb, stable = None, None, 0
        while time.monotonic() < deadline:
            await asyncio.sleep(3.0)
            png = base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])
            std, thumb = image_stats(png)
            change = None if prev_thumb is None else float(np.abs(thumb - prev_thumb).mean())
            prev_thumb = thumb
            if log:
                log(f"screenshot: std {std:.1f}, change {change}")
            if best is None or std >= best[0]:
                best = (std, png)
            if out_png:  # the newest one, so a run cut short still leaves an image
                with open(out_png, "wb") as fh:
                    fh.write(png)
            if std >= min_std and change is not None and change < 2.0:
                stable += 1
                if stable >= 2:
                    return png, std
            else:
                stable = 0
        return best[1], best[0]


def screenshot_url(url: str, out_png: str, timeout_s: float = 90.0, width: int = 1600, height: int = 1000,
                   min_std: float = 20.0, log=print) -> float:
    """Load url in headless Chromium, write the drawn screenshot to out_png; return its pixel std."""
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("chromium not found: run the set-up (apt-get install -y chromium)")
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="ahl-chromium-") as profile:
        proc = children.spawn([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--remote-debugging-port={port}",
                               f"--window-size={width},{height}", "about:blank"],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_port(port, timeout_s=30.0)
            deadline = time.monotonic() + 30.0
            while True:
                pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5))
                pages = [p for p in pages if p.get("type") == "page"]
                if pages or time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            if not pages:
                raise RuntimeError("chromium opened no page")
            png, std = asyncio.run(_cdp_screenshots(pages[0]["webSocketDebuggerUrl"], url, timeout_s, min_std, log, out_png))
        finally:
            children.stop(proc, 10.0)   # the whole group: renderers still write into the profile
    with open(out_png, "wb") as fh:
        fh.write(png)
    return std


class ServedFile:
    """Our web viewer showing FILE.rrd: `rerun --serve-web` (127.0.0.1) hosts the viewer, and a small
    CORS-enabled HTTP server (127.0.0.1) serves the file, which the viewer loads by URL; .url opens it."""

    def __init__(self, rrd: str):
        rrd = Path(rrd).resolve()

        class Handler(http.server.SimpleHTTPRequestHandler):
            def end_headers(self):
                self.send_header("Access-Control-Allow-Origin", "*")
                super().end_headers()

            def log_message(self, *args):
                pass

        self.http = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(rrd.parent)))
        threading.Thread(target=self.http.serve_forever, daemon=True).start()
        file_port = self.http.server_address[1]
        self.grpc_port, self.web_port = free_port(), free_port()
        self.proc = children.spawn(rerun_cli() + ["--serve-web", "--bind", "127.0.0.1", "--port", str(self.grpc_port),
                                                  "--web-viewer-port", str(self.web_port)],
                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_port(self.web_port, timeout_s=30.0)
        except BaseException:
            self.close()
            raise
        self.url = f"http://localhost:{self.web_port}/?url=" + quote(f"http://localhost:{file_port}/{rrd.name}", safe="")

    def close(self) -> None:
        self.http.shutdown()
        children.stop(self.proc, 10.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass(frozen=True)
class ScreenshotConfig:
    """`ahl-screenshot`."""
    timeout_s: float = field(default=90.0, metadata={"help": "give up on a viewer that shows nothing after this"})
    width_px: int = field(default=1600, metadata={"help": "window width"})
    height_px: int = field(default=1000, metadata={"help": "window height"})

    def __post_init__(self):
        require(self.timeout_s > 0, f"timeout_s must be > 0, got {self.timeout_s}")
        require(self.width_px > 0 and self.height_px > 0, "width and height must be > 0")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="ahl-screenshot", description=__doc__.splitlines()[0])
    parser.add_argument("recording")
    parser.add_argument("out_png")
    parser.add_argument("--width", dest="width_px", metavar="WIDTH", type=int, default=ScreenshotConfig.width_px)
    parser.add_argument("--height", dest="height_px", metavar="HEIGHT", type=int, default=ScreenshotConfig.height_px)
    add_other_config_args(parser, ScreenshotConfig)
    args = parser.parse_args(argv)
    cfg = config_or_exit(parser, ScreenshotConfig, args)
    with ServedFile(args.recording) as served:
        std = screenshot_url(served.url, args.out_png, cfg.timeout_s, cfg.width_px, cfg.height_px)
    print(f"wrote {args.out_png} (pixel std {std:.1f})")


if __name__ == "__main__":
    main()
