// change_score: scores `vlma changes` outputs (changes.json) of a simulated pair against the
// simulator's truth (scenario.json), for bench/change_bench.sh.
//
// Truth of the pair (reference r, target t), asset frame: objects whose state (bounding box
// or absent) differs between r and t (moved / removed = loss / added = gain), damage with
// geometry introduced in (r, t] (spall = loss of its depth, debris = gain of its height) and
// grown spalls (loss of the added depth). Texture-only damage is listed, never expected.
// Observed: each session has >= --min-points lidar returns (ground-truth poses, from within
// --max-range of the sensor) on the change's region (the intact face / cavity of a spall,
// the place of an object before and after). Scored set: geometric changes >= --min-magnitude
// deep or high and >= --min-across across that both sessions observed.
// A detection matches a truth change when its centre (mapped into the asset frame by the
// reference's local estimate-vs-truth transform, as the reference-local ATE does) lies within
// max(0.3 m, the change's radius) of the change's centre (moved: of either end).
// Precision counts the detections of the size class (magnitude >= --min-magnitude, or open =
// no opposite surface; extent >= --min-across) in observed places; a detection is false when
// it matches no truth change of any size.
#include <json/json.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "bench/flags.h"
#include "io/session.h"
#include "io/trajectory.h"

namespace {

namespace fs = std::filesystem;
using vlma::Pose;
using vlma::Session;
using vlma::Trajectory;

struct Args {
  fs::path sim;                 // simulator output (scenario.json, session_k)
  int reference = 0, target = 1;
  std::vector<fs::path> changes;  // changes.json files (first = the method under test)
  std::vector<std::string> labels;
  fs::path out_json;
  double min_magnitude = 0.03, min_across = 0.15, max_range = 15.0;
  int min_points = 10;
};

Json::Value ReadJson(const fs::path& p) {
  std::ifstream f(p);
  Json::Value v;
  Json::CharReaderBuilder b;
  std::string err;
  if (!Json::parseFromStream(b, f, &v, &err)) throw std::runtime_error(p.string() + ": " + err);
  return v;
}

Eigen::Vector3d Vec(const Json::Value& a) { return {a[0].asDouble(), a[1].asDouble(), a[2].asDouble()}; }
Eigen::AlignedBox3d Box(const Json::Value& b) {
  Eigen::AlignedBox3d box;
  if (b.isNull()) return box;
  box.extend(Vec(b["min"]));
  box.extend(Vec(b["max"]));
  return box;
}

struct Truth {
  std::string id, kind, cls;  // kind: loss | gain | moved; cls: object type, spall, debris, grown spall
  Eigen::Vector3d center = Eigen::Vector3d::Zero(), from = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  double radius = 0, magnitude = 0, across = 0;
  Eigen::AlignedBox3d before, after;  // objects
  bool texture_only = false;
  int ref_points = 0, tgt_points = 0;
  bool observed() const { return ref_points > 0 && tgt_points > 0; }
};

std::string Key(const Eigen::Vector3d& c) {
  char b[96];
  std::snprintf(b, sizeof b, "%.3f,%.3f,%.3f", c.x(), c.y(), c.z());
  return b;
}

/// The pair's truth from scenario.json.
std::vector<Truth> PairTruth(const Json::Value& scenario, int r, int t) {
  const Json::Value& list = scenario["session_list"];
  const Json::Value& R = list[r];
  const Json::Value& T = list[t];
  std::vector<Truth> out;
  // Objects: state per session (listed = changed against session 0).
  std::map<std::string, Json::Value> in_r, in_t;
  for (const auto& c : R["changes"]) in_r[c["id"].asString()] = c;
  for (const auto& c : T["changes"]) in_t[c["id"].asString()] = c;
  std::set<std::string> ids;
  for (const auto& [k, v] : in_r) ids.insert(k);
  for (const auto& [k, v] : in_t) ids.insert(k);
  for (const std::string& id : ids) {
    const auto state = [&](const std::map<std::string, Json::Value>& in, const std::map<std::string, Json::Value>& other,
                           std::string* type) -> std::optional<Eigen::AlignedBox3d> {
      auto it = in.find(id);
      if (it != in.end()) {
        *type = it->second["object"].asString();
        const Eigen::AlignedBox3d after = Box(it->second["after"]);
        if (after.isEmpty()) return std::nullopt;
        return after;
      }
      // Unchanged in this session: its base state (added objects exist only in their session).
      auto o = other.find(id);
      if (o->second["kind"].asString() == "added") return std::nullopt;
      *type = o->second["object"].asString();
      return Box(o->second["before"]);
    };
    std::string type;
    const auto a = state(in_r, in_t, &type), b = state(in_t, in_r, &type);
    if (!a && !b) continue;
    if (a && b && a->min().isApprox(b->min(), 1e-4) && a->max().isApprox(b->max(), 1e-4)) continue;
    Truth x;
    x.id = id;
    x.cls = type;
    if (a) x.before = *a;
    if (b) x.after = *b;
    x.kind = a && b ? "moved" : a ? "loss" : "gain";
    const Eigen::AlignedBox3d& box = b ? *b : *a;
    x.center = box.center();
    x.from = a ? a->center() : x.center;
    x.radius = 0.5 * std::max(box.sizes().x(), box.sizes().y());
    x.across = std::max(box.sizes().x(), box.sizes().y());
    x.magnitude = box.sizes().z();
    out.push_back(x);
  }
  // Damage: new in (r, t], and grown.
  std::map<std::string, Json::Value> damage_r;
  for (const auto& d : R["damage"]) damage_r[Key(Vec(d["center"]))] = d;
  for (const auto& d : T["damage"]) {
    Truth x;
    x.id = "d" + std::to_string(out.size());
    x.cls = d["kind"].asString();
    x.center = x.from = Vec(d["center"]);
    x.normal = Vec(d["normal"]);
    x.radius = d["radius"].asDouble();
    x.across = 2 * x.radius;
    x.texture_only = d["texture_only"].asBool();
    const bool debris = x.cls == "debris";
    x.kind = debris ? "gain" : "loss";
    x.magnitude = debris ? d["height"].asDouble() : d["depth"].asDouble();
    auto prev = damage_r.find(Key(x.center));
    if (prev != damage_r.end()) {
      const double grown = x.magnitude - (debris ? prev->second["height"].asDouble() : prev->second["depth"].asDouble());
      if (grown <= 1e-6) continue;  // present before, unchanged
      x.cls = "grown " + x.cls;
      x.magnitude = grown;
    }
    out.push_back(x);
  }
  return out;
}

/// Ground-truth lidar points of a session in the asset frame (within max_range of the sensor).
std::vector<Eigen::Vector3f> TruthPoints(const Session& s, double max_range) {
  std::vector<Eigen::Vector3f> pts;
  const Trajectory& gt = *s.ground_truth;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    auto pose = gt.At(s.scans[i].stamp);
    auto cloud = s.LoadScan(i);
    if (!pose.ok() || !cloud.ok()) continue;
    const Eigen::Matrix3f R = pose->linear().cast<float>();
    const Eigen::Vector3f t = pose->translation().cast<float>();
    for (const auto& p : cloud->points) {
      if (p.norm() <= max_range) pts.push_back(R * p + t);
    }
  }
  return pts;
}

