"""Screenshot a running live view (``--view``) in a real Foxglove viewer, headless.

How docs/images/live-view.png was made (docs/live-view-screenshot.md). Nothing here is part
of the package; it needs Node.js/npm and Debian's chromium (``apt-get install chromium``).

The viewer is Foxglove Studio 1.48.0, the last open-source Foxglove Studio (MPL-2.0), whose
prebuilt web bundle npm carries as ``@foxglove/studio-base@1.48.0`` (``assets/index.js``, a
UMD bundle that needs the globals ``react``/``react-dom`` 17). This script, in a scratch
directory outside the repo:

1. ``npm pack``s studio-base 1.48.0, react and react-dom 17.0.2, and installs playwright-core
   (which drives ``/usr/bin/chromium``; it never downloads a browser);
2. changes one string in its copy of the bundle: the WebSocket subprotocol the client asks
   for, ``foxglove.websocket.v1`` → ``foxglove.sdk.v1``. foxglove-sdk 0.30's server accepts
   only ``foxglove.sdk.v1``/``foxglove.sdk.v1.1`` (its handshake answers 400 "Missing expected
   sec-websocket-protocol header" otherwise); Foxglove's stated position is that the two
   names are the same protocol, and Lichtblick made the same change
   (github.com/lichtblick-suite/lichtblick/pull/819);
3. writes a host page like Foxglove's studio-web WebRoot (an in-memory app configuration and
   layout storage holding one layout: a 3D panel with a URDF layer, a Plot of the weight and
   a Plot of the library), and serves it with Baxter's URDF and meshes (example-robot-data,
   ``package://`` rewritten to this server: Studio's web build does not resolve
   ``package://`` and 1.48 predates the ws-protocol's fetchAsset);
4. opens ``?ds=foxglove-websocket&ds.url=WS&layoutId=baxter-pour`` in headless chromium,
   waits, and saves the screenshot.

Usage (a live view must be running, e.g. ``baxter-pour learn ... --view 8765``)::

    python docs/tools/live_view_screenshot.py --ws ws://127.0.0.1:8765 \
        --out docs/images/live-view.png
"""

from __future__ import annotations

import argparse
import functools
import http.server
import json
import shutil
import subprocess
import sys
import tarfile
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

STUDIO = "@foxglove/studio-base@1.48.0"
REACT = ("react@17.0.2", "react-dom@17.0.2")
OLD_SUBPROTOCOL = 'FoxgloveClient.SUPPORTED_SUBPROTOCOL = "foxglove.websocket.v1";'
NEW_SUBPROTOCOL = 'FoxgloveClient.SUPPORTED_SUBPROTOCOL = "foxglove.sdk.v1";'
ERD_SHARE = Path("share")  # example-robot-data lives under <cmeel.prefix>/share
URDF_IN_ERD = Path("example-robot-data/robots/baxter_description/urdf/baxter.urdf")

INDEX_HTML = """<!doctype html>
<html><head><meta charset="utf-8"><title>baxter-pour live view</title>
<style>html,body,#root{margin:0;height:100%;width:100%;}</style></head>
<body><div id="root"></div>
<script src="react.production.min.js"></script>
<script src="react-dom.production.min.js"></script>
<script>window.react = window.React; window["react-dom"] = window.ReactDOM;</script>
<script src="studio/index.js"></script>
<script src="main.js"></script>
</body></html>
"""

# After foxglove/studio packages/studio-web/src/WebRoot.tsx (v1.48): App from studio-base with
# an app configuration, a layout storage and the Foxglove WebSocket data source.
MAIN_JS = """(async () => {
  const S = window;
  const values = new Map();
  const appConfiguration = {
    get: (k) => values.get(k), set: async (k, v) => { values.set(k, v); },
    addChangeListener: () => {}, removeChangeListener: () => {},
  };
  const src = new URLSearchParams(window.location.search).get("layout") ?? "layout.json";
  const data = await (await fetch(src)).json();
  const now = new Date().toISOString();
  const layouts = new Map([["baxter-pour", {
    id: "baxter-pour", name: "baxter-pour", permission: "CREATOR_WRITE",
    baseline: { data, savedAt: now }, working: undefined, syncInfo: undefined }]]);
  const layoutStorage = {
    list: async () => Array.from(layouts.values()),
    get: async (_ns, id) => layouts.get(id),
    put: async (_ns, l) => { layouts.set(l.id, l); return l; },
    delete: async (_ns, id) => { layouts.delete(id); },
    importLayouts: async () => {},
  };
  await S.initI18n();
  ReactDOM.render(React.createElement(S.App, {
    deepLinks: [window.location.href], appConfiguration, layoutStorage, extensionLoaders: [],
    dataSources: [new S.FoxgloveWebSocketDataSourceFactory()], enableGlobalCss: true,
  }), document.getElementById("root"));
})().catch((e) => { document.body.innerText = "host error: " + e.stack; });
"""

