"""Browser check of the rerun web viewer: headless Chromium opens it, takes a screenshot, and the PNG's
pixels say whether the 3D view shows the class-coloured points.

What it opens: the recordings given, served as `forksense view` serves them (rerun's gRPC proxy filled
with the files and the forksense layout, `rerun --serve-web` beside it, all on 127.0.0.1), or --url, a
viewer already served (e.g. the one `forksense demo --viewer web` printed). Chromium (Debian's
`chromium` package: `apt-get install chromium`) runs headless with SwiftShader, a throw-away profile,
and every host but 127.0.0.1 blocked (host resolver rules, a dead proxy); it is driven over its DevTools
socket (websocket-client, dev extra), waits --wait seconds for the viewer to load and render, and saves
the screenshot.

The check: in the 3D view's part of the layout (the left --scene-share of the width, below rerun's top
bar), the number of pixels near each obstacle or person class colour of forksense/contracts/classes.py
(the ground is drawn dimmed). A screenshot is taken every 10 s until at least --min-classes classes
cover --min-pixels pixels each (points drawn in their class colour) and the view is not one flat colour,
or --wait runs out. Prints one line per class and exits 0 / 1; not part of the test suite (it needs
Chromium).

    .venv/bin/python bench/check_viewer.py out/demo/recording.rrd --out /tmp/viewer.png
    .venv/bin/python bench/check_viewer.py --url 'http://127.0.0.1:9090/?url=...' --out /tmp/live.png
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

CHROMIUM_FLAGS = [
    "--headless=new",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",  # WebGL on SwiftShader without the deprecation fallback
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-default-apps",
    "--disable-renderer-backgrounding",  # the headless tab counts as hidden: rerun's frames would stall
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",  # nothing but loopback resolves
    "--proxy-server=127.0.0.1:9",  # and whatever would not resolve goes to a closed port
    "--proxy-bypass-list=127.0.0.1",
    "--remote-debugging-address=127.0.0.1",
    "--remote-debugging-port=0",  # the port it picks is in DevToolsActivePort in the profile
]
COLOR_TOLERANCE = 40  # per channel: SwiftShader's blending, antialiased point edges


def class_palette() -> dict[str, tuple[int, int, int]]:
    """Class name -> colour of the classes drawn in full colour: every class but the ground's (drawn
    small and dimmed, close to the viewer's greys) and the unlabelled."""
    from forksense.contracts.classes import CLASSES, SafetyRole

    return {c.name: tuple(c.color) for c in CLASSES if c.safety in (SafetyRole.OBSTACLE, SafetyRole.PERSON)}


def scene_region(rgb: np.ndarray, share: float, top_px: int = 60) -> np.ndarray:
    """The 3D view's part of a screenshot of the forksense layout: the left `share` of the width, the
    upper 60 % of the height, below rerun's top bar."""
    h, w = rgb.shape[:2]
    return rgb[top_px : int(h * 0.6), : int(w * share), :3]


def class_pixels(region: np.ndarray, palette: dict[str, tuple[int, int, int]]) -> dict[str, int]:
    """Pixels within COLOR_TOLERANCE (every channel) of each class colour."""
    px = region.reshape(-1, 3).astype(np.int16)
    return {
        name: int(np.all(np.abs(px - np.asarray(color, np.int16)) <= COLOR_TOLERANCE, axis=1).sum())
        for name, color in palette.items()
    }


def judge(rgb: np.ndarray, share: float, min_classes: int, min_pixels: int) -> tuple[bool, list[str]]:
    """(passed, report lines) of one screenshot."""
    region = scene_region(rgb, share)
    counts = class_pixels(region, class_palette())
    shown = sorted((n for n, c in counts.items() if c >= min_pixels), key=lambda n: -counts[n])
    flat = float(region.reshape(-1, 3).std(axis=0).max()) < 2.0
    lines = [f"{name:>12}: {counts[name]} px" for name in sorted(counts, key=lambda n: -counts[n])]
    lines.append(
        f"scene region {region.shape[1]} x {region.shape[0]} px, {len(shown)} classes with >= {min_pixels} px"
        f" ({', '.join(shown) or 'none'}){'; the view is one flat colour' if flat else ''}"
    )
    return len(shown) >= min_classes and not flat, lines