/// Returns on the region of a change, per session: reference = before state, target = after.
void CountObserved(std::vector<Truth>& truth, const std::vector<Eigen::Vector3f>& ref, const std::vector<Eigen::Vector3f>& tgt) {
  for (Truth& x : truth) {
    const auto count = [&](const std::vector<Eigen::Vector3f>& pts, bool after) {
      int n = 0;
      if (x.cls == "debris" || x.cls == "grown debris") {
        for (const auto& q : pts) {
          const Eigen::Vector3d d = q.cast<double>() - x.center;
          if (d.head<2>().norm() < x.radius + 0.05 && d.z() > -0.2 && d.z() < x.magnitude + 0.05) ++n;
        }
      } else if (!x.before.isEmpty() || !x.after.isEmpty()) {
        Eigen::AlignedBox3d box = x.before;
        box.extend(x.after);
        const Eigen::AlignedBox3d grown(box.min() - Eigen::Vector3d::Constant(0.1), box.max() + Eigen::Vector3d::Constant(0.1));
        for (const auto& q : pts) n += grown.contains(q.cast<double>());
      } else {  // a patch on a face: the intact face (before) or the cavity (after)
        for (const auto& q : pts) {
          const Eigen::Vector3d d = q.cast<double>() - x.center;
          const double along = d.dot(x.normal), lateral = (d - along * x.normal).norm();
          if (lateral >= x.radius) continue;
          if (after ? (along < 0.03 && along > -x.magnitude - 0.05) : std::abs(along) < 0.03) ++n;
        }
      }
      (void)after;
      return n;
    };
    x.ref_points = count(ref, false);
    x.tgt_points = count(tgt, true);
  }
}

