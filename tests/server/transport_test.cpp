// End-to-end transport tests: a fake AlignmentService behind a real Transport on
// ephemeral loopback ports, driven by a gRPC stub and by httplib::Client.
#include "server/transport.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/struct.pb.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/security/credentials.h>
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <atomic>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

#include "server/status_map.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::server {
namespace {

namespace v1 = ::vlma::v1;
namespace pb = google::protobuf;

constexpr const char* kJson = "application/json";

/// A few RPCs with just enough behaviour to exercise the transports; the rest are the
/// generated UNIMPLEMENTED defaults.
class FakeService final : public v1::AlignmentService::Service {
 public:
  grpc::Status CreateAsset(grpc::ServerContext* ctx, const v1::CreateAssetRequest* req,
                           v1::Asset* out) override {
    if (req->name().empty()) return {grpc::StatusCode::INVALID_ARGUMENT, "name is required"};
    std::lock_guard lock(mu_);
    if (!assets_.emplace(req->name(), req->display_name()).second) {
      return {grpc::StatusCode::ALREADY_EXISTS, "asset '" + req->name() + "' exists"};
    }
    out->set_name(req->name());
    out->set_display_name(req->display_name());
    // Echo the request id the REST gateway forwards from X-Request-Id.
    auto it = ctx->client_metadata().find("x-request-id");
    if (it != ctx->client_metadata().end()) {
      out->set_description(std::string(it->second.data(), it->second.size()));
    }
    return grpc::Status::OK;
  }

  grpc::Status GetAsset(grpc::ServerContext*, const v1::GetAssetRequest* req,
                        v1::Asset* out) override {
    std::lock_guard lock(mu_);
    auto it = assets_.find(req->name());
    if (it == assets_.end()) {
      return {grpc::StatusCode::NOT_FOUND, "asset '" + req->name() + "' not found"};
    }
    out->set_name(it->first);
    out->set_display_name(it->second);
    return grpc::Status::OK;
  }

  grpc::Status ListAssets(grpc::ServerContext*, const v1::ListAssetsRequest* req,
                          v1::ListAssetsResponse* out) override {
    std::lock_guard lock(mu_);
    for (const auto& [name, display] : assets_) {
      v1::Asset* a = out->add_assets();
      a->set_name(name);
      a->set_display_name(display);
    }
    // Echo the query parameters so the REST tests can see them arrive.
    out->set_next_page_token("size=" + std::to_string(req->page_size()) +
                             ";token=" + req->page_token());
    return grpc::Status::OK;
  }

  grpc::Status ListJobs(grpc::ServerContext*, const v1::ListJobsRequest* req,
                        v1::ListJobsResponse* out) override {
    for (int s : req->states()) {
      v1::Job* job = out->add_jobs();
      job->set_session_id(req->session_id());
      job->set_state(static_cast<v1::JobState>(s));
    }
    return grpc::Status::OK;
  }

  grpc::Status AlignSession(grpc::ServerContext*, const v1::AlignSessionRequest* req,
                            v1::Job* out) override {
    out->set_job_id(1000 + req->session_id());
    out->set_session_id(req->session_id());
    out->set_method(req->method().empty() ? "vlma" : req->method());
    out->set_state(v1::JOB_STATE_QUEUED);
    out->set_message(req->options().has_lidar_retrieval()
                         ? (req->options().lidar_retrieval() ? "lidar on" : "lidar off")
                         : "lidar default");
    out->set_error_code(req->options().reference_session_ids_size());
    return grpc::Status::OK;
  }

  /// job 0: NOT_FOUND before any event; job 99: one event then ABORTED; job 1000: an
  /// event every 20 ms until cancelled (at most 10 s); else 3 events.
  grpc::Status WatchJob(grpc::ServerContext* ctx, const v1::WatchJobRequest* req,
                        grpc::ServerWriter<v1::JobEvent>* writer) override {
    if (req->job_id() == 0) return {grpc::StatusCode::NOT_FOUND, "job 0 not found"};
    if (req->job_id() == 1000) return Endless(ctx, writer);
    const int events = req->job_id() == 99 ? 1 : 3;
    for (int i = 0; i < events && !ctx->IsCancelled(); ++i) {
      v1::JobEvent e;
      e.mutable_job()->set_job_id(req->job_id());
      e.mutable_job()->set_state(i + 1 == 3 ? v1::JOB_STATE_SUCCEEDED : v1::JOB_STATE_RUNNING);
      e.set_stage(i == 0 ? "keyframes" : i == 1 ? "vpr" : "trajectory");
      e.set_percent(50.0 * i);
      e.set_message("event " + std::to_string(i));
      if (!writer->Write(e)) break;
    }
    if (req->job_id() == 99) return {grpc::StatusCode::ABORTED, "engine stopped mid-job"};
    return grpc::Status::OK;
  }

