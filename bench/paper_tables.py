#!/usr/bin/env python3
"""Collects the outputs of bench/paper_tables.sh into DIR/tables.md and DIR/summary.json.

usage: paper_tables.py DIR

Reads DIR/command.txt, DIR/<scene>/sessions/scenario.json, DIR/<scene>/pair_0_<t>/<run>/
{run.json, report.json, evaluation.json} and DIR/<scene>/registration_0_<t>/{pair.json,
bench.json}. Standard library only.
"""
import json
import math
import os
import sys

SCENES = ["lab", "bridge"]
PREFIX = {"lab": "SL", "bridge": "CB"}
MAIN = ["gicp", "vma", "lma", "vlma-rigid", "vlma"]
LABEL = {
    "gicp": "GICP (whole map)",
    "vma": "VMA",
    "lma": "LMA",
    "vlma-rigid": "VLMA rigid",
    "vlma": "VLMA (ours)",
    "vlma_no-sc": "VLMA, no ScanContext filter",
    "vlma_no-verify": "VLMA, no geometric verification",
    "vlma_no-sc_no-verify": "VLMA, neither",
    "vlma_no-lr": "VLMA, no lidar retrieval",
}
ORDER = MAIN + ["vlma_no-sc", "vlma_no-verify", "vlma_no-sc_no-verify", "vlma_no-lr"]
# (run, SC filter, geometric verification, lidar retrieval), the paper's table order
ABLATION = [
    ("vlma_no-sc_no-verify", False, False, True),
    ("vlma_no-verify", True, False, True),
    ("vlma_no-sc", False, True, True),
    ("vlma", True, True, True),
    ("vlma_no-lr", True, True, False),
]


def load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def fmt(v, digits):
    if v is None:
        return "—"
    return f"{v:.{digits}f}"


def mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def collect(root):
    data = {"scenes": {}}
    for scene in SCENES:
        sdir = os.path.join(root, scene)
        if not os.path.isdir(sdir):
            continue
        sc = {"pairs": {}, "sessions": [], "scenario": load(os.path.join(sdir, "sessions", "scenario.json")),
              "sim": load(os.path.join(sdir, "sim_run.json"))}
        for i in range(3):
            sess = os.path.join(sdir, "sessions", f"session_{i}")
            if not os.path.isdir(sess):
                continue

            def count(sub):
                d = os.path.join(sess, sub)
                return len(os.listdir(d)) if os.path.isdir(d) else 0

            sc["sessions"].append({"index": i, "scans": count("scans"), "images": count("images")})
        for target in (1, 2):
            pdir = os.path.join(sdir, f"pair_0_{target}")
            pair = {"name": f"{PREFIX[scene]}1-{PREFIX[scene]}{target + 1}", "runs": {}}
            for run in ORDER:
                rd = os.path.join(pdir, run)
                if not os.path.isdir(rd):
                    continue
                info = load(os.path.join(rd, "run.json")) or {}
                report = load(os.path.join(rd, "report.json"))
                ev = load(os.path.join(rd, "evaluation.json")) if info.get("align_exit") == 0 else None
                if report:
                    status = report["status"]
                elif "align_exit" in info:
                    status = f"error (exit {info['align_exit']})"
                else:
                    status = "not finished"
                if info.get("align_exit") == 0 and info.get("evaluate_exit") not in (0, None):
                    status += f", evaluate exit {info.get('evaluate_exit')}"
                error = report.get("message", "") if report and report.get("status") != "aligned" else ""
                if not report:
                    try:
                        with open(os.path.join(rd, "align.log")) as f:
                            lines = [ln.strip() for ln in f if ln.strip()]
                        error = lines[-1] if lines else ""
                    except OSError:
                        pass
                pair["runs"][run] = {"run": info, "status": status, "report": report, "evaluation": ev,
                                     "error": error}
            reg = os.path.join(sdir, f"registration_0_{target}")
            pair["registration"] = {"pair": load(os.path.join(reg, "pair.json")),
                                    "bench": load(os.path.join(reg, "bench.json"))}
            sc["pairs"][target] = pair
        data["scenes"][scene] = sc
    return data


def metric(run, key):
    if not run or not run.get("evaluation"):
        return None
    return run["evaluation"].get(key)


