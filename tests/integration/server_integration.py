#!/usr/bin/env python3
"""End-to-end tests of the real vlma-server, driven by the real vlma client and by raw
REST/JSON (standard library only).

  server_integration.py BIN_DIR SCENARIO

SCENARIO:
  archive      upload 3 chained bridge sessions (CLI and REST), align them, query history and
               a point's observers, export, restart the server, query again: identical answers;
               /healthz, /metrics; bad inputs answered with clear errors and nothing stored
  crash        SIGKILL during an upload and during an alignment: after restart the archive
               passes PRAGMA integrity_check, no partial session is visible, earlier sessions
               answer as before, the upload resumes and the interrupted job re-runs to the same
               result
  concurrency  several clients uploading and querying while an alignment runs: no errors, no
               lost data

Each scenario simulates its sessions once (vlma-sim) into a temporary directory, starts the
server on ephemeral loopback ports with a temporary data directory and stops it at the end.
Exit status 0 = pass; a failure prints what was expected and what came back.
"""

import base64
import hashlib
import io
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import urllib.error
import urllib.request
import zlib

BIN = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("VLMA_BIN_DIR", "build/bin")
SCENARIO = sys.argv[2] if len(sys.argv) > 2 else "archive"
DURATION = os.environ.get("VLMA_IT_DURATION", "20")


def log(msg):
    print(f"[{SCENARIO}] {msg}", flush=True)


