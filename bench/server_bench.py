#!/usr/bin/env python3
"""Server benchmark: upload + ingest rate, AlignSession time against archives of growing
size (one asset, sessions of the same bridge), archive bytes per session, peak server memory.

  bench/server_bench.py [--bin build/bin] [--sizes 1,5,20] [--duration 10] [--out DIR]

Each archive size N: a fresh server and data dir; N sessions (same route, drift, seeds
differ) are uploaded and aligned one by one (each against everything before it); then one
more session is uploaded and its AlignSession timed: that is the figure for "archive of N".
Prints a markdown table; raw numbers go to DIR/server_bench.json.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "integration"))
import server_integration as it  # noqa: E402  (Server, http helpers, tar, uploads)


def peak_rss_kb(pid):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def simulate(bin_dir, out, sessions, duration):
    r = subprocess.run([f"{bin_dir}/vlma-sim", "--scene", "bridge", "--seed", "11", "--sessions", str(sessions),
                        "--duration", str(duration), "--route", "same", "--out", out], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"vlma-sim failed: {r.stderr}")
    return [os.path.join(out, f"session_{i}") for i in range(sessions)]


def count(d, sub):
    return len(os.listdir(os.path.join(d, sub))) if os.path.isdir(os.path.join(d, sub)) else 0


def run_size(n, dirs, work):
    data = os.path.join(work, f"data-{n}")
    srv = it.Server(data).start()
    row = {"archive_sessions": n}
    try:
        it.ok("POST", srv, "/v1/assets", {"name": "bridge"})
        upload_s, scans, images, ingest_bytes, align_prev = 0.0, 0, 0, 0, []
        ids = []
        for k in range(n + 1):
            payload = it.tar_bytes(dirs[k])
            t0 = time.time()
            _, (code, reply) = it.rest_upload(srv, "bridge", f"visit-{k}", payload, chunk=1 << 20)
            if code != 200:
                sys.exit(f"upload {k}: {code} {reply}")
            dt = time.time() - t0
            sid = int(it.find_key(reply, "sessionId"))
            ids.append(sid)
            upload_s += dt
            scans += count(dirs[k], "scans")
            images += count(dirs[k], "images")
            ingest_bytes += len(payload)
            if k == 0:
                continue
            t0 = time.time()
            job = it.wait_job(srv, it.ok("POST", srv, f"/v1/sessions/{sid}:align", {})["jobId"])
            if job["state"] != "JOB_STATE_SUCCEEDED":
                sys.exit(f"align {k}: {job}")
            align_prev.append(time.time() - t0)
        row["align_against_archive_s"] = align_prev[-1]
        row["align_all_s"] = align_prev
        row["upload_ingest_s"] = upload_s
        row["scans_per_s"] = scans / upload_s
        row["images_per_s"] = images / upload_s
        row["upload_mb_per_s"] = ingest_bytes / upload_s / 1e6
        sessions = it.ok("GET", srv, "/v1/assets/bridge/sessions")["sessions"]
        row["session_bytes"] = [int(s["sizeBytes"]) for s in sessions]
        row["raw_bytes_per_session"] = ingest_bytes / (n + 1)
        row["archive_file_bytes"] = sum(os.path.getsize(os.path.join(data, f)) for f in os.listdir(data)
                                        if f.startswith("archive.db"))
        state = it.ok("GET", srv, f"/v1/sessions/{ids[-1]}")["state"]
        row["last_state"] = state
        row["peak_rss_mb"] = peak_rss_kb(srv.proc.pid) / 1024
    finally:
        srv.stop()
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="build/bin")
    ap.add_argument("--sizes", default="1,5,20")
    ap.add_argument("--duration", type=float, default=10)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    it.BIN = a.bin
    sizes = [int(x) for x in a.sizes.split(",")]
    out = a.out or tempfile.mkdtemp(prefix="vlma_server_bench_")
    os.makedirs(out, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(f"# server benchmark: bench/server_bench.py --sizes {a.sizes} --duration {a.duration} (commit {commit})")
    dirs = simulate(a.bin, os.path.join(out, "sim"), max(sizes) + 1, a.duration)
    rows = [run_size(n, dirs, out) for n in sizes]
    json.dump(rows, open(os.path.join(out, "server_bench.json"), "w"), indent=1)
    print()
    print("| archive sessions | AlignSession of one more (s) | upload+ingest scans/s | images/s | MB/s | "
          "archive bytes / session | raw session bytes | peak server RSS (MB) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        per = sum(r["session_bytes"]) / len(r["session_bytes"])
        print(f"| {r['archive_sessions']} | {r['align_against_archive_s']:.1f} ({r['last_state'].split('_')[-1].lower()}) "
              f"| {r['scans_per_s']:.1f} | {r['images_per_s']:.1f} | {r['upload_mb_per_s']:.1f} | "
              f"{per / 1e6:.1f} MB | {r['raw_bytes_per_session'] / 1e6:.1f} MB | {r['peak_rss_mb']:.0f} |")
    print(f"\nraw: {out}/server_bench.json")


if __name__ == "__main__":
    main()
