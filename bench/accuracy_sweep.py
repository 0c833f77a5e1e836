#!/usr/bin/env python3
"""Accuracy sweep: VLMA over seeds, scenes, routes, textures, drift and sensor variants.

    bench/accuracy_sweep.py --out DIR [--engine NAME=BINDIR ...] [--seeds 1-8] [--scenes lab,bridge]
                            [--duration 20] [--camera-rate 5] [--foreign-seeds 9-20] [--jobs 2]
                            [--threads 1] [--sim-bin DIR] [--eval-bin DIR] [--only SUBSTRING] [--keep-sim]
                            [--order spread|seed] [--simulated-only]
    bench/accuracy_sweep.py --out DIR --report        # tables from what is there

One simulator run per group emits the reference (session 0, route same) and the targets;
each target is aligned to the reference (`vlma align --no-map --quiet`) and evaluated against
the simulator's truth (`vlma evaluate --no-maps`: reference-local truth against each
reference pass). Groups: every seed x scene x texture {normal, low} x drift {1, 2} % with
targets walking same, reverse, shifted and partial routes plus one session of another
structure (it must end no_overlap); per seed x scene the variants darkness 0.5, lidar dropout
0.3 and changes many (normal texture, 1 % drift; targets same, reverse, shifted); and
2-session foreign pairs for more seeds. Resumable: a case with DIR/cases/<id>/result.json is not
re-run; a group's simulated sessions are deleted once its cases are done (--keep-sim keeps
them). Groups run in parallel (--jobs, at most 2 on this machine) under `nice -n 10`.

Several engines (--engine before=DIR --engine after=DIR) run side by side on the same
simulated sessions (DIR/cases/<case>/<engine>/). Per case: ATE rmse / p90 / max over the supported poses, rotation rmse and max, the fractions
of target poses placed and supported, relative poses kept, align wall time. A pose is
supported when the engine says so (OUT/pose_support.csv, status "supported"); an engine that
writes no support file (older builds) is judged by the same rule the engine uses: an accepted
relative pose (matches.csv, verdict accepted) within SUPPORT_GAP_S of the pose.

Results: DIR/results.json (every case), DIR/tables.md (summary, targets, worst cases, every
case). Standard-library python only.
"""

import argparse
import concurrent.futures
import csv
import datetime
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time

ROUTES = ["same", "reverse", "shifted", "partial"]
VARIANT_ROUTES = ["same", "reverse", "shifted"]
SUPPORT_GAP_S = 3.0  # the engine's default support rule (align/support.h), for older engines
TARGETS = {"rmse_good": 0.05, "rmse_all": 0.10, "pose_max": 0.20, "rot_rmse_deg": 0.2, "supported": 0.95}


def parse_range(text):
    out = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


# ------------------------------------------------------------------------------- groups

def groups(args):
    """(group id, simulator options, [(case id, route or None for foreign, target session index)])."""
    out = []
    common = ["--duration", str(args.duration), "--camera-rate", str(args.camera_rate)]
    for seed in args.seeds:
        for scene in args.scenes:
            base = ["--scene", scene, "--seed", str(seed)]
            # Reference + the four routes + a session of another structure (walking `same`).
            for texture in ("normal", "low"):
                for drift in (1, 2):
                    gid = f"{scene}-s{seed}-{texture}-d{drift}"
                    cases = [(f"{gid}-{route}", route, i + 1) for i, route in enumerate(ROUTES)]
                    cases.append((f"{gid}-foreign", None, len(ROUTES) + 1))
                    opts = base + ["--sessions", str(len(ROUTES) + 2), "--route", "same," + ",".join(ROUTES) + ",same",
                                   "--foreign", "--texture", texture, "--drift", str(drift)]
                    out.append((gid, opts + common, cases))
            for name, extra in (("dark0.5", ["--darkness", "0.5"]), ("dropout0.3", ["--lidar-dropout", "0.3"]),
                                ("changes-many", ["--changes", "many"])):
                gid = f"{scene}-s{seed}-{name}"
                cases = [(f"{gid}-{route}", route, i + 1) for i, route in enumerate(VARIANT_ROUTES)]
                opts = base + ["--sessions", str(len(VARIANT_ROUTES) + 1), "--route", "same," + ",".join(VARIANT_ROUTES)]
                out.append((gid, opts + extra + common, cases))
    for k, seed in enumerate(args.foreign_seeds):
        scene = args.scenes[k % len(args.scenes)]
        gid = f"{scene}-s{seed}-foreign"
        out.append((gid, ["--scene", scene, "--seed", str(seed), "--sessions", "2", "--foreign"] + common,
                    [(f"{gid}-foreign", None, 1)]))
    if args.only:
        out = [(g, o, [c for c in cs if args.only in c[0]]) for g, o, cs in out]
        out = [g for g in out if g[2]]
    if args.simulated_only:
        out = [g for g in out if os.path.exists(os.path.join(args.out, "sim", g[0], ".complete"))]
    if args.order == "spread":
        # A fixed shuffle: a sweep stopped part-way (it is resumable) has sampled every seed,
        # scene, texture, drift and variant evenly instead of finishing the first seed.
        random.Random(14).shuffle(out)
    return out


