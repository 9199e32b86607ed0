"""The viewer's interactivity, driven in headless Chromium (Playwright):
drag-to-frame latency, frames per second during a drag, transfer-function
edit to new frame, and the time to the still frame after a drag, for
``marschner_lobb(256)`` and a 256³ MRI-like head (``datasets.head``).

    python benchmarks/viewer.py [--size 512] [--seconds 4]

Latency of a frame: from the oldest pointer move it is the first frame
after, to the moment the page has decoded it (``img`` load)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

sys.path.insert(0, os.path.dirname(__file__))

from machine import describe  # noqa: E402

import fieldray as fr  # noqa: E402

PROBE = """
window.bench = {moves: [], frames: []};
document.addEventListener('mousemove', () => window.bench.moves.push(performance.now()), true);
(function hook() {
  const root = document.getElementById('view');
  const imgs = root ? root.querySelectorAll('img') : [];
  if (!imgs.length) { setTimeout(hook, 50); return; }
  imgs.forEach((img) => img.addEventListener('load',
    () => window.bench.frames.push(performance.now())));
})();
"""


def run(path, label, size, seconds):
    from playwright.sync_api import sync_playwright

    p = subprocess.Popen([sys.executable, "-m", "fieldray.cli", "view", path, "--no-browser",
                          "--port", "0"], stdout=subprocess.PIPE, text=True)
    url = p.stdout.readline().strip()
    base, token = url.split("/?")[0], url.split("token=")[1]

    def state():
        with urllib.request.urlopen(f"{base}/fieldray/state?token={token}") as r:
            return json.load(r)

    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
            # The frame area gets size x size pixels (the drawer and slices beside it).
            page = b.new_page(viewport={"width": size + 340 + 220, "height": size + 64})
            page.goto(url)
            page.wait_for_function("window.fieldray && window.fieldray.frames > 0",
                                   timeout=120000)
            page.evaluate(PROBE)
            time.sleep(3)  # caches built, the first still frame shown
            box = page.locator("#view").bounding_box()
            cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.evaluate("window.bench.moves = []; window.bench.frames = []")
            page.mouse.move(cx, cy)
            page.mouse.down()
            t0 = time.perf_counter()
            k = 0
            while time.perf_counter() - t0 < seconds:  # ~60 pointer moves per second
                k += 1
                page.mouse.move(cx + 80 * ((k % 120) / 60 - 1), cy + 10 * ((k % 40) / 20 - 1))
                time.sleep(1 / 60)
            t_up = page.evaluate("performance.now()")
            page.mouse.up()
            time.sleep(2.0)
            bench = page.evaluate("window.bench")
            moves, frames = bench["moves"], bench["frames"]
            drag_frames = [f for f in frames if f <= t_up]
            lat, prev = [], -1.0
            for f in drag_frames:
                pending = [m for m in moves if prev < m < f]
                if pending:
                    lat.append(f - pending[0])
                prev = f
            span = (drag_frames[-1] - moves[0]) / 1000 if drag_frames else float("nan")
            after = [f for f in frames if f > t_up]
            still = (after[-1] - t_up) / 1000 if after else float("nan")
            # A transfer-function edit: the highest opacity node halved, from the page.
            page.evaluate("window.bench.frames = []")
            t_edit = page.evaluate(
                "(() => { const n = trame.state.get('opacity_nodes').map((x) => [...x]);"
                " let i = 0; n.forEach((x, j) => { if (x[1] > n[i][1]) i = j; });"
                " n[i][1] = n[i][1] / 2; const t = performance.now();"
                " trame.state.set('opacity_nodes', n); return t; })()")
            page.wait_for_function("window.bench.frames.length > 0", timeout=60000)
            edit = (page.evaluate("window.bench.frames[0]") - t_edit) / 1000
            last = state()["frame"]
            b.close()
    finally:
        p.terminate()
        p.wait(timeout=30)
    return {"data set": label, "latency median [ms]": statistics.median(lat) if lat else None,
            "latency p90 [ms]": sorted(lat)[int(0.9 * len(lat))] if lat else None,
            "drag fps": len(drag_frames) / span if span == span and span > 0 else None,
            "TF edit to frame [s]": edit, "still after drag [s]": still,
            "last frame": last}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for label, vol in (("marschner_lobb(256)", fr.datasets.marschner_lobb(256)),
                           ("head(256), MRI-like", fr.datasets.head(256))):
            path = os.path.join(d, "v.nrrd")
            fr.save(vol, path, encoding="raw")
            rows.append(run(path, label, args.size, args.seconds))
            print(rows[-1], flush=True)
    print(f"\nMachine: `{describe()}`. Command: `python benchmarks/viewer.py --size {args.size} "
          f"--seconds {args.seconds:g}` (EA, bands, {args.size}² frame area).\n")
    print("| data set | drag-to-frame latency, median / p90 [ms] | frames/s while dragging | "
          "TF edit to new frame [s] | still frame after the drag [s] |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['data set']} | {r['latency median [ms]']:.0f} / {r['latency p90 [ms]']:.0f}"
              f" | {r['drag fps']:.1f} | {r['TF edit to frame [s]']:.3f} | "
              f"{r['still after drag [s]']:.2f} |")


if __name__ == "__main__":
    main()