/// asset -> reference world near a point: the reference's estimate-vs-truth transform at the
/// reference sample whose true position is nearest.
struct Placement {
  std::vector<Pose> C;                        // T_refworld_asset, locally
  std::vector<Eigen::Vector3d> estimated_pos;  // reference sensor, reference world
  /// Reference world -> asset near a reference-world point (the nearest reference sample).
  Eigen::Vector3d ToAsset(const Eigen::Vector3d& p_ref) const {
    size_t best = 0;
    double bd = 1e30;
    for (size_t i = 0; i < estimated_pos.size(); ++i) {
      const double d = (estimated_pos[i] - p_ref).squaredNorm();
      if (d < bd) {
        bd = d;
        best = i;
      }
    }
    return C[best].inverse() * p_ref;
  }
};

Placement MakePlacement(const Session& ref) {
  Placement p;
  for (size_t i = 0; i < ref.trajectory.size(); ++i) {
    auto gt = ref.ground_truth->At(ref.trajectory.stamps[i]);
    if (!gt.ok()) continue;
    p.C.push_back(ref.trajectory.poses[i] * gt->inverse());
    p.estimated_pos.push_back(ref.trajectory.poses[i].translation());
  }
  return p;
}

struct Detection {
  int id = 0;
  std::string kind;
  Eigen::Vector3d center, from;  // asset frame
  double magnitude = 0, across = 0, area = 0;
  bool open_only = false;
  bool in_class = false;
  int matched = -1;  // truth index
};

struct Score {
  std::string label;
  int scored = 0, detected = 0, kind_right = 0;
  int class_detections = 0, false_detections = 0;
  std::vector<double> magnitude_error;  // |detected - true| over matched scored changes with a measured magnitude
  std::vector<std::string> misses, falses;
  std::map<std::string, std::pair<int, int>> by_class;  // class -> (detected, scored)
};