def short_status(run):
    if not run:
        return "not run"
    s = run["status"]
    if run.get("report") and s == "aligned":
        s += f" ({run['report']['counts']['relative_poses']} rel.)"
    return s


def best_marks(values, larger_is_better):
    present = [v for v in values if v is not None]
    if not present:
        return [False] * len(values)
    b = max(present) if larger_is_better else min(present)
    return [v is not None and v == b for v in values]


def table_paper(scene, sc, out):
    pairs = [sc["pairs"][t] for t in sorted(sc["pairs"])]
    head = "| method |" + "".join(f" {p['name']} ASD | AVD | P2P (m) | ATE rmse (m) | status |" for p in pairs)
    out.append(head)
    out.append("|---|" + "---:|---:|---:|---:|---|" * len(pairs))
    cells = {m: [] for m in MAIN}
    for p in pairs:
        cols = {}
        for key, digits, larger in (("asd", 1, True), ("avd", 1, True), ("p2p_m", 4, False),
                                    ("ate_rmse_m", 3, False)):
            vals = [metric(p["runs"].get(m), key) for m in MAIN]
            marks = best_marks(vals, larger)
            cols[key] = [(f"**{fmt(v, digits)}**" if mk else fmt(v, digits)) for v, mk in zip(vals, marks)]
        for i, m in enumerate(MAIN):
            cells[m] += [cols["asd"][i], cols["avd"][i], cols["p2p_m"][i], cols["ate_rmse_m"][i],
                         short_status(p["runs"].get(m))]
    for m in MAIN:
        out.append(f"| {LABEL[m]} | " + " | ".join(cells[m]) + " |")


def all_pairs(data):
    for scene, sc in data["scenes"].items():
        for t in sorted(sc["pairs"]):
            yield scene, sc["pairs"][t]


def table_ablation(data, out):
    pairs = list(all_pairs(data))
    names = [p["name"] for _, p in pairs]
    out.append("| SC | Geo. | lidar retrieval | MASD | MAVD | mean P2P (m) | mean ATE rmse (m) | aligned |"
               + "".join(f" ATE {n} |" for n in names))
    out.append("|:-:|:-:|:-:|---:|---:|---:|---:|:-:|" + "---:|" * len(names))
    for run, sc_on, geo_on, lr_on in ABLATION:
        runs = [p["runs"].get(run) for _, p in pairs]
        aligned = sum(1 for r in runs if r and r["status"] == "aligned")
        ck = lambda b: "✓" if b else "-"
        out.append(
            f"| {ck(sc_on)} | {ck(geo_on)} | {ck(lr_on)} | {fmt(mean(metric(r, 'asd') for r in runs), 1)} | "
            f"{fmt(mean(metric(r, 'avd') for r in runs), 1)} | {fmt(mean(metric(r, 'p2p_m') for r in runs), 4)} | "
            f"{fmt(mean(metric(r, 'ate_rmse_m') for r in runs), 3)} | {aligned}/{len(runs)} |"
            + "".join(f" {fmt(metric(r, 'ate_rmse_m'), 3)} |" for r in runs))


def table_rigid(data, out):
    out.append("| method | map pair | ASD | AVD | P2P (m) | ATE rmse (m) | ATE max (m) | relative poses | transform |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---|")
    for run, label in (("vlma-rigid", "Rigid"), ("vlma", "Non-rigid")):
        for _, p in all_pairs(data):
            r = p["runs"].get(run)
            rep = r.get("report") if r else None
            rel = rep["counts"]["relative_poses"] if rep else None
            kind = (rep.get("transform") or {}).get("kind", "—") if rep else "—"
            out.append(f"| {label} | {p['name']} | {fmt(metric(r, 'asd'), 1)} | {fmt(metric(r, 'avd'), 1)} | "
                       f"{fmt(metric(r, 'p2p_m'), 4)} | {fmt(metric(r, 'ate_rmse_m'), 3)} | "
                       f"{fmt(metric(r, 'ate_max_m'), 3)} | {rel if rel is not None else '—'} | {kind} |")