  std::atomic<bool> endless_cancelled{false};

 private:
  grpc::Status Endless(grpc::ServerContext* ctx, grpc::ServerWriter<v1::JobEvent>* writer) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    v1::JobEvent e;
    e.mutable_job()->set_job_id(1000);
    e.set_message(std::string(256, 'x'));
    while (!ctx->IsCancelled() && std::chrono::steady_clock::now() < until) {
      writer->Write(e);
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    endless_cancelled = ctx->IsCancelled();
    return grpc::Status::OK;
  }

  std::mutex mu_;
  std::map<std::string, std::string> assets_;
};

/// Waits up to `limit` for `flag`.
bool WaitFor(const std::atomic<bool>& flag, std::chrono::milliseconds limit) {
  const auto until = std::chrono::steady_clock::now() + limit;
  while (!flag && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return flag;
}

class TransportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    TransportOptions o;
    o.grpc_address = "127.0.0.1:0";
    o.http_address = "127.0.0.1:0";
    o.max_request_body_bytes = 64 * 1024;
    o.http.max_connections = 16;
    o.shutdown_grace = std::chrono::milliseconds(500);
    Result<std::unique_ptr<Transport>> t = Transport::Start(o, &service_);
    ASSERT_TRUE(t.ok()) << t.status().ToString();
    transport_ = std::move(*t);
    ASSERT_GT(transport_->grpc_port(), 0);
    ASSERT_GT(transport_->http_port(), 0);
    channel_ = grpc::CreateChannel(transport_->grpc_target(), grpc::InsecureChannelCredentials());
    stub_ = v1::AlignmentService::NewStub(channel_);
    http_ = std::make_unique<httplib::Client>("127.0.0.1", transport_->http_port());
    http_->set_read_timeout(10, 0);
  }

  void TearDown() override {
    if (transport_ != nullptr) transport_->Shutdown();
  }

  /// The "status" of a JSON error body, checking its shape.
  static std::string ErrorStatus(const httplib::Result& r) {
    EXPECT_EQ(r->get_header_value("Content-Type"), kJson);
    pb::Struct body;  // parse generically
    EXPECT_TRUE(pb::util::JsonStringToMessage(r->body, &body).ok()) << r->body;
    EXPECT_TRUE(body.fields().count("code") && body.fields().count("message")) << r->body;
    return body.fields().count("status") ? body.fields().at("status").string_value() : "";
  }

  FakeService service_;
  std::unique_ptr<Transport> transport_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::AlignmentService::Stub> stub_;
  std::unique_ptr<httplib::Client> http_;
};

// ---- gRPC ----------------------------------------------------------------------------------

TEST_F(TransportTest, GrpcUnaryCallsAndStatusCodes) {
  v1::CreateAssetRequest req;
  req.set_name("bridge-a12");
  req.set_display_name("Bridge A12");
  v1::Asset asset;
  {
    grpc::ClientContext ctx;
    ASSERT_TRUE(stub_->CreateAsset(&ctx, req, &asset).ok());
    EXPECT_EQ(asset.name(), "bridge-a12");
  }
  {
    grpc::ClientContext ctx;
    EXPECT_EQ(stub_->CreateAsset(&ctx, req, &asset).error_code(), grpc::StatusCode::ALREADY_EXISTS);
  }
  {
    grpc::ClientContext ctx;
    v1::GetAssetRequest get;
    get.set_name("nope");
    const grpc::Status st = stub_->GetAsset(&ctx, get, &asset);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(st.error_message(), "asset 'nope' not found");
  }
  {
    grpc::ClientContext ctx;
    v1::ListAssetsResponse list;
    ASSERT_TRUE(stub_->ListAssets(&ctx, v1::ListAssetsRequest(), &list).ok());
    ASSERT_EQ(list.assets_size(), 1);
    EXPECT_EQ(list.assets(0).display_name(), "Bridge A12");
  }
  {
    grpc::ClientContext ctx;
    v1::Session session;
    EXPECT_EQ(stub_->GetSession(&ctx, v1::GetSessionRequest(), &session).error_code(),
              grpc::StatusCode::UNIMPLEMENTED);
  }
}

