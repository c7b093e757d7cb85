"""Wall time of a simulated pour with and without the live view (the view's cost).

Not a test: the figure of docs/view.md, "Cost". Embedded sim cells (as ``learn`` builds
them) pour the same parameters with the same noise seeds, in rounds of three set-ups, so
a change of the machine's load hits all alike:

- ``off``: no view, no arm/turntable streams (``learn`` without ``--view``);
- ``noclient``: the streams and a :class:`~baxter_pour.view.live.LiveView`, nobody
  connected;
- ``on``: the same with a WebSocket client (in this process) subscribed to every channel.

::

    PYTHONPATH=$PWD .venv/bin/python tests/profile_live_view.py [POURS] [ROUNDS]

prints the median wall time of a pour (s) and of its streaming stage, and the grams (the
view must not change them).
"""

from __future__ import annotations

import json
import statistics
import sys
import threading
import time
from typing import Any

from websockets.sync.client import connect

from baxter_pour.campaign import LinkRunner, embedded_sim_cell
from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ
from baxter_pour.view import ViewConfig
from baxter_pour.view.live import LiveView, geometry_of
from trajectories.tilt import TILT_PARAM_BOUNDS

PARAMS = [float(v) for v in TILT_PARAM_BOUNDS.mean(axis=1)]


def pours(runner: LinkRunner, tag: str, n: int) -> list[tuple[float, float, Any]]:
    out = []
    for i in range(n):
        t = time.perf_counter()
        o = runner.run(f"{tag}{i}", PARAMS, 0.0, {"noise_seed": i})
        out.append((time.perf_counter() - t, o.timings_s.get("stream", float("nan")),
                    o.measured_g))
    return out


def off(n: int) -> list[tuple[float, float, Any]]:
    with embedded_sim_cell("sim") as r:
        return pours(r, "off", n)


def noclient(n: int) -> list[tuple[float, float, Any]]:
    with embedded_sim_cell("sim", stream_rate_hz=SIM_STREAM_RATE_HZ) as r, \
            LiveView(r.session, r.cell, ViewConfig(port=0), geometry=geometry_of(r.describe())):
        return pours(r, "noclient", n)


def on(n: int) -> list[tuple[float, float, Any]]:
    with embedded_sim_cell("sim", stream_rate_hz=SIM_STREAM_RATE_HZ) as r, \
            LiveView(r.session, r.cell, ViewConfig(port=0),
                     geometry=geometry_of(r.describe())) as v, \
            connect(v.url, subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                    max_size=None) as ws:
        json.loads(ws.recv(timeout=10))
        chans: dict[str, Any] = {}
        while len(chans) < 8:
            d = json.loads(ws.recv(timeout=10))
            if d["op"] == "advertise":
                chans.update({c["topic"]: c for c in d["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in enumerate(chans.values())]}))
        stop = threading.Event()
        frames = [0]

        def drain() -> None:
            while not stop.is_set():
                try:
                    ws.recv(timeout=0.5)
                    frames[0] += 1
                except TimeoutError:
                    pass

        th = threading.Thread(target=drain)
        th.start()
        try:
            return pours(r, "on", n)
        finally:
            stop.set()
            th.join()
            print(f"frames received with the view on: {frames[0]}", flush=True)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    setups = {"off": off, "noclient": noclient, "on": on}
    results: dict[str, list[tuple[float, float, Any]]] = {k: [] for k in setups}
    for _ in range(rounds):
        for key, run in setups.items():
            results[key] += run(n)
    for key, rs in results.items():
        print(f"{key:9s} pour wall s median {statistics.median(r[0] for r in rs):.3f}  "
              f"stream s median {statistics.median(r[1] for r in rs):.3f}  grams "
              f"{[round(r[2], 1) for r in rs]}")


if __name__ == "__main__":
    main()
