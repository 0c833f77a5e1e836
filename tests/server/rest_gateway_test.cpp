#include "server/rest_gateway.h"

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <set>

#include "vlma/v1/vlma.grpc.pb.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {
namespace {

namespace v1 = ::vlma::v1;
using Kind = PathTemplate::Segment::Kind;

const google::protobuf::ServiceDescriptor* Service() {
  return v1::Asset::descriptor()->file()->FindServiceByName("AlignmentService");
}

TEST(PathTemplate, ParsesVariablesWildcardsAndVerbs) {
  Result<PathTemplate> t = ParsePathTemplate("/v1/assets/{name}");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  ASSERT_EQ(t->segments.size(), 3u);
  EXPECT_EQ(t->segments[2].kind, Kind::kWildcard);
  ASSERT_EQ(t->variables.size(), 1u);
  EXPECT_EQ(t->variables[0].field_path, "name");
  EXPECT_EQ(t->literal_count(), 2u);
  EXPECT_TRUE(t->verb.empty());

  t = ParsePathTemplate("/v1/{parent.name=assets/*}/uploads/{upload_id}:commit");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->verb, "commit");
  ASSERT_EQ(t->segments.size(), 5u);
  EXPECT_EQ(t->variables[0].begin, 1u);
  EXPECT_EQ(t->variables[0].end, 3u);
  EXPECT_EQ(t->variables[1].field_path, "upload_id");

  t = ParsePathTemplate("/v1/files/{path=**}");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->segments.back().kind, Kind::kDeepWildcard);
}

TEST(PathTemplate, RejectsMalformedTemplates) {
  for (const char* bad : {"", "v1/x", "/v1/{a", "/v1/**/x", "/v1/", "/v1/{a{b}}", "/v1/{1a}",
                          "/v1//x", "/v1/x:", "/v1/{a}b", "/v1/{a=}"}) {
    EXPECT_FALSE(ParsePathTemplate(bad).ok()) << bad;
  }
  Result<PathTemplate> t = ParsePathTemplate("/v1/**/x");
  EXPECT_NE(t.status().message().find("'**' must be the last"), std::string::npos)
      << t.status().message();
}

TEST(PathTemplate, MatchesAndDecodes) {
  std::vector<std::pair<std::string, std::string>> b;
  PathTemplate t = *ParsePathTemplate("/v1/assets/{name}/sessions");
  EXPECT_TRUE(MatchPathTemplate(t, {"v1", "assets", "bridge%20a", "sessions"}, &b));
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0], std::make_pair(std::string("name"), std::string("bridge a")));
  EXPECT_FALSE(MatchPathTemplate(t, {"v1", "assets", "x"}, &b));
  EXPECT_FALSE(MatchPathTemplate(t, {"v1", "asset", "x", "sessions"}, &b));
  EXPECT_FALSE(MatchPathTemplate(t, {"v1", "assets", "", "sessions"}, &b));
  EXPECT_FALSE(MatchPathTemplate(t, {"v1", "assets", "%zz", "sessions"}, &b));

  PathTemplate deep = *ParsePathTemplate("/v1/files/{path=**}");
  EXPECT_TRUE(MatchPathTemplate(deep, {"v1", "files", "a", "b", "c.txt"}, &b));
  EXPECT_EQ(b[0].second, "a/b/c.txt");
  EXPECT_TRUE(MatchPathTemplate(deep, {"v1", "files"}, &b));
  EXPECT_EQ(b[0].second, "");
}

TEST(PercentDecode, HandlesEscapesAndPlus) {
  EXPECT_EQ(*PercentDecode("a%2Fb+c", false), "a/b+c");
  EXPECT_EQ(*PercentDecode("a%2fb+c", true), "a/b c");
  EXPECT_FALSE(PercentDecode("a%2", false).ok());
  EXPECT_FALSE(PercentDecode("a%g0", false).ok());
}