Score Evaluate(const std::string& label, const Json::Value& changes, const std::vector<Truth>& truth, const Placement& place,
               const Args& a) {
  Score s;
  s.label = label;
  std::vector<Detection> det;
  for (const auto& c : changes["changes"]) {
    Detection d;
    d.id = c["id"].asInt();
    d.kind = c["kind"].asString();
    d.center = place.ToAsset(Vec(c["center"]));
    d.from = place.ToAsset(Vec(c["from_center"]));
    d.magnitude = c["magnitude_m"].asDouble();
    d.open_only = c["open_cores"].asInt() == c["cores"].asInt();
    const Eigen::AlignedBox3d box = Box(c["bbox"]);
    d.across = std::max(box.sizes().x(), box.sizes().y());
    d.area = c["area_m2"].asDouble();
    d.in_class = (d.magnitude >= a.min_magnitude || d.open_only) && d.across >= a.min_across;
    det.push_back(d);
  }
  const auto matches = [&](const Detection& d, const Truth& t) {
    const double r = std::max(0.3, t.radius);
    const auto near = [&](const Eigen::Vector3d& p) {
      return (p - t.center).norm() <= r || (t.kind == "moved" && (p - t.from).norm() <= r);
    };
    return near(d.center) || (d.kind == "moved" && near(d.from));
  };
  for (size_t i = 0; i < truth.size(); ++i) {
    const Truth& t = truth[i];
    const bool scored = !t.texture_only && t.observed() && t.magnitude >= a.min_magnitude && t.across >= a.min_across;
    int best = -1;
    double best_d = 1e9;
    for (size_t k = 0; k < det.size(); ++k) {
      if (!matches(det[k], t)) continue;
      const double dist = (det[k].center - t.center).norm();
      if (dist < best_d) {
        best_d = dist;
        best = static_cast<int>(k);
      }
      if (det[k].matched < 0) det[k].matched = static_cast<int>(i);
    }
    if (!scored) continue;
    ++s.scored;
    auto& bc = s.by_class[t.cls];
    ++bc.second;
    char line[256];
    if (best < 0) {
      std::snprintf(line, sizeof line, "miss: %-8s %-14s at (%.2f, %.2f, %.2f) %.3f m, %.2f m across, points %d/%d", t.kind.c_str(),
                    t.cls.c_str(), t.center.x(), t.center.y(), t.center.z(), t.magnitude, t.across, t.ref_points, t.tgt_points);
      s.misses.push_back(line);
      continue;
    }
    ++s.detected;
    ++bc.first;
    const Detection& d = det[static_cast<size_t>(best)];
    if (d.kind == t.kind) ++s.kind_right;
    if (!d.open_only && d.magnitude > 0) s.magnitude_error.push_back(std::abs(d.magnitude - t.magnitude));
  }
  for (const Detection& d : det) {
    if (!d.in_class) continue;
    ++s.class_detections;
    if (d.matched >= 0) continue;
    ++s.false_detections;
    char line[256];
    std::snprintf(line, sizeof line, "false: #%d %-6s at (%.2f, %.2f, %.2f) %.3f m%s, %.2f m across, %.2f m2", d.id, d.kind.c_str(),
                  d.center.x(), d.center.y(), d.center.z(), d.magnitude, d.open_only ? " (open)" : "", d.across, d.area);
    s.falses.push_back(line);
  }
  return s;
}

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

}  // namespace