TEST_F(TransportTest, GrpcServerStreaming) {
  grpc::ClientContext ctx;
  v1::WatchJobRequest req;
  req.set_job_id(7);
  auto reader = stub_->WatchJob(&ctx, req);
  std::vector<v1::JobEvent> events;
  v1::JobEvent e;
  while (reader->Read(&e)) events.push_back(e);
  ASSERT_TRUE(reader->Finish().ok());
  ASSERT_EQ(events.size(), 3u);
  EXPECT_EQ(events[2].job().state(), v1::JOB_STATE_SUCCEEDED);
  EXPECT_EQ(events[1].stage(), "vpr");
}

TEST_F(TransportTest, HealthAndReflectionServices) {
  EXPECT_TRUE(transport_->IsServing());
  transport_->SetServing(false);
  EXPECT_FALSE(transport_->IsServing());

  // Reflection: the generated reflection messages live in libgrpc++_reflection (the
  // Debian package ships no reflection.proto), so use them through the descriptor pool.
  const pb::DescriptorPool* pool = pb::DescriptorPool::generated_pool();
  const pb::Descriptor* req_type =
      pool->FindMessageTypeByName("grpc.reflection.v1alpha.ServerReflectionRequest");
  const pb::Descriptor* resp_type =
      pool->FindMessageTypeByName("grpc.reflection.v1alpha.ServerReflectionResponse");
  if (req_type == nullptr || resp_type == nullptr) {
    GTEST_SKIP() << "grpc.reflection.v1alpha messages are not in the generated pool";
  }
  pb::MessageFactory* factory = pb::MessageFactory::generated_factory();
  std::unique_ptr<pb::Message> request(factory->GetPrototype(req_type)->New());
  request->GetReflection()->SetString(request.get(), req_type->FindFieldByName("list_services"),
                                      "*");
  std::string bytes;
  ASSERT_TRUE(request->SerializeToString(&bytes));
  grpc::Slice slice(bytes);
  grpc::ByteBuffer out(&slice, 1), in;

  grpc::GenericStub stub(channel_);
  grpc::ClientContext ctx;
  grpc::CompletionQueue cq;
  void* tag = nullptr;
  bool ok = false;
  auto call =
      stub.PrepareCall(&ctx, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", &cq);
  call->StartCall(&cq);
  ASSERT_TRUE(cq.Next(&tag, &ok) && ok);
  call->WriteLast(out, grpc::WriteOptions(), &cq);
  ASSERT_TRUE(cq.Next(&tag, &ok) && ok);
  call->Read(&in, &cq);
  ASSERT_TRUE(cq.Next(&tag, &ok) && ok);
  grpc::Status status;
  call->Finish(&status, &cq);
  ASSERT_TRUE(cq.Next(&tag, &ok));
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
  ASSERT_TRUE(status.ok()) << status.error_message();

  std::vector<grpc::Slice> slices;
  ASSERT_TRUE(in.Dump(&slices).ok());
  std::string reply_bytes;
  for (const auto& s : slices)
    reply_bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  std::unique_ptr<pb::Message> reply(factory->GetPrototype(resp_type)->New());
  ASSERT_TRUE(reply->ParseFromString(reply_bytes));
  const std::string text = reply->ShortDebugString();
  EXPECT_NE(text.find("\"vlma.v1.AlignmentService\""), std::string::npos) << text;
  EXPECT_NE(text.find("\"grpc.health.v1.Health\""), std::string::npos) << text;
}

// ---- REST ----------------------------------------------------------------------------------

TEST_F(TransportTest, RestCreateAndGetWithJsonErrors) {
  httplib::Headers headers = {{"X-Request-Id", "req-42"}};
  auto r =
      http_->Post("/v1/assets", headers, R"({"name":"bridge-a12","displayName":"A12"})", kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), kJson);
  v1::Asset asset;
  ASSERT_TRUE(pb::util::JsonStringToMessage(r->body, &asset).ok()) << r->body;
  EXPECT_EQ(asset.name(), "bridge-a12");
  EXPECT_EQ(asset.description(), "req-42");  // forwarded as gRPC metadata
  // lowerCamel names; zero-valued primitives printed too.
  EXPECT_NE(r->body.find("\"displayName\":\"A12\""), std::string::npos) << r->body;
  EXPECT_NE(r->body.find("\"sessionCount\":0"), std::string::npos) << r->body;

  r = http_->Post("/v1/assets", R"({"name":"bridge-a12"})", kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 409);
  EXPECT_EQ(ErrorStatus(r), "ALREADY_EXISTS");
  EXPECT_NE(r->body.find("\"code\":6"), std::string::npos) << r->body;

  r = http_->Get("/v1/assets/bridge-a12");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_NE(r->body.find("\"name\":\"bridge-a12\""), std::string::npos);

  r = http_->Get("/v1/assets/missing");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
  EXPECT_EQ(ErrorStatus(r), "NOT_FOUND");
  EXPECT_NE(r->body.find("asset 'missing' not found"), std::string::npos) << r->body;

  r = http_->Post("/v1/assets", "", kJson);  // empty body = {} -> the service says 400
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 400);
  EXPECT_EQ(ErrorStatus(r), "INVALID_ARGUMENT");

  r = http_->Get("/v1/sessions/5");  // UNIMPLEMENTED in the fake
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 501);
  EXPECT_EQ(ErrorStatus(r), "UNIMPLEMENTED");
}