def table_timings(data, out):
    pairs = list(all_pairs(data))
    # Stage order as the pipeline reports it: the longest stage list first, then any others.
    lists = [[st["name"] for st in (r.get("report") or {}).get("stages", [])]
             for _, p in pairs for r in p["runs"].values()]
    stages = []
    for names in sorted(lists, key=len, reverse=True):
        for n in names:
            if n not in stages:
                stages.append(n)
    out.append("Mean over the map pairs of each stage's time (ms, from report.json), the pipeline's total, the "
               "`vlma align` wall time (load + pipeline + outputs) and the `vlma evaluate` wall time (maps at 5 cm, "
               "density and P2P; runs whose aligned trajectory was byte-identical to an earlier run's of the pair "
               "reuse its evaluation and are left out of that mean), seconds.")
    out.append("")
    out.append("| method |" + "".join(f" {s} |" for s in stages) + " total (ms) | align wall (s) | evaluate wall (s) |")
    out.append("|---|" + "---:|" * (len(stages) + 3))
    for run in ORDER:
        rows = [p["runs"].get(run) for _, p in pairs]
        rows = [r for r in rows if r]
        if not rows:
            continue
        per_stage = []
        for s in stages:
            vals = []
            for r in rows:
                for st in (r.get("report") or {}).get("stages", []):
                    if st["name"] == s:
                        vals.append(st["time_ms"])
            per_stage.append(fmt(mean(vals), 0))
        total = mean((r.get("report") or {}).get("total_time_ms") for r in rows)
        wall = mean(r["run"].get("align_wall_s") for r in rows)
        ev = mean(r["run"].get("evaluate_wall_s") for r in rows
                  if r["run"].get("evaluate_exit") == 0 and not r["run"].get("evaluation_reused_from"))
        out.append(f"| {LABEL[run]} | " + " | ".join(per_stage) + f" | {fmt(total, 0)} | {fmt(wall, 1)} | {fmt(ev, 1)} |")
    out.append("")
    out.append("Per run: `vlma align` wall time, s (status).")
    out.append("")
    out.append("| method |" + "".join(f" {p['name']} |" for _, p in pairs))
    out.append("|---|" + "---:|" * len(pairs))
    for run in ORDER:
        cells = []
        for _, p in pairs:
            r = p["runs"].get(run)
            cells.append(f"{fmt(r['run'].get('align_wall_s'), 1)} ({r['status']})" if r else "—")
        out.append(f"| {LABEL[run]} | " + " | ".join(cells) + " |")


