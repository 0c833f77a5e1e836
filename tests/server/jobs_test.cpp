// Alignment jobs (cancel, chosen references, another structure, restarts), concurrency of
// uploads and queries during an alignment, session deletes and REST, against the real
// service on the cached aligned archive.
#include "server/service.h"

#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>
#include <httplib.h>

#include <atomic>
#include <thread>

#include "service_fixtures.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using google::protobuf::util::MessageDifferencer;
using namespace service_fixtures;  // NOLINT(google-build-using-namespace): the shared fixtures

// ================================================================ jobs

TEST(Jobs, CancelRunningJobKeepsTheEarlierAlignment) {
  const fs::path dir = AlignedCopy("cancel");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s2 = SessionId(stub, "s2");
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s2);
  v1::Alignment before;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &before).ok());
  grpc::Status s;
  const v1::Job job = Align(stub, s2, &s);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(Align(stub, s2, &s).job_id(), job.job_id()) << "the same request again is the same job";
  Align(stub, s2, &s, "vlma-rigid");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << s.error_message();

  // Watch until running; a second watcher is cancelled by its client and must stop.
  v1::WatchJobRequest wr;
  wr.set_job_id(job.job_id());
  auto wctx = Ctx();
  auto reader = stub.WatchJob(wctx.get(), wr);
  v1::JobEvent e;
  ASSERT_TRUE(reader->Read(&e));
  while (e.job().state() != v1::JOB_STATE_RUNNING && reader->Read(&e)) {
  }
  ASSERT_EQ(e.job().state(), v1::JOB_STATE_RUNNING);
  {
    auto c = Ctx();
    auto other = stub.WatchJob(c.get(), wr);
    v1::JobEvent first;
    ASSERT_TRUE(other->Read(&first));
    c->TryCancel();
    while (other->Read(&first)) {
    }
    EXPECT_EQ(other->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  v1::CancelJobRequest cr;
  cr.set_job_id(job.job_id());
  v1::Job cancelled;
  ASSERT_TRUE(stub.CancelJob(Ctx().get(), cr, &cancelled).ok());
  while (reader->Read(&e)) {
  }
  EXPECT_TRUE(reader->Finish().ok());
  EXPECT_EQ(e.job().state(), v1::JOB_STATE_CANCELLED) << e.job().message();
  v1::GetJobRequest gr;
  gr.set_job_id(job.job_id());
  v1::Job after_job;
  ASSERT_TRUE(stub.GetJob(Ctx().get(), gr, &after_job).ok());
  EXPECT_EQ(after_job.state(), v1::JOB_STATE_CANCELLED);
  EXPECT_EQ(stub.CancelJob(Ctx().get(), cr, &cancelled).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  v1::Alignment after;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &after).ok());
  EXPECT_TRUE(MessageDifferencer::Equals(before, after));
  // The root cannot be aligned.
  Align(stub, SessionId(stub, "s0"), &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << s.error_message();
  Align(stub, s2, &s, "icp");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  server.reset();
  fs::remove_all(dir);
}

TEST(Jobs, AlignAgainstChosenReferencesOnly) {
  const fs::path dir = AlignedCopy("chosen");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s1 = SessionId(stub, "s1"), s2 = SessionId(stub, "s2");
  const auto align = [&](std::vector<std::int64_t> refs, grpc::Status* st) {
    v1::AlignSessionRequest r;
    r.set_session_id(s2);
    for (std::int64_t id : refs) r.mutable_options()->add_reference_session_ids(id);
    v1::Job j;
    *st = stub.AlignSession(Ctx().get(), r, &j);
    return j;
  };
  grpc::Status st;
  align({s2}, &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << st.error_message();
  align({987654}, &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND) << st.error_message();
  const v1::Job job = align({s1}, &st);
  ASSERT_TRUE(st.ok()) << st.error_message();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s2);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.state(), v1::SESSION_STATE_ALIGNED) << a.message();
  EXPECT_EQ(a.job_id(), job.job_id());
  ASSERT_FALSE(a.relative().empty());
  for (const auto& r : a.relative()) EXPECT_EQ(r.reference_session_id(), s1);
  ASSERT_GT(a.matches_size(), 0);
  for (const auto& m : a.matches()) EXPECT_EQ(m.reference_session_id(), s1);
  server.reset();
  fs::remove_all(dir);
}