TEST_F(TransportTest, RestBadBodiesAreRejectedWithTheProblem) {
  auto r = http_->Post("/v1/assets", R"({"name":"a","bogusField":1})", kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 400);
  EXPECT_EQ(ErrorStatus(r), "INVALID_ARGUMENT");
  EXPECT_NE(r->body.find("bogusField"), std::string::npos) << r->body;

  r = http_->Post("/v1/assets", R"({"name":)", kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 400);
  EXPECT_NE(r->body.find("request body"), std::string::npos) << r->body;
}

TEST_F(TransportTest, RestRoutingErrors) {
  auto r = http_->Get("/v2/nothing");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
  EXPECT_EQ(ErrorStatus(r), "NOT_FOUND");

  r = http_->Delete("/v1/assets");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 405);
  EXPECT_EQ(r->get_header_value("Allow"), "POST, GET");
  EXPECT_EQ(ErrorStatus(r), "UNIMPLEMENTED");

  r = http_->Post("/v1/jobs/5:watch", "", kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 405);

  r = http_->Get("/v1/jobs/abc:watch");  // int64 path variable
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 400);
  EXPECT_NE(r->body.find("job_id"), std::string::npos) << r->body;
}

TEST_F(TransportTest, RestPathVariablesBodyAndCustomVerb) {
  auto r = http_->Post("/v1/sessions/7:align",
                       R"({"method":"vlma-rigid",)"
                       R"("options":{"lidarRetrieval":false,"referenceSessionIds":["3","4"]}})",
                       kJson);
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  v1::Job job;
  ASSERT_TRUE(pb::util::JsonStringToMessage(r->body, &job).ok());
  EXPECT_EQ(job.session_id(), 7);
  EXPECT_EQ(job.job_id(), 1007);
  EXPECT_EQ(job.method(), "vlma-rigid");
  EXPECT_EQ(job.message(), "lidar off");
  EXPECT_EQ(job.error_code(), 2);
  EXPECT_NE(r->body.find("\"sessionId\":\"7\""), std::string::npos) << r->body;  // int64 as string
  EXPECT_NE(r->body.find("\"state\":\"JOB_STATE_QUEUED\""), std::string::npos) << r->body;
}