TEST(SetFieldFromString, ScalarsEnumsRepeatedAndNested) {
  v1::AlignSessionRequest align;
  ASSERT_TRUE(SetFieldFromString(&align, "session_id", "-5").ok());
  ASSERT_TRUE(SetFieldFromString(&align, "sessionId", "9223372036854775807").ok());
  EXPECT_EQ(align.session_id(), 9223372036854775807LL);
  ASSERT_TRUE(SetFieldFromString(&align, "options.lidar_retrieval", "false").ok());
  EXPECT_TRUE(align.options().has_lidar_retrieval());
  EXPECT_FALSE(align.options().lidar_retrieval());
  ASSERT_TRUE(SetFieldFromString(&align, "options.referenceSessionIds", "3").ok());
  ASSERT_TRUE(SetFieldFromString(&align, "options.reference_session_ids", "4").ok());
  EXPECT_EQ(align.options().reference_session_ids_size(), 2);

  v1::ListJobsRequest jobs;
  ASSERT_TRUE(SetFieldFromString(&jobs, "states", "JOB_STATE_RUNNING").ok());
  ASSERT_TRUE(SetFieldFromString(&jobs, "states", "4").ok());
  ASSERT_EQ(jobs.states_size(), 2);
  EXPECT_EQ(jobs.states(0), v1::JOB_STATE_RUNNING);
  EXPECT_EQ(jobs.states(1), v1::JOB_STATE_FAILED);

  v1::UploadChunkRequest chunk;
  ASSERT_TRUE(SetFieldFromString(&chunk, "data", "aGVsbG8=").ok());
  EXPECT_EQ(chunk.data(), "hello");
  ASSERT_TRUE(SetFieldFromString(&chunk, "data", "_-8").ok());  // URL-safe, unpadded
  EXPECT_EQ(chunk.data(), "\xff\xef");
  ASSERT_TRUE(SetFieldFromString(&chunk, "crc32", "4294967295").ok());
  EXPECT_TRUE(chunk.has_crc32());

  v1::FindObservationsRequest find;
  ASSERT_TRUE(SetFieldFromString(&find, "x", "1.5e3").ok());
  ASSERT_TRUE(SetFieldFromString(&find, "radius_m", "-0.25").ok());
  EXPECT_DOUBLE_EQ(find.x(), 1500);
  EXPECT_DOUBLE_EQ(find.radius_m(), -0.25);
}

TEST(SetFieldFromString, ErrorsNameTheField) {
  v1::AlignSessionRequest align;
  v1::UploadChunkRequest chunk;
  v1::ListJobsRequest jobs;
  struct Case {
    google::protobuf::Message* m;
    const char* path;
    const char* value;
    const char* expect;  // in the message
  };
  const Case cases[] = {
      {&align, "session_id", "5x", "session_id"},
      {&align, "session_id", "", "session_id"},
      {&align, "session_id", "99999999999999999999", "session_id"},
      {&align, "options", "x", "options.<field>"},
      {&align, "nope", "1", "nope"},
      {&align, "method.x", "1", "not a singular message"},
      {&align, "options.lidar_retrieval", "yes", "bool"},
      {&chunk, "crc32", "-1", "crc32"},
      {&chunk, "data", "a", "base64"},
      {&jobs, "states", "JOB_STATE_BOGUS", "vlma.v1.JobState"},
      {&jobs, "states", "42", "vlma.v1.JobState"},
  };
  for (const Case& c : cases) {
    Status st = SetFieldFromString(c.m, c.path, c.value);
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument) << c.path << "=" << c.value;
    EXPECT_NE(st.message().find(c.expect), std::string::npos)
        << c.path << "=" << c.value << ": " << st.message();
  }
}