class Failure(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Failure(what)


# ------------------------------------------------------------------------ server process

class Server:
    def __init__(self, data_dir):
        self.data_dir = data_dir
        self.proc = None
        self.grpc = self.http = None

    def start(self):
        self.proc = subprocess.Popen(
            [f"{BIN}/vlma-server", "--data-dir", self.data_dir, "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0",
             "--insecure-no-auth"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.time() + 60
        while time.time() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                if self.proc.poll() is not None:
                    raise Failure(f"vlma-server exited with {self.proc.returncode} before listening")
                continue
            m = re.search(r"grpc=(\S+)\s+http=(\S+)", line)
            if m:
                self.grpc, self.http = m.group(1), m.group(2)
                threading.Thread(target=self._drain, daemon=True).start()
                self.wait_healthy()
                return self
        raise Failure("vlma-server did not print its listening line within 60 s")

    def _drain(self):
        for _ in self.proc.stdout:
            pass

    def wait_healthy(self):
        for _ in range(100):
            try:
                code, _ = http("GET", self, "/healthz", raw=True)
                if code == 200:
                    return
            except OSError:
                pass
            time.sleep(0.1)
        raise Failure("/healthz never answered 200")

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                raise Failure("vlma-server did not stop within 60 s of SIGTERM")
            check(self.proc.returncode == 0, f"vlma-server exit status {self.proc.returncode} after SIGTERM")

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()


def http(method, server, path, body=None, raw=False, timeout=120):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"http://{server.http}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            payload = r.read()
            return r.status, (payload.decode() if raw else json.loads(payload or b"{}"))
    except urllib.error.HTTPError as e:
        payload = e.read()
        try:
            return e.code, json.loads(payload)
        except ValueError:
            return e.code, payload.decode(errors="replace")


def ok(method, server, path, body=None):
    code, reply = http(method, server, path, body)
    check(code == 200, f"{method} {path}: HTTP {code}: {reply}")
    return reply


def cli(server, *args, expect=0):
    r = subprocess.run([f"{BIN}/vlma", "--server", server.grpc, *args], capture_output=True, text=True, timeout=900)
    check(r.returncode == expect, f"vlma {' '.join(args)}: exit {r.returncode} (expected {expect})\n{r.stdout}\n{r.stderr}")
    return r.stdout


def cli_json(server, *args, expect=0):
    out = cli(server, *args, "--json", expect=expect)
    try:
        return json.loads(out)
    except ValueError:
        raise Failure(f"vlma {' '.join(args)} --json did not print JSON:\n{out}")


def find_key(obj, key):
    """First value of `key` anywhere in a JSON object."""
    if isinstance(obj, dict):
        if key in obj:
            return obj[key]
        for v in obj.values():
            found = find_key(v, key)
            if found is not None:
                return found
    if isinstance(obj, list):
        for v in obj:
            found = find_key(v, key)
            if found is not None:
                return found
    return None


# ------------------------------------------------------------------------ data

def simulate(work, sessions=3):
    """The scenario's sessions, simulated once per build tree (vlma-sim is deterministic) and
    shared by the scenarios: written to a temporary folder, then renamed into place."""
    key = f"bridge-seed7-{sessions}x{DURATION}s-chain"
    cache = os.path.join(os.path.dirname(os.path.abspath(BIN)), "test-data", key)
    if not os.path.isdir(cache):
        os.makedirs(os.path.dirname(cache), exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=key + ".", dir=os.path.dirname(cache))
        r = subprocess.run([f"{BIN}/vlma-sim", "--scene", "bridge", "--seed", "7", "--sessions", str(sessions),
                            "--duration", DURATION, "--chain", "--out", tmp], capture_output=True, text=True)
        check(r.returncode == 0, f"vlma-sim failed: {r.stderr}")
        try:
            os.rename(tmp, cache)
        except OSError:  # another scenario finished first: use its copy
            shutil.rmtree(tmp, ignore_errors=True)
    return [os.path.join(cache, f"session_{i}") for i in range(sessions)]


def tar_bytes(session_dir, drop=None, replace=None):
    """ustar of a session directory; `drop` skips a file, `replace` = (name, bytes)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as t:
        for root, dirs, files in os.walk(session_dir):
            dirs.sort()
            for f in sorted(files):
                full = os.path.join(root, f)
                rel = os.path.relpath(full, session_dir)
                if rel == drop or (replace and rel == replace[0]):
                    continue
                t.add(full, arcname=rel, recursive=False)
        if replace:
            info = tarfile.TarInfo(replace[0])
            info.size = len(replace[1])
            t.addfile(info, io.BytesIO(replace[1]))
    return buf.getvalue()


def rest_upload(server, asset, name, data, chunk=256 * 1024, stop_after=None, commit=True):
    """Begins (or resumes) an upload over REST and sends chunks; returns (upload_id, reply)."""
    sha = hashlib.sha256(data).hexdigest()
    up = ok("POST", server, "/v1/uploads", {"asset": asset, "sessionName": name, "totalBytes": len(data), "sha256": sha})
    uid = up["uploadId"]
    offset = int(up.get("receivedBytes", 0))
    sent = 0
    while offset < len(data):
        if stop_after is not None and sent >= stop_after:
            return uid, None
        piece = data[offset:offset + chunk]
        reply = ok("POST", server, f"/v1/uploads/{uid}/chunks",
                   {"offset": offset, "data": base64.b64encode(piece).decode(), "crc32": zlib.crc32(piece)})
        offset = int(reply["receivedBytes"])
        sent += 1
    if not commit:
        return uid, None
    return uid, http("POST", server, f"/v1/uploads/{uid}:commit", {})


def wait_job(server, job_id, timeout=900):
    deadline = time.time() + timeout
    while time.time() < deadline:
        job = ok("GET", server, f"/v1/jobs/{job_id}")
        if job["state"] in ("JOB_STATE_SUCCEEDED", "JOB_STATE_FAILED", "JOB_STATE_CANCELLED", "JOB_STATE_INTERRUPTED"):
            return job
        time.sleep(0.5)
    raise Failure(f"job {job_id} did not finish within {timeout} s")


def session_ids(server, asset):
    return sorted(int(s["sessionId"]) for s in ok("GET", server, f"/v1/assets/{asset}/sessions").get("sessions", []))


def integrity(data_dir):
    db = sqlite3.connect(os.path.join(data_dir, "archive.db"))
    try:
        result = db.execute("PRAGMA integrity_check").fetchall()
    finally:
        db.close()
    check(result == [("ok",)], f"PRAGMA integrity_check: {result}")


def answers(server, asset, sid, point):
    """Everything a client can ask about an asset, to compare across restarts."""
    hist = ok("GET", server, f"/v1/assets/{asset}/history")
    x, y, z = point
    obs = ok("GET", server, f"/v1/assets/{asset}/observations?x={x}&y={y}&z={z}&radiusM=5")
    align = ok("GET", server, f"/v1/sessions/{sid}/alignment")
    traj = ok("GET", server, f"/v1/sessions/{sid}/trajectory?frame=asset")
    return {"history": hist, "observations": obs, "alignment": align, "trajectory": traj["text"]}


# ------------------------------------------------------------------------ scenarios

def scenario_archive(work, dirs):
    data = os.path.join(work, "data")
    srv = Server(data).start()
    try:
        log("create asset (CLI) and upload 3 sessions: 0 and 1 by the CLI, 2 by REST")
        cli(srv, "create-asset", "bridge")
        ids = []
        for i in (0, 1):
            reply = cli_json(srv, "upload", dirs[i], "--asset", "bridge", "--name", f"visit-{i}")
            sid = find_key(reply, "sessionId")
            check(sid is not None, f"upload printed no sessionId: {reply}")
            ids.append(int(sid))
        _, (code, reply) = rest_upload(srv, "bridge", "visit-2", tar_bytes(dirs[2]))
        check(code == 200, f"REST commit: HTTP {code}: {reply}")
        ids.append(int(find_key(reply, "sessionId")))
        check(session_ids(srv, "bridge") == sorted(ids), "the three sessions are listed")
        root = ok("GET", srv, f"/v1/sessions/{ids[0]}")
        check(root["state"] == "SESSION_STATE_ROOT", f"the first session defines the asset frame: {root['state']}")

        log("align session 1 (CLI, waits) and session 2 (REST job)")
        cli(srv, "align", str(ids[1]))
        check(ok("GET", srv, f"/v1/sessions/{ids[1]}")["state"] == "SESSION_STATE_ALIGNED", "session 1 aligned")
        job = ok("POST", srv, f"/v1/sessions/{ids[2]}:align", {})
        job = wait_job(srv, job["jobId"])
        check(job["state"] == "JOB_STATE_SUCCEEDED", f"session 2 job: {job}")
        s2 = ok("GET", srv, f"/v1/sessions/{ids[2]}")
        check(s2["state"] == "SESSION_STATE_ALIGNED", f"session 2 (overlapping only session 1) aligned: {s2}")
        al2 = ok("GET", srv, f"/v1/sessions/{ids[2]}/alignment")
        refs = {int(r["referenceSessionId"]) for r in al2.get("relative", [])}
        check(refs == {ids[1]}, f"session 2 is placed through session 1: relative trajectories to {refs}")

        log("history, observers of a point, exports (CLI and REST)")
        hist = cli_json(srv, "history", "--asset", "bridge")
        check(len(find_key(hist, "entries") or []) == 3, f"history has 3 entries: {hist}")
        first = ok("GET", srv, f"/v1/sessions/{ids[2]}/trajectory?frame=asset")["samples"][0]["pose"]
        point = (first.get("x", 0), first.get("y", 0), first.get("z", 0))
        obs = ok("GET", srv, f"/v1/assets/bridge/observations?x={point[0]}&y={point[1]}&z={point[2]}&radiusM=5")
        seen = {int(o["sessionId"]) for o in obs.get("observations", [])}
        check(ids[2] in seen and ids[1] in seen, f"sessions 1 and 2 observed the start of session 2: {seen}")
        out_tum = os.path.join(work, "s2_asset.tum")
        cli(srv, "export", "trajectory", str(ids[2]), "--frame", "asset", "--out", out_tum)
        rows = [l for l in open(out_tum) if l.strip() and not l.startswith("#")]
        check(len(rows) == s2["poseCount"], f"exported {len(rows)} poses, session has {s2['poseCount']}")
        out_ply = os.path.join(work, "s2_asset.ply")
        cli(srv, "export", "map", str(ids[2]), "--frame", "asset", "--out", out_ply)
        check(open(out_ply, "rb").read(3) == b"ply", "exported map is a PLY file")

        log("/healthz, /metrics")
        code, text = http("GET", srv, "/metrics", raw=True)
        check(code == 200 and "vlma_" in text, "/metrics serves vlma_ counters")

        log("bad inputs: clear errors, nothing stored")
        before = session_ids(srv, "bridge")
        code, reply = http("GET", srv, "/v1/sessions/999999")
        check(code == 404, f"unknown session: HTTP {code}")
        code, reply = http("POST", srv, "/v1/assets", {"name": "bad name/with slash"})
        check(code == 400, f"bad asset name: HTTP {code} {reply}")
        good = tar_bytes(dirs[0])
        code, reply = http("POST", srv, "/v1/uploads", {"asset": "bridge", "sessionName": "bad-sha",
                                                        "totalBytes": len(good), "sha256": "0" * 64})
        check(code == 200, f"begin upload: {code} {reply}")
        uid = reply["uploadId"]
        for off in range(0, len(good), 1 << 20):
            piece = good[off:off + (1 << 20)]
            ok("POST", srv, f"/v1/uploads/{uid}/chunks", {"offset": off, "data": base64.b64encode(piece).decode(),
                                                           "crc32": zlib.crc32(piece)})
        code, reply = http("POST", srv, f"/v1/uploads/{uid}:commit", {})
        check(code >= 400 and "sha" in json.dumps(reply).lower(), f"bad checksum refused, naming it: {code} {reply}")
        code, reply = http("POST", srv, f"/v1/uploads/{uid}/chunks", {"offset": 12345678, "data": "AAAA", "crc32": 0})
        check(code >= 400, f"chunk to a failed upload / wrong offset: {code}")
        lines = open(os.path.join(dirs[0], "trajectory.tum")).read().splitlines()
        data_rows = [i for i, l in enumerate(lines) if l.strip() and not l.startswith("#")]
        fields = lines[data_rows[3]].split()
        fields[1] = "nan"  # tx of the 4th pose
        lines[data_rows[3]] = " ".join(fields)
        bad = tar_bytes(dirs[0], replace=("trajectory.tum", ("\n".join(lines) + "\n").encode()))
        _, (code, reply) = rest_upload(srv, "bridge", "nan-pose", bad)
        check(code >= 400 and "trajectory" in json.dumps(reply), f"NaN pose refused, naming the file: {code} {reply}")
        uid, _ = rest_upload(srv, "bridge", "truncated", good, stop_after=1)
        code, reply = http("POST", srv, f"/v1/uploads/{uid}:commit", {})
        check(code >= 400, f"commit of a truncated upload refused: {code} {reply}")
        check(session_ids(srv, "bridge") == before, "no bad input left a session behind")

        log("restart: identical answers")
        snapshot = answers(srv, "bridge", ids[2], point)
        srv.stop()
        srv = Server(data).start()
        again = answers(srv, "bridge", ids[2], point)
        for key in snapshot:
            check(snapshot[key] == again[key], f"'{key}' differs after restart")
        integrity(data)
    finally:
        srv.stop()


def scenario_crash(work, dirs):
    data = os.path.join(work, "data")
    srv = Server(data).start()
    try:
        cli(srv, "create-asset", "bridge")
        ids = [int(find_key(cli_json(srv, "upload", dirs[i], "--asset", "bridge", "--name", f"visit-{i}"), "sessionId"))
               for i in (0, 1)]
        cli(srv, "align", str(ids[1]))
        before = ok("GET", srv, f"/v1/sessions/{ids[1]}/alignment")

        log("SIGKILL during an upload")
        payload = tar_bytes(dirs[0])
        uid, _ = rest_upload(srv, "bridge", "crash-upload", payload, stop_after=3)
        srv.kill()
        integrity(data)
        srv = Server(data).start()
        check(session_ids(srv, "bridge") == sorted(ids), "no partial session visible after the crash")
        up = ok("GET", srv, f"/v1/uploads/{uid}")
        check(0 < int(up["receivedBytes"]) < len(payload), f"the upload kept its received bytes: {up}")
        _, (code, reply) = rest_upload(srv, "bridge", "crash-upload", payload)
        check(code == 200, f"the upload resumes and commits after the crash: {code} {reply}")
        ids.append(int(find_key(reply, "sessionId")))

        log("SIGKILL during an alignment")
        job = ok("POST", srv, f"/v1/sessions/{ids[1]}:align", {})
        deadline = time.time() + 300
        while time.time() < deadline:
            j = ok("GET", srv, f"/v1/jobs/{job['jobId']}")
            if j["state"] == "JOB_STATE_RUNNING" and j.get("percent", 0) > 10:
                break
            check(j["state"] in ("JOB_STATE_QUEUED", "JOB_STATE_RUNNING"), f"job ended before the kill: {j}")
            time.sleep(0.2)
        srv.kill()
        integrity(data)
        srv = Server(data).start()
        j = ok("GET", srv, f"/v1/jobs/{job['jobId']}")
        check(j["state"] == "JOB_STATE_INTERRUPTED", f"the killed job is marked interrupted: {j['state']}")
        after = ok("GET", srv, f"/v1/sessions/{ids[1]}/alignment")
        check(after == before, "the stored alignment answers as before the crash")
        check(session_ids(srv, "bridge") == sorted(ids), "sessions unchanged by the crash")
        rerun = wait_job(srv, ok("POST", srv, f"/v1/sessions/{ids[1]}:align", {})["jobId"])
        check(rerun["state"] == "JOB_STATE_SUCCEEDED", f"the interrupted alignment re-runs: {rerun}")
        again = ok("GET", srv, f"/v1/sessions/{ids[1]}/alignment")
        check(again["samples"] == before["samples"], "the re-run gives the same transform samples")
        integrity(data)
    finally:
        srv.stop()


def scenario_concurrency(work, dirs):
    data = os.path.join(work, "data")
    srv = Server(data).start()
    try:
        cli(srv, "create-asset", "bridge")
        cli(srv, "create-asset", "other")
        ids = [int(find_key(cli_json(srv, "upload", dirs[i], "--asset", "bridge", "--name", f"visit-{i}"), "sessionId"))
               for i in (0, 1)]
        job = ok("POST", srv, f"/v1/sessions/{ids[1]}:align", {})
        errors, uploaded = [], []
        payload = tar_bytes(dirs[2])

        def uploader(k):
            try:
                _, (code, reply) = rest_upload(srv, "other", f"copy-{k}", payload)
                if code != 200:
                    errors.append(f"upload {k}: {code} {reply}")
                else:
                    uploaded.append(int(find_key(reply, "sessionId")))
            except Exception as e:  # noqa: BLE001 - report every failure
                errors.append(f"upload {k}: {e}")

        def querier():
            try:
                for _ in range(40):
                    for path in ("/v1/assets", "/v1/assets/bridge/sessions", f"/v1/sessions/{ids[0]}",
                                 f"/v1/jobs/{job['jobId']}", "/v1/assets/bridge/history"):
                        code, reply = http("GET", srv, path)
                        if code != 200:
                            errors.append(f"GET {path}: {code} {reply}")
                    time.sleep(0.05)
            except Exception as e:  # noqa: BLE001
                errors.append(f"query: {e}")

        threads = [threading.Thread(target=uploader, args=(k,)) for k in range(3)]
        threads += [threading.Thread(target=querier) for _ in range(3)]
        log("3 uploads + 3 query loops while session 1 aligns")
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        done = wait_job(srv, job["jobId"])
        check(not errors, "errors under concurrency:\n" + "\n".join(errors))
        check(done["state"] == "JOB_STATE_SUCCEEDED", f"the alignment finished: {done}")
        check(session_ids(srv, "other") == sorted(uploaded) and len(uploaded) == 3, "all 3 uploads stored")
        check(session_ids(srv, "bridge") == sorted(ids), "the aligned asset is unchanged")
        integrity(data)
    finally:
        srv.stop()


def main():
    for b in ("vlma-server", "vlma", "vlma-sim"):
        if not os.access(os.path.join(BIN, b), os.X_OK):
            print(f"SKIP: {BIN}/{b} not built", flush=True)
            return 77
    work = tempfile.mkdtemp(prefix=f"vlma_it_{SCENARIO}_")
    t0 = time.time()
    try:
        dirs = simulate(work)
        {"archive": scenario_archive, "crash": scenario_crash, "concurrency": scenario_concurrency}[SCENARIO](work, dirs)
    except Failure as f:
        print(f"FAIL [{SCENARIO}]: {f}", flush=True)
        return 1
    finally:
        shutil.rmtree(work, ignore_errors=True)
    log(f"passed in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
