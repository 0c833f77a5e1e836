#!/usr/bin/env python3
"""Server benchmark: upload + ingest rate, AlignSession time against archives of growing
size (one asset, sessions of the same bridge), archive bytes per session, peak server memory.

  bench/server_bench.py [--bin build/bin] [--sizes 1,5,20] [--duration 10] [--out DIR]

One server, one asset: sessions 0..max(sizes) (same route; drift and seeds per session
differ) are uploaded and aligned one by one, session k against the k archived before it,
so the k-th AlignSession time is the figure for "archive of k", all in one run.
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


def run(sizes, dirs, work):
    """One server, one asset: session k is uploaded, then aligned against the k sessions
    archived before it, so the k-th AlignSession time is the figure for "archive of k"."""
    data = os.path.join(work, "data")
    srv = it.Server(data).start()
    rows, uploads, aligns = [], [], []
    try:
        it.ok("POST", srv, "/v1/assets", {"name": "bridge"})
        for k in range(max(sizes) + 1):
            payload = it.tar_bytes(dirs[k])
            t0 = time.time()
            _, (code, reply) = it.rest_upload(srv, "bridge", f"visit-{k}", payload, chunk=1 << 20)
            if code != 200:
                sys.exit(f"upload {k}: {code} {reply}")
            sid = int(it.find_key(reply, "sessionId"))
            uploads.append({"s": time.time() - t0, "bytes": len(payload), "scans": count(dirs[k], "scans"),
                            "images": count(dirs[k], "images")})
            if k == 0:
                continue
            t0 = time.time()
            job = it.wait_job(srv, it.ok("POST", srv, f"/v1/sessions/{sid}:align", {})["jobId"])
            dt = time.time() - t0
            state = it.ok("GET", srv, f"/v1/sessions/{sid}")["state"]
            aligns.append({"archive_sessions": k, "s": dt, "job": job["state"], "state": state})
            print(f"  session {k}: upload {uploads[-1]['s']:.1f} s, AlignSession against {k} archived: "
                  f"{dt:.1f} s ({state})", flush=True)
            if job["state"] != "JOB_STATE_SUCCEEDED":
                sys.exit(f"align {k}: {job}")
            if k in sizes:
                sessions = it.ok("GET", srv, "/v1/assets/bridge/sessions?pageSize=1000")["sessions"]
                archive_bytes = sum(os.path.getsize(os.path.join(data, f)) for f in os.listdir(data)
                                    if f.startswith("archive.db"))
                rows.append({"archive_sessions": k, "align_s": dt, "state": state,
                             "session_bytes": [int(x["sizeBytes"]) for x in sessions],
                             "archive_file_bytes": archive_bytes,
                             "peak_rss_mb": peak_rss_kb(srv.proc.pid) / 1024})
    finally:
        srv.stop()
    up_s = sum(u["s"] for u in uploads)
    totals = {"scans_per_s": sum(u["scans"] for u in uploads) / up_s,
              "images_per_s": sum(u["images"] for u in uploads) / up_s,
              "upload_mb_per_s": sum(u["bytes"] for u in uploads) / up_s / 1e6,
              "raw_bytes_per_session": sum(u["bytes"] for u in uploads) / len(uploads)}
    return rows, uploads, aligns, totals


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
    rows, uploads, aligns, totals = run(sizes, dirs, out)
    json.dump({"rows": rows, "uploads": uploads, "aligns": aligns, "totals": totals},
              open(os.path.join(out, "server_bench.json"), "w"), indent=1)
    first = rows[0]["align_s"]
    print()
    print(f"upload + ingest: {totals['scans_per_s']:.1f} scans/s, {totals['images_per_s']:.1f} images/s, "
          f"{totals['upload_mb_per_s']:.1f} MB/s; raw session {totals['raw_bytes_per_session'] / 1e6:.1f} MB")
    print()
    print("| archived sessions | AlignSession of the next (s) | ratio to 1 | archive file (MB) | "
          "archive bytes / session (MB) | peak server RSS (MB) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        per = sum(r["session_bytes"]) / len(r["session_bytes"])
        print(f"| {r['archive_sessions']} | {r['align_s']:.1f} ({r['state'].split('_')[-1].lower()}) | "
              f"{r['align_s'] / first:.2f} | {r['archive_file_bytes'] / 1e6:.1f} | {per / 1e6:.2f} | "
              f"{r['peak_rss_mb']:.0f} |")
    print(f"\nraw: {out}/server_bench.json")


if __name__ == "__main__":
    main()
