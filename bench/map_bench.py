#!/usr/bin/env python3
"""What the web page's map costs, against the one-big-download alternative, on a running
vlma-server (standard library only):

  map_bench.py HTTP_HOST:PORT ASSET [--width 1280 --height 800] [--token-file F]

  map index    GetAssetMap, first call (builds every placed session's cloud) and again
  view tiles   the tiles the page fetches for the whole asset in a WIDTH x HEIGHT map (the
               level whose voxel is ~1 px, coarser while over the 1 M point budget, plus
               their ancestors), first cut and from the cache: bytes, points, time
  baseline     ExportMap of every placed session at the same 0.1 m voxel (the PLY files a
               viewer without tiles would download), bytes and time
Run it on a server started just before (the first figures are cold only then).
"""
import argparse
import json
import sys
import time
import urllib.request

BUDGET = 1_000_000


def get(host, path, token):
    req = urllib.request.Request(f"http://{host}{path}")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    t = time.perf_counter()
    with urllib.request.urlopen(req, timeout=3600) as r:
        body = r.read()
    return body, time.perf_counter() - t


def plan(index, width, height):
    """The page's choice (web/js/tiles.js plan) for the asset fitted in the view."""
    w = index["maxX"] - index["minX"]
    h = index["maxY"] - index["minY"]
    px_per_m = min(width / max(w, 1e-3), height / max(h, 1e-3))
    levels, grid, root = index["levels"], index["tileGrid"], index["rootSizeM"]
    level = levels - 1
    for l in range(levels):
        if root / 2 ** l / grid * px_per_m <= 1.5:
            level = l
            break
    return level


def tiles_at(index, level):
    s = index["rootSizeM"] / 2 ** level
    x0 = int((index["minX"] - index["originX"]) // s)
    x1 = int((index["maxX"] - index["originX"]) // s)
    y0 = int((index["minY"] - index["originY"]) // s)
    y1 = int((index["maxY"] - index["originY"]) // s)
    return [(level, x, y) for y in range(y0, y1 + 1) for x in range(x0, x1 + 1)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("host")
    ap.add_argument("asset")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=800)
    ap.add_argument("--token-file")
    a = ap.parse_args()
    token = open(a.token_file).read().strip() if a.token_file else ""
    body, cold = get(a.host, f"/v1/assets/{a.asset}/map", token)
    index = json.loads(body)
    _, warm = get(a.host, f"/v1/assets/{a.asset}/map", token)
    print(f"map index: {index['pointCount']} points of {len(index['sessions'])} sessions, {index['levels']} levels; "
          f"first {cold:.2f} s (builds the session clouds), again {warm * 1000:.1f} ms")
    level = plan(index, a.width, a.height)
    wanted = tiles_at(index, level)
    while level > 0:
        # the budget check as the page does it, with real counts
        counts = []
        for t in wanted:
            b, _ = get(a.host, f"/v1/assets/{a.asset}/map/tiles/{t[0]}/{t[1]}/{t[2]}?version={index['version']}", token)
            counts.append(json.loads(b)["pointCount"])
        if sum(counts) <= BUDGET:
            break
        level -= 1
        wanted = tiles_at(index, level)
    fetch = sorted({(l, x >> (level - l), y >> (level - l)) for (_, x, y) in wanted for l in range(level + 1)})
    for label in ("first cut", "from the cache"):
        total_bytes = points = 0
        t0 = time.perf_counter()
        for (l, x, y) in fetch:
            b, _ = get(a.host, f"/v1/assets/{a.asset}/map/tiles/{l}/{x}/{y}?version={index['version']}", token)
            total_bytes += len(b)
            if l == level:
                points += json.loads(b)["pointCount"]
        dt = time.perf_counter() - t0
        print(f"view tiles ({label}): {len(fetch)} tiles to level {level}, {points} points drawn, "
              f"{total_bytes / 1e6:.2f} MB JSON, {dt:.2f} s")
        if label == "first cut":
            view_bytes, view_s = total_bytes, dt
    total_bytes = 0
    t0 = time.perf_counter()
    for s in index["sessions"]:
        b, _ = get(a.host, f"/v1/sessions/{s['sessionId']}/map?frame=asset&voxelM={index['baseVoxelM']}", token)
        total_bytes += len(b)
    dt = time.perf_counter() - t0
    print(f"baseline (ExportMap of every session at {index['baseVoxelM']} m): {total_bytes / 1e6:.2f} MB NDJSON, {dt:.2f} s")
    print(f"ratio view tiles / baseline: bytes {view_bytes / total_bytes:.3f}, time {view_s / dt:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