def devtools_port(profile: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> int:
    deadline = time.monotonic() + timeout_s
    marker = profile / "DevToolsActivePort"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"check_viewer: chromium exited at start with {proc.returncode}")
        if marker.is_file() and marker.read_text().strip():
            return int(marker.read_text().split()[0])
        time.sleep(0.2)
    raise SystemExit("check_viewer: chromium's DevTools socket did not appear")


class Page:
    """One tab of the browser over the DevTools protocol (synchronous, one call at a time)."""

    def __init__(self, port: int) -> None:
        import websocket

        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            tab = next(t for t in json.load(r) if t.get("type") == "page")
        self.ws = websocket.create_connection(tab["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        self.next_id = 0

    def call(self, method: str, **params: object) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise SystemExit(f"check_viewer: {method}: {msg['error']}")
                return msg.get("result", {})


def screenshot(
    url: str, png: Path, wait_s: float, size: tuple[int, int], done=None, every_s: float = 10.0
) -> None:
    """Open `url` in headless Chromium and save a PNG of the page: after `wait_s`, or as soon as
    `done(png)` is true of a screenshot taken every `every_s` (rerun's web viewer ingests a recording
    in the background, on a loaded box with SwiftShader at times for minutes; no event says done)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("check_viewer: chromium not found (apt-get install chromium)")
    profile = Path(tempfile.mkdtemp(prefix="fk-chromium-"))
    argv = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}"]
    proc = subprocess.Popen(
        [*argv, "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        page = Page(devtools_port(profile, proc))
        metrics = {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False}
        page.call("Emulation.setDeviceMetricsOverride", **metrics)
        page.call("Emulation.setFocusEmulationEnabled", enabled=True)
        page.call("Page.bringToFront")
        page.call("Page.navigate", url=url)
        png.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        while True:
            time.sleep(min(every_s, max(0.0, wait_s - (time.monotonic() - t0))) if done else wait_s)
            png.write_bytes(base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"]))
            elapsed = time.monotonic() - t0
            if done is None or elapsed >= wait_s or done(png):
                print(f"check_viewer: screenshot after {elapsed:.0f} s", flush=True)
                return
    finally:
        from services.launcher.viewer import stop_group

        stop_group(proc)
        shutil.rmtree(profile, ignore_errors=True)


def judge_png(png: Path, args: argparse.Namespace) -> tuple[bool, list[str]]:
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB"))
    return judge(rgb, args.scene_share, args.min_classes, args.min_pixels)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="*", type=Path, help=".rrd files to serve (or --url)")
    ap.add_argument("--url", help="a web viewer already served on 127.0.0.1 (e.g. the demo's)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fk_check_viewer.png"), help="the screenshot")
    ap.add_argument("--wait", type=float, default=240.0, help="longest wait for the points (default 240 s)")
    ap.add_argument("--fixed-wait", action="store_true", help="screenshot after --wait, not when they show")
    ap.add_argument("--size", default="1600x1000", help="window size (default 1600x1000)")
    ap.add_argument("--scene-share", type=float, default=0.55, help="3D view's share of the width")
    ap.add_argument("--min-classes", type=int, default=2)
    ap.add_argument("--min-pixels", type=int, default=150)
    ap.add_argument("--analyse", type=Path, metavar="PNG", help="no browser: judge an earlier screenshot")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    done = (lambda png: judge_png(png, args)[0]) if not args.fixed_wait else None
    if args.analyse:
        png = args.analyse
    elif args.url:
        png = args.out
        screenshot(args.url, png, args.wait, size, done)  # type: ignore[arg-type]
    elif args.recordings:
        from services.recorder.view import serve

        png = args.out
        with serve(list(args.recordings)) as (url, _, _):
            print(f"check_viewer: {url}", flush=True)
            screenshot(url, png, args.wait, size, done)  # type: ignore[arg-type]
    else:
        ap.error("give recordings, --url or --analyse")
    ok, lines = judge_png(png, args)
    print("\n".join(lines))
    verdict = "PASS" if ok else "FAIL"
    print(f"check_viewer: {verdict}: {png} (load {os.getloadavg()[0]:.1f})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