TEST(Jobs, ASessionOfAnotherStructureEndsNoOverlapStoredNotForced) {
  sim::SimOptions o = SimSet();
  o.sessions = 2;
  o.duration = 10;
  o.routes = {sim::RouteMode::kSame};
  o.foreign = true;  // session_1 is of a different bridge
  auto cached = test::CachedSimulation(o);
  ASSERT_TRUE(cached.ok()) << cached.status().ToString();
  const fs::path foreign = *cached;
  const fs::path dir = AlignedCopy("foreign");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const Uploaded u = UploadChunked(stub, kAsset, "elsewhere", TarOf(foreign / "session_1"));
  ASSERT_TRUE(u.status.ok()) << u.status.error_message();
  const std::int64_t id = u.session.session_id();
  grpc::Status st;
  const v1::Job job = Align(stub, id, &st);
  ASSERT_TRUE(st.ok()) << st.error_message();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();  // the job ran; its answer is "no overlap"
  v1::GetAlignmentRequest ar;
  ar.set_session_id(id);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.state(), v1::SESSION_STATE_NO_OVERLAP);
  EXPECT_FALSE(a.message().empty());
  EXPECT_EQ(a.samples_size(), 0) << "no transform is stored for a session that does not overlap";
  EXPECT_GT(a.matches_size(), 0) << "the rejected candidates are kept for inspection";
  Export(stub, id, "asset", &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << st.error_message();
  Export(stub, id, "session", &st);
  EXPECT_TRUE(st.ok()) << "its own trajectory is still there: " << st.error_message();
  // It observes nothing in the asset frame, while the aligned sessions still do.
  v1::FindObservationsRequest fo;
  fo.set_asset(kAsset);
  const auto s0 = Export(stub, SessionId(stub, "s0"), "asset");
  ASSERT_GT(s0.samples_size(), 0);
  fo.set_x(s0.samples(0).pose().x());
  fo.set_y(s0.samples(0).pose().y());
  fo.set_z(s0.samples(0).pose().z());
  fo.set_radius_m(5.0);
  v1::FindObservationsResponse fr;
  ASSERT_TRUE(stub.FindObservations(Ctx().get(), fo, &fr).ok());
  EXPECT_GE(fr.observations_size(), 1);
  for (const auto& ob : fr.observations()) EXPECT_NE(ob.session_id(), id);
  server.reset();
  fs::remove_all(dir);
  fs::remove_all(foreign);
}