def table_registration(data, out):
    out.append("| aggregates | points tgt / src | true offset | guess off by | PCL ms | vlma 1t ms | vlma 2t ms | "
               "PCL / vlma 1t | PCL / vlma 2t | PCL err (cm / deg) | vlma 1t err (cm / deg) | vlma 2t err (cm / deg) |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for _, p in all_pairs(data):
        b = p["registration"].get("bench")
        pr = p["registration"].get("pair")
        if not b:
            out.append(f"| {p['name']} | failed (see registration_0_*/ logs) |" + " |" * 10)
            continue
        m = {x["name"]: x for x in b["methods"]}
        pcl = m.get("PCL GICP")
        v1 = m.get("vlma GICP, 1 thread")
        v2 = m.get("vlma GICP, 2 threads")

        def err(x):
            conv = "" if x["converged"] else ", not conv."
            return f"{x['translation_error_m'] * 100:.2f} / {x['rotation_error_deg']:.3f}{conv}"

        times = (f"t {pr['target_time_s']:.1f} s / {pr['reference_time_s']:.1f} s" if pr else "")
        out.append(
            f"| {p['name']} ({times}) | {b['target_points']} / {b['source_points']} | "
            f"{b['true_translation_m']:.2f} m, {b['true_rotation_deg']:.1f}° | "
            f"{b['guess_translation_error_m']:.2f} m, {b['guess_rotation_error_deg']:.1f}° | "
            f"{pcl['median_ms']:.1f} | {v1['median_ms']:.1f} | {v2['median_ms']:.1f} | "
            f"{pcl['median_ms'] / v1['median_ms']:.2f}x | {pcl['median_ms'] / v2['median_ms']:.2f}x | "
            f"{err(pcl)} | {err(v1)} | {err(v2)} |")


def rigid_inverse(m):
    r = [[m[j][i] for j in range(3)] for i in range(3)]
    t = [-sum(r[i][k] * m[k][3] for k in range(3)) for i in range(3)]
    return [r[0] + [t[0]], r[1] + [t[1]], r[2] + [t[2]], [0.0, 0.0, 0.0, 1.0]]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def offset(m):
    """(translation norm m, yaw deg) of a 4x4 rigid transform."""
    return (math.sqrt(sum(m[i][3] ** 2 for i in range(3))), math.degrees(math.atan2(m[1][0], m[0][0])))


def table_sessions(data, out):
    out.append("| session | route | scans | images | path (m) | drift max (m) | changed objects | "
               "T_world_asset offset (m / yaw deg) | world offset to session_0 (m / yaw deg) |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for scene, sc in data["scenes"].items():
        per = (sc.get("scenario") or {}).get("session_list") or []
        for i, info in enumerate(per):
            m = info.get("T_world_asset")
            own = offset(m) if m else None
            rel = offset(matmul(per[0]["T_world_asset"], rigid_inverse(m))) if m and i > 0 else None
            out.append(f"| {PREFIX[scene]}{i + 1} ({scene} session_{i}) | {info.get('route', '—')} | "
                       f"{info.get('scans', '—')} | {info.get('images', '—')} | {fmt(info.get('path_length_m'), 1)} | "
                       f"{fmt(info.get('drift_max_error_m'), 2)} | {info.get('changed_objects', '—')} | "
                       f"{f'{own[0]:.1f} / {own[1]:.0f}' if own else '—'} | "
                       f"{f'{rel[0]:.1f} / {rel[1]:.0f}' if rel else '—'} |")


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    root = sys.argv[1]
    data = collect(root)
    out = ["# Paper comparison (bench/paper_tables.sh)", ""]
    try:
        with open(os.path.join(root, "command.txt")) as f:
            out += ["```"] + f.read().rstrip().splitlines() + ["```", ""]
    except OSError:
        pass
    out += ["Pairs are reference-target as in the paper (SL1-SL2: lab session_0 reference, session_1 "
            "target). ASD/AVD at R = 0.2 m on the merged maps (5 cm voxels), P2P = mean distance of aligned "
            "target map points to the nearest reference point, ATE = rmse of the aligned target trajectory "
            "against the reference-local truth (`vlma evaluate`). — = no alignment to evaluate. Best per column "
            "in bold (main methods only).", ""]
    out += ["## Sessions", ""]
    table_sessions(data, out)
    for scene, sc in data["scenes"].items():
        out += ["", f"## (a) Methods, {scene} ({PREFIX[scene]})", ""]
        table_paper(scene, sc, out)
    out += ["", "## (b) Outlier-rejection ablation (VLMA, all pairs)", "",
            "Means over the pairs that aligned (column `aligned`); the paper's MASD / MAVD.", ""]
    table_ablation(data, out)
    out += ["", "## (c) Rigid vs non-rigid", ""]
    table_rigid(data, out)
    out += ["", "## (d) Per-stage timings", ""]
    table_timings(data, out)
    out += ["", "## (e) Registration: PCL GICP vs vlma GICP on session aggregates", "",
            "2R+1 = 37-scan aggregates (bench/dump_aggregate, 5 cm voxels, then 0.15 m in the bench) around the "
            "truly closest scan pair of reference and target, each in its middle scan's frame; median of the "
            "repeats; errors against the ground-truth transform.", ""]
    table_registration(data, out)
    failures = [(p["name"], LABEL[run], r["status"], r["error"]) for _, p in all_pairs(data)
                for run, r in p["runs"].items() if r["status"] != "aligned"]
    if failures:
        out += ["", "## Runs that did not align", "", "| map pair | method | status | message |", "|---|---|---|---|"]
        for name, label, status, error in failures:
            out.append(f"| {name} | {label} | {status} | {error.replace('|', '/') if error else '—'} |")
    out.append("")
    with open(os.path.join(root, "tables.md"), "w") as f:
        f.write("\n".join(out))
    with open(os.path.join(root, "summary.json"), "w") as f:
        json.dump(data, f, indent=1)
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