int main(int argc, char** argv) {
  Args a;
  const bool ok = vlma::bench::ParseFlagPairs(argc, argv, [&](const std::string& f, const std::string& v) {
    if (f == "--sim") a.sim = v;
    else if (f == "--reference") a.reference = std::stoi(v);
    else if (f == "--target") a.target = std::stoi(v);
    else if (f == "--changes") a.changes.push_back(v);
    else if (f == "--label") a.labels.push_back(v);
    else if (f == "--out") a.out_json = v;
    else if (f == "--min-magnitude") a.min_magnitude = std::stod(v);
    else if (f == "--min-across") a.min_across = std::stod(v);
    else if (f == "--max-range") a.max_range = std::stod(v);
    else if (f == "--min-points") a.min_points = std::stoi(v);
    else return false;
    return true;
  });
  if (!ok || a.sim.empty() || a.changes.empty()) {
    std::cerr << "usage: change_score --sim DIR [--reference 0] [--target 1] --changes CHANGES.json [--label L] "
                 "[--changes ... --label ...] [--out SCORE.json] [--min-magnitude 0.03] [--min-across 0.15] "
                 "[--max-range 15] [--min-points 10]\n";
    return 2;
  }
  try {
    const Json::Value scenario = ReadJson(a.sim / "scenario.json");
    std::vector<Truth> truth = PairTruth(scenario, a.reference, a.target);
    vlma::SessionLoadOptions lo;
    lo.check_image_headers = false;
    lo.check_scans = false;
    auto ref = vlma::LoadSession(a.sim / ("session_" + std::to_string(a.reference)), lo);
    auto tgt = vlma::LoadSession(a.sim / ("session_" + std::to_string(a.target)), lo);
    if (!ref.ok() || !tgt.ok() || !ref->ground_truth || !tgt->ground_truth) {
      std::cerr << "change_score: cannot load the sessions with ground truth\n";
      return 2;
    }
    CountObserved(truth, TruthPoints(*ref, a.max_range), TruthPoints(*tgt, a.max_range));
    for (Truth& t : truth) {
      if (t.ref_points < a.min_points) t.ref_points = 0;
      if (t.tgt_points < a.min_points) t.tgt_points = 0;
    }
    const Placement place = MakePlacement(*ref);
    Json::Value out;
    Json::Value jt(Json::arrayValue);
    std::printf("truth of sessions %d -> %d: %zu changes\n", a.reference, a.target, truth.size());
    for (const Truth& t : truth) {
      std::printf("  %-7s %-14s at (%7.2f, %7.2f, %5.2f) %.3f m, %.2f m across%s, observed %s\n", t.kind.c_str(), t.cls.c_str(),
                  t.center.x(), t.center.y(), t.center.z(), t.magnitude, t.across, t.texture_only ? " (texture only)" : "",
                  t.observed() ? "by both" : "no");
      Json::Value e;
      e["kind"] = t.kind;
      e["class"] = t.cls;
      e["magnitude_m"] = t.magnitude;
      e["across_m"] = t.across;
      e["observed"] = t.observed();
      e["texture_only"] = t.texture_only;
      jt.append(e);
    }
    out["truth"] = jt;
    for (size_t k = 0; k < a.changes.size(); ++k) {
      const std::string label = k < a.labels.size() ? a.labels[k] : a.changes[k].string();
      const Score s = Evaluate(label, ReadJson(a.changes[k]), truth, place, a);
      const double recall = s.scored ? static_cast<double>(s.detected) / s.scored : NAN;
      const double precision = s.class_detections ? 1.0 - static_cast<double>(s.false_detections) / s.class_detections : NAN;
      std::printf("%s: recall %d/%d = %.3f, precision %d/%d = %.3f, median magnitude error %.4f m (%zu), kind right %d\n",
                  label.c_str(), s.detected, s.scored, recall, s.class_detections - s.false_detections, s.class_detections,
                  precision, Median(s.magnitude_error), s.magnitude_error.size(), s.kind_right);
      for (const auto& [cls, n] : s.by_class) std::printf("    %-16s %d/%d\n", cls.c_str(), n.first, n.second);
      for (const auto& m : s.misses) std::printf("    %s\n", m.c_str());
      for (const auto& f : s.falses) std::printf("    %s\n", f.c_str());
      Json::Value j;
      j["label"] = label;
      j["scored"] = s.scored;
      j["detected"] = s.detected;
      j["kind_right"] = s.kind_right;
      j["class_detections"] = s.class_detections;
      j["false_detections"] = s.false_detections;
      Json::Value errs(Json::arrayValue);
      for (double e : s.magnitude_error) errs.append(e);
      j["magnitude_errors_m"] = errs;
      Json::Value misses(Json::arrayValue), falses(Json::arrayValue);
      for (const auto& m : s.misses) misses.append(m);
      for (const auto& f : s.falses) falses.append(f);
      j["misses"] = misses;
      j["falses"] = falses;
      Json::Value classes;
      for (const auto& [cls, n] : s.by_class) {
        classes[cls]["detected"] = n.first;
        classes[cls]["scored"] = n.second;
      }
      j["by_class"] = classes;
      out["methods"].append(j);
    }
    if (!a.out_json.empty()) {
      std::ofstream f(a.out_json);
      Json::StreamWriterBuilder w;
      f << Json::writeString(w, out) << "\n";
    }
  } catch (const std::exception& e) {
    std::cerr << "change_score: " << e.what() << "\n";
    return 2;
  }
  return 0;
}