TEST(RestGateway, MapsEveryAnnotatedRpcOfTheService) {
  const auto* service = Service();
  auto channel = grpc::CreateChannel("127.0.0.1:1", grpc::InsecureChannelCredentials());
  Result<std::unique_ptr<RestGateway>> g = RestGateway::Create({service}, channel);
  ASSERT_TRUE(g.ok()) << g.status().ToString();
  const std::vector<RouteInfo> routes = (*g)->routes();
  // Every RPC but the client-streaming UploadSession has exactly one route.
  EXPECT_EQ(routes.size(), static_cast<size_t>(service->method_count() - 1));
  std::set<std::string> methods;
  for (const RouteInfo& r : routes) methods.insert(r.grpc_method);
  EXPECT_EQ(methods.size(), routes.size());
  EXPECT_EQ(methods.count("/vlma.v1.AlignmentService/UploadSession"), 0u);
  auto find = [&](const std::string& m) {
    return *std::find_if(routes.begin(), routes.end(),
                         [&](const RouteInfo& r) { return r.grpc_method == m; });
  };
  const RouteInfo commit = find("/vlma.v1.AlignmentService/CommitUpload");
  EXPECT_EQ(commit.http_method, "POST");
  EXPECT_EQ(commit.path_template, "/v1/uploads/{upload_id}:commit");
  EXPECT_EQ(commit.body, "*");
  const RouteInfo watch = find("/vlma.v1.AlignmentService/WatchJob");
  EXPECT_EQ(watch.http_method, "GET");
  EXPECT_TRUE(watch.server_streaming);
  EXPECT_EQ(find("/vlma.v1.AlignmentService/DeleteSession").http_method, "DELETE");
  EXPECT_TRUE(find("/vlma.v1.AlignmentService/ExportMap").server_streaming);
  for (const RouteInfo& r : routes) {
    EXPECT_EQ(r.path_template.rfind("/v1/", 0), 0u) << r.path_template;
  }
}

TEST(RestGateway, RejectsNullArguments) {
  auto channel = grpc::CreateChannel("127.0.0.1:1", grpc::InsecureChannelCredentials());
  EXPECT_FALSE(RestGateway::Create({Service()}, nullptr).ok());
  EXPECT_FALSE(RestGateway::Create({nullptr}, channel).ok());
}

TEST(RestGateway, RoutingNeedsNoServerForErrors) {
  // Unmatched paths and methods, and conversion errors, are answered before any call.
  auto channel = grpc::CreateChannel("127.0.0.1:1", grpc::InsecureChannelCredentials());
  auto g = RestGateway::Create({Service()}, channel).value();
  HttpResponse r = g->Handle({"GET", "/v2/x", "", {}});
  EXPECT_EQ(r.status, 404);
  EXPECT_TRUE(r.grpc_method.empty());
  r = g->Handle({"PUT", "/v1/assets", "", {}});
  EXPECT_EQ(r.status, 405);
  ASSERT_EQ(r.headers.size(), 1u);
  EXPECT_EQ(r.headers[0].first, "Allow");
  EXPECT_EQ(r.headers[0].second, "POST, GET");
  // The verb route wins over GET /v1/jobs/{job_id}: POST-only, so 405, not a bad job_id.
  r = g->Handle({"GET", "/v1/jobs/5:cancel", "", {}});
  EXPECT_EQ(r.status, 405) << r.body;
  r = g->Handle({"GET", "/v1/sessions/abc/alignment", "", {}});
  EXPECT_EQ(r.status, 400);
  EXPECT_NE(r.body.find("session_id"), std::string::npos) << r.body;
  r = g->Handle({"DELETE", "/v1/sessions/5", "{\"force\":true}", {}});
  EXPECT_EQ(r.status, 400);
  EXPECT_NE(r.body.find("no request body"), std::string::npos) << r.body;
  r = g->Handle({"POST", "/v1/sessions/5:align?method=x", "{}", {}});
  EXPECT_EQ(r.status, 400);
  EXPECT_NE(r.body.find("query parameters are not accepted"), std::string::npos) << r.body;
}

}  // namespace
}  // namespace vlma::server
