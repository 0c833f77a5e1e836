#!/usr/bin/env python3
"""Calibration of vlma's per-pose alignment covariance against the simulator's truth.

    bench/covariance_calibration.py --out DIR [--bin BUILD/bin] [--engine NAME=BINDIR ...]
                                    [--scenes lab,bridge] [--seeds 1,2] [--duration 30]
                                    [--camera-rate 5] [--jobs 2] [--keep-sim]
    bench/covariance_calibration.py --out DIR --report     # the table from what is there

Per scene x seed one vlma-sim run (drift 1 % for odd seeds, 2 % for even ones) writes a
reference (route same) and three targets walking the same, the reverse and a laterally
shifted route; each target is aligned to the reference (`vlma align --no-map --quiet`, which
writes aligned_covariance.csv) and evaluated (`vlma evaluate --no-maps`: reference-local
truth, align/metrics.h). Per pose the true error e (aligned - truth, reference world frame)
is compared with the pose's covariance: inside the 95 % bound when e^T P^-1 e <= 7.815
(chi2, 3 dof; P = the 3x3 position block), per axis when |e_i| <= 1.96 sigma_i, and the same
for rotation (Log(R_aligned R_truth^T) against the rotation block). Target: 0.90-0.99 of the
poses inside. Every evaluated pose counts (supported or not: the covariance claims to cover
the extrapolated ones too); the table also gives the supported poses alone.

Several engines (--engine before=DIR --engine after=DIR) run on the same simulated sessions.
Results: DIR/results.json, DIR/table.md. Groups run in parallel (--jobs) under nice -n 10.
Resumable: a case with a result.json is not re-run. Standard-library python only.
"""

import argparse
import concurrent.futures
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time

ROUTES = ["same", "reverse", "shifted"]
CHI2_3_95 = 7.814727903251178
Z95 = 1.959963984540054


def run(cmd, log):
    t0 = time.monotonic()
    with open(log, "w") as f:
        r = subprocess.run(["nice", "-n", "10"] + cmd, stdout=f, stderr=subprocess.STDOUT)
    return r.returncode, time.monotonic() - t0


def groups(args):
    out = []
    for scene in args.scenes:
        for seed in args.seeds:
            drift = 1 if seed % 2 else 2
            gid = f"{scene}-s{seed}-d{drift}"
            opts = ["--scene", scene, "--seed", str(seed), "--sessions", str(len(ROUTES) + 1),
                    "--route", "same," + ",".join(ROUTES), "--drift", str(drift),
                    "--duration", str(args.duration), "--camera-rate", str(args.camera_rate)]
            out.append((gid, opts, [(f"{gid}-{r}", r, i + 1) for i, r in enumerate(ROUTES)]))
    return out


def pose_rows(case_dir):
    """Per evaluated pose: errors, Mahalanobis^2, per-axis sigmas, support status."""
    out = os.path.join(case_dir, "align")
    cov = {}
    with open(os.path.join(out, "aligned_covariance.csv")) as f:
        for r in csv.DictReader(f):
            cov[int(r["stamp_ns"])] = r
    status = {}
    with open(os.path.join(out, "pose_support.csv")) as f:
        for r in csv.DictReader(f):
            status[round(float(r["target_time_s"]), 6)] = r["status"]
    stamps = sorted(cov)
    rows = []
    with open(os.path.join(out, "ate_errors.csv")) as f:
        for r in csv.DictReader(f):
            if not r.get("position_mahalanobis2"):
                continue
            t = float(r["target_time_s"])
            ns = min(stamps, key=lambda s: abs(s - t * 1e9))  # the evaluator paired within 10 ms
            c = cov[ns]
            rows.append({
                "t": t,
                "d2p": float(r["position_mahalanobis2"]),
                "d2r": float(r["rotation_mahalanobis2"]) if r["rotation_mahalanobis2"] else math.inf,
                "e": [float(r[k]) for k in ("error_x_m", "error_y_m", "error_z_m")],
                "er": [float(r[k]) for k in ("rotation_error_x_rad", "rotation_error_y_rad", "rotation_error_z_rad")],
                "s": [float(c[k]) for k in ("sigma_x_m", "sigma_y_m", "sigma_z_m")],
                "sr": [math.radians(float(c[k])) for k in ("sigma_rx_deg", "sigma_ry_deg", "sigma_rz_deg")],
                "error_m": float(r["error_m"]),
                "status": status.get(round(t, 6), "supported"),
            })
    return rows