TEST(Jobs, RunningJobIsInterruptedByARestartAndCanBeRerun) {
  const fs::path dir = AlignedCopy("interrupt");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  const std::int64_t s1 = SessionId(server->stub(), "s1");
  grpc::Status s;
  const v1::Job job = Align(server->stub(), s1, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();
  // Wait for it to run, then stop the server under it.
  v1::GetJobRequest gr;
  gr.set_job_id(job.job_id());
  v1::Job now;
  for (int i = 0; i < 600; ++i) {
    ASSERT_TRUE(server->stub().GetJob(Ctx().get(), gr, &now).ok());
    if (now.state() != v1::JOB_STATE_QUEUED) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(now.state(), v1::JOB_STATE_RUNNING);
  server.reset();
  server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  ASSERT_TRUE(stub.GetJob(Ctx().get(), gr, &now).ok());
  EXPECT_EQ(now.state(), v1::JOB_STATE_INTERRUPTED) << now.message();
  const v1::Job rerun = Align(stub, s1, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_NE(rerun.job_id(), job.job_id()) << "a new job; the interrupted one keeps its record";
  const v1::Job done = WatchToEnd(stub, rerun.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s1);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.method(), "vlma-rigid");
  EXPECT_EQ(a.job_id(), rerun.job_id());
  v1::GetJobRequest old;
  old.set_job_id(job.job_id());
  v1::Job interrupted;
  ASSERT_TRUE(stub.GetJob(Ctx().get(), old, &interrupted).ok());
  EXPECT_EQ(interrupted.state(), v1::JOB_STATE_INTERRUPTED) << "its record is not overwritten";
  EXPECT_EQ(a.spline().control_poses_size(), 1);
  server.reset();
  fs::remove_all(dir);
}

// ================================================================ concurrency

TEST(Concurrency, UploadsAndQueriesWhileAnAlignmentRuns) {
  const fs::path dir = AlignedCopy("concurrency");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s1 = SessionId(stub, "s1"), s2 = SessionId(stub, "s2");
  const std::string tar = TarOf(SimDir() / "session_1");
  grpc::Status s;
  const v1::Job job = Align(stub, s2, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();

  std::atomic<int> errors{0}, queries{0};
  std::atomic<bool> uploading{true}, saw_running{false};
  std::vector<std::thread> threads;
  std::vector<std::int64_t> new_ids(2, 0);
  for (int i = 0; i < 2; ++i) {
    threads.emplace_back([&, i] {
      Uploaded u = UploadChunked(stub, kAsset, "copy-" + std::to_string(i), tar);
      if (!u.status.ok()) {
        ++errors;
        ADD_FAILURE() << "upload " << i << ": " << u.status.error_message();
      }
      new_ids[static_cast<size_t>(i)] = u.session.session_id();
    });
  }
  for (int i = 0; i < 2; ++i) {
    threads.emplace_back([&] {
      while (uploading) {
        v1::GetAssetRequest ar;
        ar.set_name(kAsset);
        v1::Asset a;
        v1::GetAlignmentRequest al;
        al.set_session_id(s1);
        v1::Alignment alignment;
        v1::GetAssetHistoryRequest hr;
        hr.set_asset(kAsset);
        v1::AssetHistory h;
        v1::GetJobRequest jr;
        jr.set_job_id(job.job_id());
        v1::Job j;
        const bool ok = stub.GetAsset(Ctx().get(), ar, &a).ok() && stub.GetAlignment(Ctx().get(), al, &alignment).ok() &&
                        stub.GetAssetHistory(Ctx().get(), hr, &h).ok() && stub.GetJob(Ctx().get(), jr, &j).ok() &&
                        !Sessions(stub).empty();
        if (!ok) ++errors;
        if (j.state() == v1::JOB_STATE_RUNNING) saw_running = true;
        // Counts only grow: 3 sessions, then up to 5.
        if (a.session_count() < 3 || a.session_count() > 5 || h.entries_size() < 3) ++errors;
        ++queries;
      }
    });
  }
  threads[0].join();
  threads[1].join();
  uploading = false;
  threads[2].join();
  threads[3].join();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  EXPECT_EQ(errors.load(), 0);
  EXPECT_GT(queries.load(), 0);
  EXPECT_TRUE(saw_running) << "the queries should have overlapped the alignment";
  const auto sessions = Sessions(stub);
  EXPECT_EQ(sessions.size(), 5u);
  v1::GetAssetRequest ar;
  ar.set_name(kAsset);
  v1::Asset a;
  ASSERT_TRUE(stub.GetAsset(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.session_count(), 5);
  EXPECT_NE(new_ids[0], new_ids[1]);
  for (std::int64_t id : new_ids) {
    v1::GetSessionRequest g;
    g.set_session_id(id);
    v1::Session session;
    ASSERT_TRUE(stub.GetSession(Ctx().get(), g, &session).ok());
    EXPECT_EQ(session.state(), v1::SESSION_STATE_PENDING);
    EXPECT_EQ(session.scan_count(), 151);
  }
  EXPECT_EQ(StagingEntries(dir), 0u);
  server.reset();
  fs::remove_all(dir);
}

// ================================================================ sessions, REST

TEST(Sessions, DeleteRefusesTheRootAndReferencedSessions) {
  const fs::path dir = AlignedCopy("delete");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s0 = SessionId(stub, "s0"), s2 = SessionId(stub, "s2");
  v1::DeleteSessionRequest r;
  v1::DeleteSessionResponse resp;
  r.set_session_id(s0);
  auto s = stub.DeleteSession(Ctx().get(), r, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(s.error_message().find("root"), std::string::npos) << s.error_message();
  r.set_force(true);
  s = stub.DeleteSession(Ctx().get(), r, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << "aligned sessions live in its frame";
  r.set_session_id(s2);
  r.set_force(false);
  s = stub.DeleteSession(Ctx().get(), r, &resp);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(resp.session_id(), s2);
  v1::GetSessionRequest g;
  g.set_session_id(s2);
  v1::Session gone;
  EXPECT_EQ(stub.GetSession(Ctx().get(), g, &gone).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(Sessions(stub).size(), 2u);
  // Paging.
  v1::ListSessionsRequest lr;
  lr.set_asset(kAsset);
  lr.set_page_size(1);
  v1::ListSessionsResponse page;
  ASSERT_TRUE(stub.ListSessions(Ctx().get(), lr, &page).ok());
  ASSERT_EQ(page.sessions_size(), 1);
  EXPECT_EQ(page.sessions(0).session_id(), s0);
  ASSERT_FALSE(page.next_page_token().empty());
  lr.set_page_token(page.next_page_token());
  ASSERT_TRUE(stub.ListSessions(Ctx().get(), lr, &page).ok());
  ASSERT_EQ(page.sessions_size(), 1);
  EXPECT_TRUE(page.next_page_token().empty());
  server.reset();
  fs::remove_all(dir);
}

TEST(Rest, AssetsSessionsAndHistoryOverHttp) {
  const fs::path dir = AlignedCopy("rest");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  const std::int64_t s1 = SessionId(server->stub(), "s1");
  httplib::Client http("127.0.0.1", server->http_port());
  http.set_read_timeout(60, 0);
  auto created = http.Post("/v1/assets", R"({"name":"rest-asset","displayName":"Over REST"})", "application/json");
  ASSERT_TRUE(created);
  EXPECT_EQ(created->status, 200) << created->body;
  EXPECT_NE(created->body.find("\"displayName\":\"Over REST\""), std::string::npos) << created->body;
  auto dup = http.Post("/v1/assets", R"({"name":"rest-asset"})", "application/json");
  ASSERT_TRUE(dup);
  EXPECT_EQ(dup->status, 409) << dup->body;
  auto list = http.Get("/v1/assets");
  ASSERT_TRUE(list);
  EXPECT_EQ(list->status, 200);
  EXPECT_NE(list->body.find("\"rest-asset\""), std::string::npos) << list->body;
  EXPECT_NE(list->body.find("\"bridge\""), std::string::npos) << list->body;
  auto session = http.Get("/v1/sessions/" + std::to_string(s1));
  ASSERT_TRUE(session);
  EXPECT_EQ(session->status, 200) << session->body;
  EXPECT_NE(session->body.find("SESSION_STATE_ALIGNED"), std::string::npos) << session->body;
  EXPECT_NE(session->body.find("\"name\":\"s1\""), std::string::npos) << session->body;
  auto history = http.Get("/v1/assets/bridge/history");
  ASSERT_TRUE(history);
  EXPECT_EQ(history->status, 200) << history->body;
  EXPECT_NE(history->body.find("SESSION_STATE_ROOT"), std::string::npos) << history->body;
  auto missing = http.Get("/v1/sessions/424242");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404) << missing->body;
  server.reset();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace vlma::server