TEST_F(TransportTest, RestQueryParameters) {
  auto r = http_->Get("/v1/assets?pageSize=25&page_token=a%20b");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_NE(r->body.find("\"nextPageToken\":\"size=25;token=a b\""), std::string::npos) << r->body;

  r = http_->Get("/v1/jobs?sessionId=42&states=JOB_STATE_RUNNING&states=4");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  v1::ListJobsResponse jobs;
  ASSERT_TRUE(pb::util::JsonStringToMessage(r->body, &jobs).ok());
  ASSERT_EQ(jobs.jobs_size(), 2);
  EXPECT_EQ(jobs.jobs(0).session_id(), 42);
  EXPECT_EQ(jobs.jobs(0).state(), v1::JOB_STATE_RUNNING);
  EXPECT_EQ(jobs.jobs(1).state(), v1::JOB_STATE_FAILED);

  for (const char* bad : {"/v1/jobs?states=JOB_STATE_BOGUS", "/v1/jobs?nope=1",
                          "/v1/assets?pageSize=1&page_size=2", "/v1/jobs?sessionId=x"}) {
    r = http_->Get(bad);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 400) << bad;
    EXPECT_EQ(ErrorStatus(r), "INVALID_ARGUMENT") << bad;
  }
  r = http_->Get("/v1/jobs?nope=1");
  EXPECT_NE(r->body.find("nope"), std::string::npos) << r->body;
}

TEST_F(TransportTest, RestServerStreamingIsNdjson) {
  auto r = http_->Get("/v1/jobs/7:watch");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/x-ndjson");
  EXPECT_EQ(r->get_header_value("Transfer-Encoding"), "chunked");
  std::istringstream lines(r->body);
  std::string line;
  std::vector<v1::JobEvent> events;
  while (std::getline(lines, line)) {
    v1::JobEvent e;
    ASSERT_TRUE(pb::util::JsonStringToMessage(line, &e).ok()) << line;
    events.push_back(e);
  }
  ASSERT_EQ(events.size(), 3u);
  EXPECT_EQ(events[0].job().job_id(), 7);
  EXPECT_EQ(events[2].job().state(), v1::JOB_STATE_SUCCEEDED);
  EXPECT_DOUBLE_EQ(events[2].percent(), 100);

  // An error before the first message is an ordinary HTTP error.
  r = http_->Get("/v1/jobs/0:watch");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
  EXPECT_EQ(ErrorStatus(r), "NOT_FOUND");

  // An error after it ends the stream with an {"error": ...} line.
  r = http_->Get("/v1/jobs/99:watch");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  const size_t nl = r->body.find('\n');
  ASSERT_NE(nl, std::string::npos);
  EXPECT_EQ(r->body.substr(nl + 1),
            "{\"error\":{\"code\":10,\"status\":\"ABORTED\",\"message\":\"engine stopped "
            "mid-job\"}}\n");
}

TEST_F(TransportTest, RestStreamClientDisconnectCancelsTheCall) {
  int chunks = 0;
  auto r = http_->Get("/v1/jobs/1000:watch", [&](const char*, size_t) { return ++chunks < 2; });
  EXPECT_FALSE(r);  // we hung up
  EXPECT_GE(chunks, 1);
  EXPECT_TRUE(WaitFor(service_.endless_cancelled, std::chrono::seconds(5)));
}

TEST_F(TransportTest, ShutdownEndsActiveStreams) {
  std::atomic<bool> got_data{false};
  std::thread client([&] {
    httplib::Client c("127.0.0.1", transport_->http_port());
    c.set_read_timeout(15, 0);
    (void)c.Get("/v1/jobs/1000:watch", [&](const char*, size_t) {
      got_data = true;
      return true;
    });
  });
  ASSERT_TRUE(WaitFor(got_data, std::chrono::seconds(5)));
  const auto start = std::chrono::steady_clock::now();
  transport_->Shutdown();
  const auto took = std::chrono::steady_clock::now() - start;
  client.join();
  EXPECT_LT(took, std::chrono::seconds(3));
  EXPECT_TRUE(service_.endless_cancelled);
}

TEST_F(TransportTest, RestBodyLimitIs413) {
  const std::string big(100 * 1024, ' ');
  auto r = http_->Post("/v1/assets", big, kJson);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 413);
  EXPECT_EQ(ErrorStatus(r), "RESOURCE_EXHAUSTED");
  EXPECT_NE(r->body.find("65536"), std::string::npos) << r->body;
}

TEST_F(TransportTest, HealthzFollowsTheHealthService) {
  auto r = http_->Get("/healthz");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->body, "ok\n");
  transport_->SetServing(false);
  r = http_->Get("/healthz");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 503);
  transport_->SetServing(true);
  r = http_->Get("/healthz");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
}