def coverage(rows):
    n = len(rows)
    if not n:
        return None
    frac = lambda k: sum(1 for r in rows if k(r)) / n  # noqa: E731
    sig = sorted(math.sqrt(sum(x * x for x in r["s"]) / 3) for r in rows)
    return {
        "poses": n,
        "position": frac(lambda r: r["d2p"] <= CHI2_3_95),
        "x": frac(lambda r: abs(r["e"][0]) <= Z95 * r["s"][0]),
        "y": frac(lambda r: abs(r["e"][1]) <= Z95 * r["s"][1]),
        "z": frac(lambda r: abs(r["e"][2]) <= Z95 * r["s"][2]),
        "rotation": frac(lambda r: r["d2r"] <= CHI2_3_95),
        "rx": frac(lambda r: abs(r["er"][0]) <= Z95 * r["sr"][0]),
        "ry": frac(lambda r: abs(r["er"][1]) <= Z95 * r["sr"][1]),
        "rz": frac(lambda r: abs(r["er"][2]) <= Z95 * r["sr"][2]),
        "nees": sum(min(r["d2p"], 1e6) for r in rows) / (3 * n),
        "sigma_median_m": sig[n // 2],
        "error_rms_m": math.sqrt(sum(r["error_m"] ** 2 for r in rows) / n),
    }


def measure(case_dir, sim_dir, target, bin_dir, args):
    ref = os.path.join(sim_dir, "session_0")
    tgt = os.path.join(sim_dir, f"session_{target}")
    out = os.path.join(case_dir, "align")
    os.makedirs(out, exist_ok=True)
    vlma = os.path.join(bin_dir, "vlma")
    code, wall = run([vlma, "align", "--reference", ref, "--target", tgt, "--out", out, "--no-map", "--quiet",
                      "--threads", "1"], os.path.join(case_dir, "align.log"))
    res = {"exit": code, "align_wall_s": round(wall, 1)}
    if code != 0:
        res["status"] = "no_overlap" if code == 3 else f"error {code}"
        return res
    with open(os.path.join(out, "report.json")) as f:
        rep = json.load(f)
    res["uncertainty"] = rep.get("uncertainty")
    res["relative_poses"] = rep["counts"]["relative_poses"]
    if not os.path.exists(os.path.join(out, "aligned_covariance.csv")):
        res["status"] = "no aligned_covariance.csv"
        return res
    ecode, _ = run([vlma, "evaluate", "--reference", ref, "--target", tgt, "--alignment", out, "--no-maps"],
                   os.path.join(case_dir, "evaluate.log"))
    if ecode != 0:
        res["status"] = f"evaluate error {ecode}"
        return res
    rows = pose_rows(case_dir)
    res["status"] = "aligned"
    res["all"] = coverage(rows)
    res["supported"] = coverage([r for r in rows if r["status"] == "supported"])
    res["not_supported"] = coverage([r for r in rows if r["status"] != "supported"])
    with open(os.path.join(case_dir, "poses.json"), "w") as f:
        json.dump(rows, f)
    return res


def run_group(gid, opts, cases, args):
    gdir = os.path.join(args.out, "sim", gid)
    todo = [(c, e) for c in cases for e in args.engines
            if not os.path.exists(os.path.join(args.out, "cases", c[0], e, "result.json"))]
    if todo and not os.path.exists(os.path.join(gdir, ".complete")):
        shutil.rmtree(gdir, ignore_errors=True)
        os.makedirs(gdir)
        code, wall = run([os.path.join(args.sim_bin, "vlma-sim")] + opts + ["--out", gdir, "--quiet"],
                         os.path.join(gdir, "sim.log"))
        if code != 0:
            raise RuntimeError(f"{gid}: vlma-sim failed (exit {code}), see {gdir}/sim.log")
        open(os.path.join(gdir, ".complete"), "w").write(f"{wall:.1f}\n")
    for (cid, route, target), engine in todo:
        case_dir = os.path.join(args.out, "cases", cid, engine)
        shutil.rmtree(case_dir, ignore_errors=True)
        os.makedirs(case_dir)
        res = measure(case_dir, gdir, target, args.engines[engine], args)
        res.update({"id": cid, "engine": engine, "route": route, "group": gid, "sim": " ".join(opts)})
        with open(os.path.join(case_dir, "result.json"), "w") as f:
            json.dump(res, f, indent=1)
    if not args.keep_sim and os.path.isdir(gdir):
        shutil.rmtree(gdir, ignore_errors=True)
    return gid


def load_results(args):
    out = []
    root = os.path.join(args.out, "cases")
    for cid in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        for engine in sorted(os.listdir(os.path.join(root, cid))):
            p = os.path.join(root, cid, engine, "result.json")
            if os.path.exists(p):
                out.append(json.load(open(p)))
    return out


def fmt(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def table(results):
    lines = []
    cols = ("poses", "position", "x", "y", "z", "rotation", "rx", "ry", "rz", "nees", "sigma_median_m", "error_rms_m")
    head = "| engine | case | " + " | ".join(cols) + " | supported poses: position |"
    lines += [head, "|" + "---|" * (len(cols) + 3)]
    pooled = {}
    for r in sorted(results, key=lambda r: (r["engine"], r["id"])):
        a = r.get("all")
        if not a:
            lines.append(f"| {r['engine']} | {r['id']} | {r['status']} |")
            continue
        s = r.get("supported")
        lines.append(f"| {r['engine']} | {r['id']} | {a['poses']} | " +
                     " | ".join(fmt(a[c], 4 if c.endswith("_m") else 3) for c in cols[1:]) +
                     f" | {fmt(s['position']) if s else '-'} |")
        pooled.setdefault(r["engine"], []).append(r)
    lines.append("")
    lines.append("| engine | pairs | poses | position | x | y | z | rotation | rx | ry | rz | NEES | supported: poses, position | "
                 "not supported: poses, position | worst pair (position) |")
    lines.append("|" + "---|" * 15)
    for engine, rs in pooled.items():
        def pool(key, which):
            num = sum(r[which][key] * r[which]["poses"] for r in rs if r.get(which))
            den = sum(r[which]["poses"] for r in rs if r.get(which))
            return (num / den if den else None), den
        vals = [pool(k, "all")[0] for k in ("position", "x", "y", "z", "rotation", "rx", "ry", "rz", "nees")]
        sp, sn = pool("position", "supported")
        up, un = pool("position", "not_supported")
        worst = min(rs, key=lambda r: r["all"]["position"])
        lines.append(f"| {engine} | {len(rs)} | {pool('position', 'all')[1]} | " + " | ".join(fmt(v) for v in vals) +
                     f" | {sn}, {fmt(sp)} | {un}, {fmt(up)} | {worst['id']} {fmt(worst['all']['position'])} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--bin", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "build", "bin"))
    ap.add_argument("--engine", action="append", default=[], help="NAME=BINDIR (several: side by side)")
    ap.add_argument("--sim-bin", default=None, help="vlma-sim's folder (default --bin)")
    ap.add_argument("--scenes", default="lab,bridge")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--duration", type=float, default=30)
    ap.add_argument("--camera-rate", type=float, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep-sim", action="store_true")
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args()
    args.scenes = args.scenes.split(",")
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.engines = dict(e.split("=", 1) for e in args.engine) or {"vlma": args.bin}
    args.sim_bin = args.sim_bin or next(iter(args.engines.values()))
    os.makedirs(args.out, exist_ok=True)
    if not args.report:
        gs = groups(args)
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as ex:
            for fut in concurrent.futures.as_completed([ex.submit(run_group, g, o, c, args) for g, o, c in gs]):
                print(f"done {fut.result()}", file=sys.stderr, flush=True)
    results = load_results(args)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(results, f, indent=1)
    text = table(results)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