# ------------------------------------------------------------------------- measurement

def run(cmd, log, cwd=None):
    t0 = time.monotonic()
    with open(log, "w") as f:
        r = subprocess.run(["nice", "-n", "10"] + cmd, stdout=f, stderr=subprocess.STDOUT, cwd=cwd)
    return r.returncode, time.monotonic() - t0


def read_tum_stamps(path):
    stamps = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                stamps.append(float(line.split()[0]))
    return stamps


def percentile(values, q):
    if not values:
        return None
    v = sorted(values)
    k = (len(v) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


def rms(values):
    return math.sqrt(sum(x * x for x in values) / len(values)) if values else None


def support_status(out_dir, stamps):
    """{stamp_s: status} from the engine's pose_support.csv, else by the gap rule."""
    path = os.path.join(out_dir, "pose_support.csv")
    if os.path.exists(path):
        with open(path) as f:
            return {round(float(r["target_time_s"]), 6): r["status"] for r in csv.DictReader(f)}, "engine"
    accepted = []
    with open(os.path.join(out_dir, "matches.csv")) as f:
        for r in csv.DictReader(f):
            if r["verdict"] == "accepted":
                accepted.append(int(r["target_time_ns"]) * 1e-9)
    accepted.sort()
    out = {}
    for t in stamps:
        gap = min((abs(t - a) for a in accepted), default=math.inf)
        if gap <= SUPPORT_GAP_S:
            out[round(t, 6)] = "supported"
        elif accepted and accepted[0] <= t <= accepted[-1]:
            out[round(t, 6)] = "unsupported"
        else:
            out[round(t, 6)] = "extrapolated"
    return out, "gap rule (matches.csv)"


def measure(case_dir, sim_dir, target, route, bin_dir, args):
    ref = os.path.join(sim_dir, "session_0")
    tgt = os.path.join(sim_dir, f"session_{target}")
    out = os.path.join(case_dir, "align")
    os.makedirs(out, exist_ok=True)
    code, wall = run([os.path.join(bin_dir, "vlma"), "align", "--reference", ref, "--target", tgt, "--out", out,
                      "--no-map", "--quiet", "--threads", str(args.threads)], os.path.join(case_dir, "align.log"))
    res = {"route": route, "exit": code, "wall_s": round(wall, 2),
           "status": {0: "aligned", 3: "no_overlap"}.get(code, f"error (exit {code})")}
    try:
        with open(os.path.join(out, "report.json")) as f:
            rep = json.load(f)
        res["relative_poses"] = rep["counts"]["relative_poses"]
        res["message"] = rep.get("message", "")
    except (OSError, ValueError, KeyError):
        pass
    target_stamps = read_tum_stamps(os.path.join(tgt, "trajectory.tum"))
    res["target_poses"] = len(target_stamps)
    if code != 0:
        res["placed"] = 0.0
        res["supported"] = 0.0
        return res
    ecode, _ = run([os.path.join(args.eval_bin, "vlma"), "evaluate", "--reference", ref, "--target", tgt,
                    "--alignment", out, "--no-maps"], os.path.join(case_dir, "evaluate.log"))
    aligned = read_tum_stamps(os.path.join(out, "aligned_trajectory.tum"))
    status, source = support_status(out, aligned)
    res["support_source"] = source
    res["placed"] = len(aligned) / len(target_stamps)
    res["supported"] = sum(1 for s in status.values() if s == "supported") / len(target_stamps)
    res["extrapolated"] = sum(1 for s in status.values() if s == "extrapolated") / len(target_stamps)
    res["unsupported"] = sum(1 for s in status.values() if s == "unsupported") / len(target_stamps)
    if ecode != 0:
        res["evaluate_error"] = open(os.path.join(case_dir, "evaluate.log")).read()[-300:]
        return res
    with open(os.path.join(out, "evaluation.json")) as f:
        ev = json.load(f)
    res["ate_rmse_all"] = ev.get("ate_rmse_m")
    res["ate_max_all"] = ev.get("ate_max_m")
    res["ate_nearest_pass_rmse"] = ev.get("ate_nearest_pass_rmse_m")
    res["ambiguous_poses"] = ev.get("ate_ambiguous_poses")
    sup_err, sup_rot, uns_err, worst_t = [], [], [], None
    with open(os.path.join(out, "ate_errors.csv")) as f:
        for r in csv.DictReader(f):
            t = float(r["target_time_s"])
            e = float(r["error_m"])
            rot = float(r.get("rotation_error_deg", "nan"))
            if status.get(round(t, 6), "supported") == "supported":
                sup_err.append(e)
                sup_rot.append(rot)
                if worst_t is None or e > worst_t[1]:
                    worst_t = (t - target_stamps[0], e)
            else:
                uns_err.append(e)
    res["evaluated_supported"] = len(sup_err)
    if sup_err:
        res["ate_rmse"] = rms(sup_err)
        res["ate_p90"] = percentile(sup_err, 0.9)
        res["ate_max"] = max(sup_err)
        res["worst_pose_at_s"] = round(worst_t[0], 1)
        res["rot_rmse_deg"] = rms(sup_rot)
        res["rot_max_deg"] = max(sup_rot)
    if uns_err:
        res["ate_max_unsupported"] = max(uns_err)
    return res


def result_path(args, cid, engine):
    return os.path.join(args.out, "cases", cid, engine, "result.json")


def run_group(gid, sim_opts, cases, args):
    gdir = os.path.join(args.out, "sim", gid)
    todo = [(c, e) for c in cases for e in args.engines if not os.path.exists(result_path(args, c[0], e))]
    if not todo:
        return gid, 0
    if not os.path.exists(os.path.join(gdir, ".complete")):
        shutil.rmtree(gdir, ignore_errors=True)
        os.makedirs(gdir)
        code, wall = run([os.path.join(args.sim_bin, "vlma-sim")] + sim_opts + ["--out", gdir, "--quiet"],
                         os.path.join(gdir, "sim.log"))
        if code != 0:
            raise RuntimeError(f"{gid}: vlma-sim failed (exit {code}), see {gdir}/sim.log")
        with open(os.path.join(gdir, ".complete"), "w") as f:
            f.write(f"{wall:.1f}\n")
    with open(os.path.join(gdir, "scenario.json")) as f:
        scenario = json.load(f)
    for (cid, route, target), engine in todo:
        case_dir = os.path.join(args.out, "cases", cid, engine)
        shutil.rmtree(case_dir, ignore_errors=True)
        os.makedirs(case_dir)
        res = measure(case_dir, gdir, target, route, args.engines[engine], args)
        res.update({"id": cid, "engine": engine, "group": gid, "foreign": route is None, "sim": " ".join(sim_opts)})
        sess = scenario["session_list"][target]
        res["target_drift_max_m"] = sess.get("drift_max_error_m")
        res["reference_drift_max_m"] = scenario["session_list"][0].get("drift_max_error_m")
        with open(os.path.join(case_dir, "result.json.tmp"), "w") as f:
            json.dump(res, f, indent=1)
        os.replace(os.path.join(case_dir, "result.json.tmp"), os.path.join(case_dir, "result.json"))
    if not args.keep_sim:
        shutil.rmtree(gdir, ignore_errors=True)
    return gid, len(todo)


# ------------------------------------------------------------------------------ report

def fmt(v, nd=3):
    return "—" if v is None else f"{v:.{nd}f}"


def load_results(out, engine):
    results = []
    cdir = os.path.join(out, "cases")
    for cid in sorted(os.listdir(cdir)) if os.path.isdir(cdir) else []:
        p = os.path.join(cdir, cid, engine, "result.json")
        if os.path.exists(p):
            with open(p) as f:
                results.append(json.load(f))
    return results


def variant_of(r):
    return r["group"].split("-", 2)[2]


TARGET_ROWS = {}


def engines_present(out):
    names = set()
    cdir = os.path.join(out, "cases")
    for cid in os.listdir(cdir) if os.path.isdir(cdir) else []:
        for e in os.listdir(os.path.join(cdir, cid)):
            if os.path.exists(os.path.join(cdir, cid, e, "result.json")):
                names.add(e)
    return sorted(names)


def report(args):
    meta = {}
    if os.path.exists(os.path.join(args.out, "command.json")):
        with open(os.path.join(args.out, "command.json")) as f:
            meta = json.load(f)
    head = ["# Accuracy sweep", ""]
    for k in ("command", "commit", "engines", "eval_binaries", "date", "host"):
        if k in meta:
            head.append(f"- {k}: {meta[k]}")
    every, shown, results_all = [], [], {}
    engines = engines_present(args.out)
    common = None
    if args.common and len(engines) > 1:
        ids = [{r["id"] for r in load_results(args.out, e)} for e in engines]
        common = set.intersection(*ids)
        head.append(f"- cases: only the {len(common)} cases every engine measured (--common)")
    for engine in engines:
        results = load_results(args.out, engine)
        if common is not None:
            results = [r for r in results if r["id"] in common]
        results_all[engine] = results
        summary, cases = report_engine(engine, results, args)
        shown += summary
        every += cases
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(results_all, f, indent=1)
    if len(TARGET_ROWS) > 1:
        names = list(TARGET_ROWS)
        side = ["# Targets side by side", "", "| target | " + " | ".join(f"`{e}`" for e in names) + " |",
                "|---|" + "---:|" * len(names)]
        for k, (label, _) in enumerate(TARGET_ROWS[names[0]]):
            side.append(f"| {label} | " + " | ".join(TARGET_ROWS[e][k][1] for e in names) + " |")
        shown = side + [""] + shown
    with open(os.path.join(args.out, "tables.md"), "w") as f:
        f.write("\n".join(head + [""] + shown + every) + "\n")
    print("\n".join(head + [""] + shown))


def report_engine(engine, results, args):
    main = [r for r in results if not r["foreign"]]
    foreign = [r for r in results if r["foreign"]]
    lines = [f"# Engine `{engine}`", "", f"{len(main)} overlapping cases + {len(foreign)} foreign", ""]

    def ok(r):
        return r["status"] == "aligned" and r.get("ate_rmse") is not None

    aligned = [r for r in main if ok(r)]
    n = len(main)
    good = sum(1 for r in aligned if r["ate_rmse"] <= TARGETS["rmse_good"])
    within = sum(1 for r in aligned if r["ate_rmse"] <= TARGETS["rmse_all"])
    pose_ok = sum(1 for r in aligned if r["ate_max"] <= TARGETS["pose_max"])
    rot_ok = sum(1 for r in aligned if r["rot_rmse_deg"] <= TARGETS["rot_rmse_deg"])
    sup_cases = [r for r in main if r["route"] in ("same", "reverse", "shifted")]
    sup_ok = sum(1 for r in sup_cases if r.get("supported", 0) >= TARGETS["supported"])
    false_al = sum(1 for r in foreign if r["status"] == "aligned")
    targets = [("aligned (not no_overlap / error)", f"{len(aligned)} / {n}"),
               ("ATE rmse <= 0.05 m (>= 90 % of cases)", f"{good} / {n} ({100 * good / max(1, n):.1f} %)"),
               ("ATE rmse <= 0.10 m (all)", f"{within} / {n}"),
               ("every supported pose <= 0.20 m", f"{pose_ok} / {n}"),
               ("rotation rmse <= 0.2 deg", f"{rot_ok} / {n}"),
               (">= 95 % of poses supported (same / reverse / shifted)", f"{sup_ok} / {len(sup_cases)}"),
               ("foreign sessions refused (0 false alignments)", f"{len(foreign) - false_al} / {len(foreign)}")]
    TARGET_ROWS[engine] = targets
    lines += ["## Targets", "", "| target | cases meeting it |", "|---|---:|"]
    lines += [f"| {k} | {v} |" for k, v in targets] + [""]

    lines += ["## By variant and route", "",
              "Medians and worst values over the seeds x scenes of each row; ATE and rotation over supported poses.",
              "",
              "| variant | route | cases | aligned | ATE rmse median / worst (m) | ATE p90 worst | pose max worst (m) "
              "| rot rmse median / worst (deg) | supported median / min | relative poses median | wall median (s) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    keys = sorted({(variant_of(r), r["route"]) for r in main},
                  key=lambda k: (k[0], ROUTES.index(k[1]) if k[1] in ROUTES else 9))
    for v, route in keys:
        rs = [r for r in main if variant_of(r) == v and r["route"] == route]
        al = [r for r in rs if ok(r)]

        def col(key, rows=al):
            return [r[key] for r in rows if r.get(key) is not None]

        lines.append(
            f"| {v} | {route} | {len(rs)} | {len(al)} | {fmt(percentile(col('ate_rmse'), 0.5))} / "
            f"{fmt(max(col('ate_rmse'), default=None))} | {fmt(max(col('ate_p90'), default=None))} | "
            f"{fmt(max(col('ate_max'), default=None))} | {fmt(percentile(col('rot_rmse_deg'), 0.5), 3)} / "
            f"{fmt(max(col('rot_rmse_deg'), default=None), 3)} | {fmt(percentile(col('supported', rs), 0.5), 2)} / "
            f"{fmt(min(col('supported', rs), default=None), 2)} | {fmt(percentile(col('relative_poses', rs), 0.5), 0)} | "
            f"{fmt(percentile(col('wall_s', rs), 0.5), 1)} |")
    lines.append("")

    def badness(r):
        if not ok(r):
            return 1e9
        return max(r["ate_rmse"] / TARGETS["rmse_good"], r["ate_max"] / TARGETS["pose_max"],
                   r["rot_rmse_deg"] / TARGETS["rot_rmse_deg"])

    lines += ["## Worst cases", "",
              "| case | status | ATE rmse | p90 | max (at s) | rot rmse / max (deg) | supported | relative poses | message |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in sorted(main, key=badness, reverse=True)[:args.worst]:
        lines.append(f"| {r['id']} | {r['status']} | {fmt(r.get('ate_rmse'))} | {fmt(r.get('ate_p90'))} | "
                     f"{fmt(r.get('ate_max'))} ({r.get('worst_pose_at_s', '—')}) | {fmt(r.get('rot_rmse_deg'))} / "
                     f"{fmt(r.get('rot_max_deg'))} | {fmt(r.get('supported'), 2)} | {r.get('relative_poses', '—')} | "
                     f"{r.get('message', '')[:80]} |")
    lines.append("")
    if foreign:
        lines += ["## Foreign sessions", "",
                  f"{len(foreign)} pairs whose target is another structure: {len(foreign) - false_al} no_overlap, "
                  f"{false_al} aligned (false alignments)" +
                  (": " + ", ".join(r["id"] for r in foreign if r["status"] == "aligned") if false_al else "") + ".", ""]
    summary = lines
    lines = [f"## Every case (`{engine}`)", "",
              "| case | status | ATE rmse | p90 | max | rot rmse | rot max | placed | supported | extrapolated | "
              "unsupported | relative | ambiguous | wall (s) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['id']} | {r['status']} | {fmt(r.get('ate_rmse'))} | {fmt(r.get('ate_p90'))} | "
                     f"{fmt(r.get('ate_max'))} | {fmt(r.get('rot_rmse_deg'))} | {fmt(r.get('rot_max_deg'))} | "
                     f"{fmt(r.get('placed'), 2)} | {fmt(r.get('supported'), 2)} | {fmt(r.get('extrapolated'), 2)} | "
                     f"{fmt(r.get('unsupported'), 2)} | {r.get('relative_poses', '—')} | {r.get('ambiguous_poses', '—')} | "
                     f"{fmt(r.get('wall_s'), 1)} |")
    return summary, lines + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--foreign-seeds", default="9-20",
                    help="extra 2-session foreign pairs (each main group also has one foreign target)")
    ap.add_argument("--camera-rate", type=float, default=5,
                    help="Hz; 5 = the rate of the pipeline's query images, half the simulation cost of 10")
    ap.add_argument("--scenes", default="lab,bridge")
    ap.add_argument("--duration", type=float, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="vlma align --threads")
    ap.add_argument("--engine", action="append", default=[], metavar="NAME=BINDIR",
                    help="a vlma build to align with (repeatable: engines run side by side on the same "
                         "simulated sessions); default vlma=${VLMA_BUILD_DIR:-build}/bin")
    ap.add_argument("--sim-bin", default=None, help="folder of vlma-sim (default: the last engine's)")
    ap.add_argument("--eval-bin", default=None, help="folder of the vlma used to evaluate (default: the last engine's)")
    ap.add_argument("--only", default=None, help="only cases whose id contains this")
    ap.add_argument("--keep-sim", action="store_true")
    ap.add_argument("--order", choices=["spread", "seed"], default="spread",
                    help="spread: groups in a fixed shuffled order (a partial run samples every axis); "
                         "seed: seed by seed")
    ap.add_argument("--simulated-only", action="store_true",
                    help="only groups whose simulated sessions are kept in OUT/sim (--keep-sim of an earlier run), "
                         "e.g. to add an engine to the cases an earlier run measured")
    ap.add_argument("--report", action="store_true", help="only write the tables")
    ap.add_argument("--common", action="store_true",
                    help="tables over the cases every engine measured (engines compared on the same cases)")
    ap.add_argument("--worst", type=int, default=10)
    args = ap.parse_args()
    args.seeds = parse_range(args.seeds)
    args.foreign_seeds = parse_range(args.foreign_seeds) if args.foreign_seeds else []
    args.scenes = args.scenes.split(",")
    args.out = os.path.abspath(args.out)
    if not args.engine:
        args.engine = ["vlma=" + os.path.join(os.environ.get("VLMA_BUILD_DIR", "build"), "bin")]
    args.engines = {}
    for e in args.engine:
        name, _, path = e.partition("=")
        if not name or not path or "/" in name:
            ap.error(f"--engine {e}: expected NAME=BINDIR")
        args.engines[name] = os.path.abspath(path)
    last = list(args.engines.values())[-1]
    args.sim_bin = os.path.abspath(args.sim_bin) if args.sim_bin else last
    args.eval_bin = os.path.abspath(args.eval_bin) if args.eval_bin else last
    if args.jobs < 1 or args.jobs > 2:
        ap.error("--jobs must be 1 or 2 (a shared 2-core machine)")
    os.makedirs(args.out, exist_ok=True)
    if args.report:
        report(args)
        return 0
    bins = [os.path.join(b, "vlma") for b in args.engines.values()]
    for b in bins + [os.path.join(args.sim_bin, "vlma-sim"), os.path.join(args.eval_bin, "vlma")]:
        if not os.access(b, os.X_OK):
            ap.error(f"{b} missing: build it (cmake --build build --target vlma vlma-sim)")
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    commit = subprocess.run(["git", "-C", repo, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", repo, "status", "--porcelain"], capture_output=True, text=True).stdout
    meta = {"command": " ".join(sys.argv), "commit": commit + (" (uncommitted changes)" if dirty.strip() else ""),
            "engines": {}, "eval_binaries": args.eval_bin,
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "host": f"{os.cpu_count()} cores, load at start {open('/proc/loadavg').read().split()[:3]}"}
    for name, b in args.engines.items():
        stamp = os.path.join(b, "COMMIT")
        meta["engines"][name] = b + (" (" + open(stamp).read().strip() + ")" if os.path.exists(stamp) else "")
    with open(os.path.join(args.out, "command.json"), "w") as f:
        json.dump(meta, f, indent=1)
    todo = groups(args)
    total = sum(len(c) for _, _, c in todo) * len(args.engines)
    print(f"accuracy sweep: {len(todo)} groups, {total} cases -> {args.out}", flush=True)
    t0 = time.monotonic()
    done = 0
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(run_group, g, o, c, args): g for g, o, c in todo}
        for fut in concurrent.futures.as_completed(futures):
            try:
                gid, ran = fut.result()
            except Exception as e:  # keep going: the other groups still count
                print(f"  FAILED {futures[fut]}: {e}", flush=True)
                continue
            done += 1
            print(f"  [{done}/{len(todo)}] {gid}: {ran} cases ({time.monotonic() - t0:.0f} s)", flush=True)
    report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