SHOOT_JS = """const { chromium } = require("playwright-core");
(async () => {
  const [url, out, waitMs, width, height] = process.argv.slice(2);
  // Flags as this machine's notes give for chromium on a closed network.
  const browser = await chromium.launch({ executablePath: "/usr/bin/chromium", headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
      "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"] });
  const viewport = { width: Number(width), height: Number(height) };
  const page = await browser.newPage({ viewport });
  page.on("console", (m) => {
    if (m.type() === "error") console.log("console:", m.text().slice(0, 200));
  });
  page.on("pageerror", (e) => console.log("pageerror:", String(e).slice(0, 200)));
  await page.goto(url);
  await page.waitForTimeout(Number(waitMs) / 2);
  // The 3D panel's one-time "Open settings" tooltip covers its corner: dismiss it (a DOM
  // click: the popper is never "stable" for playwright's click while the 3D panel renders).
  await page.evaluate(() => document.querySelector('button[aria-label="Dismiss"]')?.click());
  await page.waitForTimeout(Number(waitMs) / 2);
  // Software GL (swiftshader) on a loaded machine can take long for one frame.
  await page.screenshot({ path: out, timeout: 180000 });
  await browser.close();
})().catch((e) => { console.error(e); process.exit(1); });
"""


def _run(cmd: list[str], cwd: Path) -> str:
    done = subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True, timeout=600)
    return done.stdout


def _erd_share() -> Path:
    """<cmeel.prefix>/share holding example-robot-data (the project's own Baxter URDF)."""
    for entry in sys.path:
        share = Path(entry) / "cmeel.prefix" / ERD_SHARE
        if (share / URDF_IN_ERD).is_file():
            return share
    raise SystemExit("example-robot-data not found on sys.path (run with the project's venv)")


def prepare(work: Path, port: int, args: argparse.Namespace) -> None:
    """Fetch the viewer into ``work`` (once) and write the host page, layout and URDF."""
    work.mkdir(parents=True, exist_ok=True)
    studio = work / "studio"
    if not (studio / "index.js").is_file():
        for spec in (STUDIO, *REACT):
            tgz = _run(["npm", "pack", spec, "--silent"], work).strip().splitlines()[-1]
            dest = work / "pkg-src" / spec.rsplit("@", 1)[0].replace("/", "+")
            with tarfile.open(work / tgz) as tar:
                tar.extractall(dest, filter="data")
        pkgs = work / "pkg-src"
        shutil.copytree(pkgs / "@foxglove+studio-base" / "package" / "assets", studio)
        for name in ("react", "react-dom"):
            umd = pkgs / name / "package" / "umd" / f"{name}.production.min.js"
            shutil.copy(umd, work)
        bundle = (studio / "index.js").read_text()
        if bundle.count(OLD_SUBPROTOCOL) != 1:
            raise SystemExit(f"{STUDIO}: subprotocol line not found once in assets/index.js")
        (studio / "index.js").write_text(bundle.replace(OLD_SUBPROTOCOL, NEW_SUBPROTOCOL))
    if not (work / "node_modules" / "playwright-core").is_dir():
        _run(["npm", "install", "--no-save", "--silent", "playwright-core"], work)
    (work / "index.html").write_text(INDEX_HTML)
    (work / "main.js").write_text(MAIN_JS)
    (work / "shoot.js").write_text(SHOOT_JS)
    share = _erd_share()
    base = f"http://127.0.0.1:{port}/share/"
    urdf = (share / URDF_IN_ERD).read_text().replace("package://", base)
    (work / "baxter.urdf").write_text(urdf)
    link = work / "share"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(share)
    (work / "layout.json").write_text(json.dumps(layout(urdf, port, args), indent=1))


