#!/usr/bin/env python3
"""Bounded load test of vlma-server (not in ctest): readers, uploads and an alignment at once.

  bench/load_test.py [--bin build/bin] [--readers 32] [--uploads 2] [--seconds 60] [--duration 15]

One server (tokens on: readers use a reader token, uploads an uploader token) holding an
asset with two aligned sessions. Then, side by side in one run:
  quiet   the readers alone for --quiet-seconds (the baseline),
  loaded  the readers, --uploads threads uploading sessions over REST back to back and an
          alignment running the whole time (re-queued with another method when it ends),
          for --seconds.
Each reader loops over GET history, observations (a point the sessions saw) and sessions of
the asset, one request at a time, each on a new connection. Prints errors, requests, p50/p99
latency per phase and their ratio, uploads and alignments completed, the server's peak RSS.
Exit status 1 when any request, upload or alignment failed.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "integration"))
import server_integration as it  # noqa: E402  (Server, http helpers, tar, uploads)


def peak_rss_mb(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return 0.0


def token(data_dir, role, name):
    r = subprocess.run([f"{it.BIN}/vlma-server", "token", "create", "--data-dir", data_dir, "--role", role,
                        "--name", name], capture_output=True, text=True, check=True)
    return r.stdout.strip().splitlines()[-1]


class As:
    """The server as seen with another token (it.http reads .http, .ca and .token)."""

    def __init__(self, srv, secret):
        self.http, self.ca, self.token = srv.http, srv.ca, secret


def pct(values, q):
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def readers(srv, n, seconds, point, results):
    """n threads; results: list of (path kind, latency s, ok, detail)."""
    x, y, z = point
    paths = [("history", "/v1/assets/bridge/history"),
             ("observations", f"/v1/assets/bridge/observations?x={x}&y={y}&z={z}&radiusM=5"),
             ("sessions", "/v1/assets/bridge/sessions")]
    stop = time.time() + seconds
    lock = threading.Lock()

    def loop(k):
        i = k
        while time.time() < stop:
            kind, path = paths[i % len(paths)]
            i += 1
            t0 = time.time()
            try:
                code, reply = it.http("GET", srv, path, timeout=30)
                ok, detail = code == 200, f"{code} {str(reply)[:120]}"
            except Exception as e:  # noqa: BLE001 - every failure counts
                ok, detail = False, repr(e)
            with lock:
                results.append((kind, time.time() - t0, ok, detail))

    threads = [threading.Thread(target=loop, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    return threads


def summary(name, results, seconds):
    lat = [r[1] for r in results if r[2]]
    errors = [r for r in results if not r[2]]
    line = (f"| {name} | {len(results)} | {len(results) / seconds:.0f} | {len(errors)} | "
            f"{pct(lat, 0.5) * 1000:.1f} | {pct(lat, 0.99) * 1000:.1f} |")
    per = {k: [r[1] for r in results if r[0] == k and r[2]] for k in ("history", "observations", "sessions")}
    return line, per, errors


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="build/bin")
    ap.add_argument("--readers", type=int, default=32)
    ap.add_argument("--uploads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--quiet-seconds", type=float, default=15)
    ap.add_argument("--duration", type=float, default=15, help="simulated session length, s")
    a = ap.parse_args()
    it.BIN = a.bin
    work = tempfile.mkdtemp(prefix="vlma_load_test_")
    sim = os.path.join(work, "sim")
    r = subprocess.run([f"{a.bin}/vlma-sim", "--scene", "bridge", "--seed", "13", "--sessions", "4", "--duration",
                        str(a.duration), "--route", "same", "--out", sim], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"vlma-sim failed: {r.stderr}")
    dirs = [os.path.join(sim, f"session_{i}") for i in range(4)]
    data = os.path.join(work, "data")
    srv = it.Server(data).start()
    failures = []
    try:
        reader = As(srv, token(data, "reader", "load-readers"))
        uploader = As(srv, token(data, "uploader", "load-uploads"))
        it.ok("POST", srv, "/v1/assets", {"name": "bridge"})
        ids = []
        for k in range(3):
            _, (code, reply) = it.rest_upload(srv, "bridge", f"visit-{k}", it.tar_bytes(dirs[k]), chunk=1 << 20)
            if code != 200:
                sys.exit(f"setup upload {k}: {code} {reply}")
            ids.append(int(it.find_key(reply, "sessionId")))
        it.wait_job(srv, it.ok("POST", srv, f"/v1/sessions/{ids[1]}:align", {})["jobId"])
        first = [l.split() for l in open(os.path.join(dirs[0], "trajectory.tum")) if l.strip() and l[0] != "#"][0]
        point = tuple(float(v) for v in first[1:4])

        print(f"# load test: {a.readers} readers, {a.uploads} uploads, an alignment; "
              f"quiet {a.quiet_seconds:.0f} s then loaded {a.seconds:.0f} s", flush=True)
        quiet = []
        for t in readers(reader, a.readers, a.quiet_seconds, point, quiet):
            t.join()
        rss_quiet = peak_rss_mb(srv.proc.pid)  # VmHWM so far: setup (3 uploads, an alignment) + quiet

        loaded, uploads, aligns = [], [], []
        stop = time.time() + a.seconds
        payload = it.tar_bytes(dirs[3])

        def upload_loop(k):
            n = 0
            while time.time() < stop:
                t0 = time.time()
                try:
                    _, (code, reply) = it.rest_upload(uploader, "bridge", f"load-{k}-{n}", payload, chunk=1 << 20)
                    uploads.append((time.time() - t0, code == 200, f"{code} {str(reply)[:200]}"))
                except Exception as e:  # noqa: BLE001
                    uploads.append((time.time() - t0, False, repr(e)))
                n += 1

        def align_loop():
            methods = ["vlma", "vlma-rigid"]
            n = 0
            while time.time() < stop:
                t0 = time.time()
                try:
                    job = it.ok("POST", srv, f"/v1/sessions/{ids[2]}:align", {"method": methods[n % 2]})
                    done = it.wait_job(srv, job["jobId"])
                    aligns.append((time.time() - t0, done["state"] == "JOB_STATE_SUCCEEDED", str(done)[:200]))
                except Exception as e:  # noqa: BLE001
                    aligns.append((time.time() - t0, False, repr(e)))
                n += 1

        workers = [threading.Thread(target=upload_loop, args=(k,)) for k in range(a.uploads)]
        workers.append(threading.Thread(target=align_loop))
        for t in workers:
            t.start()
        time.sleep(1)  # the alignment is running before the readers start
        for t in readers(reader, a.readers, a.seconds - 1, point, loaded):
            t.join()
        for t in workers:
            t.join()
        rss = peak_rss_mb(srv.proc.pid)
    finally:
        srv.stop()

    print("\n| phase | requests | req/s | errors | p50 ms | p99 ms |\n|---|---|---|---|---|---|")
    ql, qper, qerr = summary("quiet (readers only)", quiet, a.quiet_seconds)
    ll, lper, lerr = summary("loaded (+ uploads + alignment)", loaded, a.seconds - 1)
    print(ql)
    print(ll)
    print("\n| request | quiet p50 / p99 ms | loaded p50 / p99 ms | p99 ratio |\n|---|---|---|---|")
    for k in ("history", "observations", "sessions"):
        q99, l99 = pct(qper[k], 0.99), pct(lper[k], 0.99)
        print(f"| {k} | {pct(qper[k], 0.5) * 1000:.1f} / {q99 * 1000:.1f} | {pct(lper[k], 0.5) * 1000:.1f} / "
              f"{l99 * 1000:.1f} | {l99 / q99:.1f} |")
    up_ok = sum(1 for u in uploads if u[1])
    al_ok = sum(1 for x in aligns if x[1])
    print(f"\nuploads: {up_ok} of {len(uploads)} completed ({len(payload) / 1e6:.1f} MB each"
          + (f", {statistics.median(u[0] for u in uploads):.1f} s median" if uploads else "") + ")")
    print(f"alignments: {al_ok} of {len(aligns)} succeeded (the last may end after the window)")
    print(f"server peak RSS (VmHWM): {rss_quiet:.0f} MB after setup + quiet phase, {rss:.0f} MB at the end")
    print(f"machine load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    failures = qerr + lerr + [u for u in uploads if not u[1]] + [x for x in aligns if not x[1]]
    for f in failures[:10]:
        print("FAILED:", f[-1])
    print(f"errors: {len(failures)}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