TEST_F(TransportTest, MetricsCountBothTransportsOnce) {
  ASSERT_TRUE(http_->Post("/v1/assets", R"({"name":"m1"})", kJson));
  ASSERT_TRUE(http_->Get("/v1/assets/none"));
  ASSERT_TRUE(http_->Get("/v2/none"));
  {
    grpc::ClientContext ctx;
    v1::GetAssetRequest get;
    get.set_name("none");
    v1::Asset a;
    EXPECT_EQ(stub_->GetAsset(&ctx, get, &a).error_code(), grpc::StatusCode::NOT_FOUND);
  }
  const std::string svc = "/vlma.v1.AlignmentService/";
  const std::string rest = "vlma_rpc_requests_total{transport=\"rest\",method=\"" + svc;
  const std::string grpc = "vlma_rpc_requests_total{transport=\"grpc\",method=\"" + svc;
  const std::vector<std::string> wants = {
      "# TYPE vlma_rpc_requests_total counter",
      "# TYPE vlma_rpc_duration_seconds histogram",
      rest + "CreateAsset\",code=\"OK\"} 1",
      rest + "GetAsset\",code=\"NOT_FOUND\"} 1",
      grpc + "GetAsset\",code=\"NOT_FOUND\"} 1",
      "vlma_rpc_duration_seconds_count{transport=\"rest\",method=\"" + svc + "CreateAsset\"} 1",
      "vlma_rpc_duration_seconds_bucket{transport=\"grpc\",method=\"" + svc +
          "GetAsset\",le=\"+Inf\"} 1",
      "vlma_http_responses_total{code=\"404\"} 2",
  };
  // HTTP responses are counted just after they are written: poll briefly.
  std::string m;
  for (int attempt = 0; attempt < 100; ++attempt) {
    auto r = http_->Get("/metrics");
    ASSERT_TRUE(r);
    ASSERT_EQ(r->status, 200);
    EXPECT_EQ(r->get_header_value("Content-Type"), kPrometheusContentType);
    m = r->body;
    if (std::all_of(wants.begin(), wants.end(),
                    [&](const std::string& w) { return m.find(w) != std::string::npos; })) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  for (const std::string& want : wants) {
    EXPECT_NE(m.find(want), std::string::npos) << "missing: " << want << "\n" << m;
  }
  // REST calls go through the in-process channel but are not counted as gRPC calls.
  EXPECT_EQ(m.find("transport=\"grpc\",method=\"" + svc + "CreateAsset\""), std::string::npos) << m;
  EXPECT_EQ(transport_->metrics().RenderPrometheus().find("grpc.health"), std::string::npos);
}

TEST_F(TransportTest, CallerOwnedRegistryGetsCallbackGauges) {
  MetricsRegistry registry;
  ASSERT_TRUE(
      registry.AddCallbackGauge("vlma_archive_bytes", "Archive size.", [] { return 42.0; }).ok());
  TransportOptions o;
  o.grpc_address = "127.0.0.1:0";
  o.http_address = "127.0.0.1:0";
  FakeService other;
  auto t = Transport::Start(o, &other, &registry);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  httplib::Client c("127.0.0.1", (*t)->http_port());
  auto r = c.Get("/metrics");
  ASSERT_TRUE(r);
  EXPECT_NE(r->body.find("vlma_archive_bytes 42\n"), std::string::npos) << r->body;
}

TEST_F(TransportTest, PortsInUseAreUnavailable) {
  TransportOptions o;
  o.grpc_address = "127.0.0.1:" + std::to_string(transport_->grpc_port());
  o.http_address = "127.0.0.1:0";
  FakeService other;
  auto t = Transport::Start(o, &other);
  EXPECT_EQ(t.status().code(), StatusCode::kUnavailable) << t.status().ToString();

  o.grpc_address = "127.0.0.1:0";
  o.http_address = "127.0.0.1:" + std::to_string(transport_->http_port());
  t = Transport::Start(o, &other);
  EXPECT_EQ(t.status().code(), StatusCode::kUnavailable) << t.status().ToString();
}

TEST_F(TransportTest, ShutdownIsIdempotentAndStopsBoth) {
  const int http_port = transport_->http_port();
  transport_->Shutdown();
  transport_->Shutdown();
  transport_->Wait();
  httplib::Client c("127.0.0.1", http_port);
  c.set_connection_timeout(1, 0);
  EXPECT_FALSE(c.Get("/healthz"));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(500));
  v1::Asset a;
  EXPECT_FALSE(stub_->GetAsset(&ctx, v1::GetAssetRequest(), &a).ok());
}

