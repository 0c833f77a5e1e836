#include "client/changes_remote.h"

#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <cmath>

#include "client/format.h"
#include "client/remote_channel.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::cli {
namespace {

std::string KindName(v1::ChangeKind k) { return ShortEnumName(v1::ChangeKind_Name(k), "CHANGE_KIND_"); }

std::string Xyz(const v1::Vec3& p) {
  return FormatFixed(p.x(), 2) + ", " + FormatFixed(p.y(), 2) + ", " + FormatFixed(p.z(), 2);
}

}  // namespace

void DefineTimelineArgs(CLI::App& app, TimelineArgs& a) {
  app.add_option("--asset", a.asset, "asset name")->required();
  app.add_option("--at", a.at_text, "X,Y,Z in the asset frame, metres: the place")->required();
  app.add_option("--radius", a.radius_m, "metres around --at whose surface is compared (default 0.2)");
}

Status CheckTimelineArgs(TimelineArgs& a) {
  VLMA_RETURN_IF_ERROR(ValidateAssetName(a.asset));
  VLMA_ASSIGN_OR_RETURN(a.at, ParsePoint(a.at_text));
  if (!(a.radius_m > 0 && a.radius_m <= 5)) {
    return InvalidArgument("--radius must be in (0, 5] metres, got " + std::to_string(a.radius_m));
  }
  return Status::Ok();
}

Status CheckChangesRemoteArgs(ChangesRemoteArgs& a) {
  VLMA_ASSIGN_OR_RETURN(a.session_id, ParseId(a.session_text, "SESSION"));
  if (a.against < 0) return InvalidArgument("--against must be a positive session id");
  return Status::Ok();
}

int RunChangesRemote(const RemoteOptions& opts, const ChangesRemoteArgs& a) {
  Remote r(opts);
  v1::GetSessionRequest gs;
  gs.set_session_id(a.session_id);
  v1::Session session;
  if (grpc::Status s = r.Call(&Stub::GetSession, gs, &session); !s.ok()) return r.Report("GetSession", s);
  v1::ListChangesRequest req;
  req.set_asset(session.asset());
  req.set_session_id(a.session_id);
  req.set_reference_session_id(a.against);
  v1::ListChangesResponse all;
  if (grpc::Status s = ListAll(r, &Stub::ListChanges, req, &all); !s.ok()) return r.Report("ListChanges", s);
  if (r.opts().json) return PrintJson(all);
  Table t({{"CHANGE", true}, {"AGAINST", true}, {"KIND"}, {"CENTRE (asset, m)"}, {"AREA m2", true},
           {"DEPTH/HEIGHT m", true}, {"MEAN m", true}, {"+- LoD m", true}, {"CONF", true}});
  for (const v1::Change& c : all.changes()) {
    t.AddRow({std::to_string(c.change_id()), std::to_string(c.reference_session_id()), KindName(c.kind()),
              Xyz(c.center()), FormatFixed(c.area_m2(), 2), FormatFixed(c.magnitude_m(), 3),
              FormatFixed(c.mean_distance_m(), 3), FormatFixed(c.lod_m(), 3), FormatFixed(c.confidence(), 2)});
  }
  return PrintTable(t, "no changes stored for session " + std::to_string(a.session_id) +
                           (a.against ? " against session " + std::to_string(a.against) : std::string()) +
                           " (the server computes them after an alignment when started with --changes)");
}

int RunTimeline(const RemoteOptions& opts, const TimelineArgs& a) {
  Remote r(opts);
  v1::GetTimelineRequest req;
  req.set_asset(a.asset);
  req.set_x(a.at.x);
  req.set_y(a.at.y);
  req.set_z(a.at.z);
  req.set_radius_m(a.radius_m);
  v1::Timeline tl;
  if (grpc::Status s = r.Call(&Stub::GetTimeline, req, &tl); !s.ok()) return r.Report("GetTimeline", s);
  if (r.opts().json) return PrintJson(tl);
  Table t({{"SESSION", true}, {"NAME"}, {"CAPTURED"}, {"DISTANCE mm", true}, {"+- LoD mm", true}, {"CORES", true},
           {"VERDICT"}});
  for (const v1::TimelineEntry& e : tl.entries()) {
    std::string verdict = !e.observed()  ? "not observed: " + e.note()
                          : e.reference() ? "first (reference)"
                          : e.significant() ? "significant"
                                            : "not significant";
    t.AddRow({std::to_string(e.session_id()), e.session_name(), Ts(e.capture_time()),
              e.observed() ? FormatFixed(1000 * e.distance_m(), 1) : "-",
              e.observed() ? FormatFixed(1000 * e.lod_m(), 1) : "-", std::to_string(e.cores()), verdict});
  }
  const int rc = PrintTable(t, "asset " + a.asset + " has no placed sessions");
  if (tl.trend_fitted()) {
    std::printf("trend: %.1f +- %.1f mm/year (%s)\n", tl.rate_mm_per_year(), tl.rate_sigma_mm_per_year(),
                tl.trend_significant() ? "significant" : "not significant");
  } else {
    std::printf("trend: not fitted (fewer than two sessions saw the place)\n");
  }
  return rc;
}

}  // namespace vlma::cli