def layout(urdf: str, port: int, args: argparse.Namespace) -> dict[str, object]:
    """Studio 1.48 LayoutData: 3D (URDF layer, frame axes hidden) | Plot weight / Plot library."""
    links = [link.get("name") for link in ET.fromstring(urdf).iter("link")]
    # The view's /tf also names "world" (baxter_pour/view/kinematics.py WORLD_FRAME).
    hidden = {f"frame:{name}": {"visible": False} for name in [*links, "world"]}
    three_d = {
        "followTf": "base",
        "scene": {"transforms": {"showLabel": False}},
        "transforms": hidden,
        "topics": {"/tf": {"visible": True}, "/scene": {"visible": True},
                   "/robot_description": {"visible": False}},
        "layers": {
            "grid": {"visible": True, "frameLocked": True, "label": "Grid", "instanceId": "grid",
                     "layerId": "foxglove.Grid", "size": 4, "divisions": 8, "lineWidth": 1,
                     "color": "#248eff", "position": [0, 0, -0.93], "rotation": [0, 0, 0],
                     "order": 1},
            "urdf": {"visible": True, "frameLocked": True, "label": "Baxter (URDF)",
                     "instanceId": "urdf", "layerId": "foxglove.Urdf",
                     "url": f"http://127.0.0.1:{port}/baxter.urdf", "order": 2},
        },
        # From in front of Baxter (+x) and to its left: the left arm, bottle, cup, turntable.
        "cameraState": {"distance": 3.2, "perspective": True, "phi": 62, "thetaOffset": -145,
                        "targetOffset": [0.6, 0.3, -0.1], "fovy": 45, "near": 0.01,
                        "far": 100, "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1]},
    }

    def plot(title: str, path: str, x_axis: str, x_path: str = "") -> dict[str, object]:
        config: dict[str, object] = {
            "title": title, "paths": [{"value": path, "enabled": True,
                                       "timestampMethod": "receiveTime"}],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
            "isSynced": False, "xAxisVal": x_axis}
        if x_axis == "timestamp":
            config["followingViewWidth"] = args.window_s
        if x_path:
            config["xAxisPath"] = {"value": x_path, "enabled": True}
        return config

    library_title = f"/library: {args.library_path} against {args.library_x_path}"
    return {
        "configById": {"3D!robot": three_d,
                       "Plot!weight": plot("/scale/weight", args.weight_path, "timestamp"),
                       "Plot!library": plot(library_title, args.library_path, args.library_x,
                                            args.library_x_path)},
        "layout": {"direction": "row", "first": "3D!robot", "splitPercentage": 55,
                   "second": {"direction": "column", "first": "Plot!weight",
                              "second": "Plot!library", "splitPercentage": 50}},
        "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
    }


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--ws", default="ws://127.0.0.1:8765", help="live view to connect to")
    parser.add_argument("--out", type=Path, default=Path("docs/images/live-view.png"))
    parser.add_argument("--work", type=Path, default=Path("/tmp/live-view-shot"),
                        help="scratch directory for the viewer (outside the repo)")
    parser.add_argument("--port", type=int, default=8780, help="loopback HTTP port of the page")
    parser.add_argument("--wait-s", type=float, default=20.0,
                        help="seconds between opening the page and the screenshot")
    parser.add_argument("--size", default="1600x900", help="viewport WIDTHxHEIGHT in px")
    parser.add_argument("--weight-path", default="/scale/weight.grams")
    parser.add_argument("--window-s", type=float, default=12.0,
                        help="seconds of history the weight Plot shows")
    parser.add_argument("--library-path", default="/library.pours[:].measured_g",
                        help="Plot y of the library panel (a Foxglove message path)")
    parser.add_argument("--library-x", default="currentCustom",
                        help="Plot x axis mode of the library panel (Studio 1.48: timestamp, "
                             "index, custom, currentCustom: the latest message's arrays)")
    parser.add_argument("--library-x-path", default="/library.pours[:].t_f_s",
                        help="x message path when --library-x is custom/currentCustom")
    args = parser.parse_args()
    prepare(args.work, args.port, args)
    handler = functools.partial(_Quiet, directory=str(args.work))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", args.port), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = (f"http://127.0.0.1:{args.port}/index.html?ds=foxglove-websocket"
               f"&ds.url={args.ws}&layoutId=baxter-pour")
        width, height = args.size.split("x")
        out = args.out.resolve()
        out.parent.mkdir(parents=True, exist_ok=True)
        printed = _run(["node", "shoot.js", url, str(out), str(int(args.wait_s * 1000)),
                        width, height], args.work)
        print(printed, end="")
        print(f"wrote {out}")
    finally:
        server.shutdown()
        thread.join()
        server.server_close()


if __name__ == "__main__":
    main()