// ---- Options ---------------------------------------------------------------------------------

TEST(TransportOptions, Validate) {
  EXPECT_TRUE(TransportOptions().Validate().ok());
  auto bad = [](auto mutate) {
    TransportOptions o;
    mutate(o);
    return o.Validate().code() == StatusCode::kInvalidArgument;
  };
  EXPECT_TRUE(bad([](TransportOptions& o) { o.grpc_address = "localhost"; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.http_address = "127.0.0.1:70000"; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.http_address = ":80"; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.http.max_connections = 0; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.max_message_bytes = 0; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.max_request_body_bytes = 0; }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.http.request_timeout = std::chrono::milliseconds(0); }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.tls_cert_file = "/etc/hostname"; }));  // no key
  EXPECT_TRUE(bad([](TransportOptions& o) { o.allowed_origins = {"evil.example"}; }));  // no scheme
  EXPECT_TRUE(bad([](TransportOptions& o) { o.stream_poll = std::chrono::milliseconds(0); }));
  EXPECT_TRUE(bad([](TransportOptions& o) { o.rest_services.clear(); }));
  TransportOptions unix_socket;
  unix_socket.grpc_address = "unix:/tmp/vlma.sock";
  unix_socket.http_address = "";
  EXPECT_TRUE(unix_socket.Validate().ok());

  std::string host;
  int port = 0;
  ASSERT_TRUE(ParseHostPort("[::1]:8080", &host, &port).ok());
  EXPECT_EQ(host, "::1");
  EXPECT_EQ(port, 8080);
}

TEST(TransportOptions, StartRejectsBadArguments) {
  TransportOptions o;
  o.grpc_address = "127.0.0.1:0";
  o.http_address = "127.0.0.1:0";
  EXPECT_EQ(Transport::Start(o, std::vector<grpc::Service*>{}).status().code(),
            StatusCode::kInvalidArgument);
  FakeService s;
  o.rest_services = {"no.such.Service"};
  EXPECT_EQ(Transport::Start(o, &s).status().code(), StatusCode::kInvalidArgument);
}

TEST(StatusMap, HttpAndVlmaConversions) {
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::INVALID_ARGUMENT), 400);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::NOT_FOUND), 404);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::ALREADY_EXISTS), 409);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::FAILED_PRECONDITION), 409);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::RESOURCE_EXHAUSTED), 429);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::UNAUTHENTICATED), 401);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::PERMISSION_DENIED), 403);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::UNAVAILABLE), 503);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::DEADLINE_EXCEEDED), 504);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::UNIMPLEMENTED), 501);
  EXPECT_EQ(HttpStatusFromGrpc(grpc::StatusCode::DATA_LOSS), 500);
  EXPECT_EQ(JsonErrorBody(grpc::StatusCode::NOT_FOUND, "a \"b\"\n"),
            "{\"code\":5,\"status\":\"NOT_FOUND\",\"message\":\"a \\\"b\\\"\\n\"}");
  for (StatusCode c :
       {StatusCode::kOk, StatusCode::kCancelled, StatusCode::kInvalidArgument,
        StatusCode::kNotFound, StatusCode::kAlreadyExists, StatusCode::kFailedPrecondition,
        StatusCode::kOutOfRange, StatusCode::kResourceExhausted, StatusCode::kDataLoss,
        StatusCode::kUnavailable, StatusCode::kInternal, StatusCode::kUnauthenticated,
        StatusCode::kPermissionDenied}) {
    const Status s(c, c == StatusCode::kOk ? "" : "m");
    const grpc::Status g = ToGrpcStatus(s);
    EXPECT_STREQ(GrpcCodeName(g.error_code()), StatusCodeName(c));
    EXPECT_EQ(FromGrpcStatus(g).code(), c);
  }
}

}  // namespace
}  // namespace vlma::server
