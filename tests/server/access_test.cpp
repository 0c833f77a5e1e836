// Who may do what on vlma-server: the policy table covers every RPC of the proto; the auth
// matrix (every RPC x {no token, wrong, revoked, expired, reader, uploader, admin, admin of
// another asset}) over gRPC and REST, requests generated from the service descriptor so new
// RPCs are covered without editing this file; tokens and audit RPCs.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/generic/generic_stub.h>
#include <google/protobuf/struct.pb.h>
#include <gtest/gtest.h>

#include <map>
#include <set>

#include "server/auth.h"
#include "server/status_map.h"
#include "service_harness.h"
#include "sim/simulator.h"
#include "small_sessions.h"  // (httplib comes with server/transport.h, which tames its <resolv.h>)

namespace vlma::server {
namespace {

namespace pb = google::protobuf;
using namespace testing_harness;  // NOLINT(google-build-using-namespace): the shared harness

constexpr const char* kA = "asset-a";
constexpr const char* kB = "asset-b";
constexpr const char* kMissingAsset = "asset-zzz";
constexpr std::int64_t kMissingId = 999999999;

const pb::ServiceDescriptor* Service() {
  return pb::DescriptorPool::generated_pool()->FindServiceByName("vlma.v1.AlignmentService");
}

std::string FullName(const pb::MethodDescriptor* m) { return "/" + m->service()->full_name() + "/" + m->name(); }

// ---------------------------------------------------------------- the policy table

/// The issue's roles, written down independently of server/auth.cpp.
const std::map<std::string, TokenRole>& Spec() {
  using R = TokenRole;
  static const std::map<std::string, TokenRole> spec = {
      {"CreateAsset", R::kUploader},  {"ListAssets", R::kReader},       {"GetAsset", R::kReader},
      {"BeginUpload", R::kUploader},  {"UploadChunk", R::kUploader},    {"GetUpload", R::kReader},
      {"CommitUpload", R::kUploader}, {"UploadSession", R::kUploader},  {"GetSession", R::kReader},
      {"ListSessions", R::kReader},   {"DeleteSession", R::kAdmin},     {"AlignSession", R::kUploader},
      {"GetJob", R::kReader},         {"ListJobs", R::kReader},         {"CancelJob", R::kUploader},
      {"WatchJob", R::kReader},       {"GetAlignment", R::kReader},     {"ExportTrajectory", R::kReader},
      {"ExportMap", R::kReader},      {"GetAssetHistory", R::kReader},  {"FindObservations", R::kReader},
      {"CreateToken", R::kAdmin},     {"ListTokens", R::kAdmin},        {"RevokeToken", R::kAdmin},
      {"ListAuditEvents", R::kAdmin},  {"GetAssetMap", R::kReader},      {"GetMapTile", R::kReader},
      {"GetThumbnail", R::kReader},    {"GetServerInfo", R::kReader},    {"ListChanges", R::kReader},
      {"GetChange", R::kReader},       {"ExportChangeMap", R::kReader},  {"GetTimeline", R::kReader},
  };
  return spec;
}

TEST(AccessPolicy, EveryRpcOfTheProtoHasAnEntry) {
  const pb::FileDescriptor* file = Service()->file();
  size_t methods = 0;
  for (int s = 0; s < file->service_count(); ++s) {
    for (int i = 0; i < file->service(s)->method_count(); ++i) {
      const pb::MethodDescriptor* m = file->service(s)->method(i);
      ++methods;
      const RpcPolicy* p = FindPolicy(FullName(m));
      ASSERT_NE(p, nullptr) << FullName(m)
                            << " has no entry in server/auth.cpp RpcPolicies(): it would be refused; add one line "
                               "(least role, what the request is about)";
      const auto spec = Spec().find(m->name());
      if (spec != Spec().end()) {
        EXPECT_EQ(p->role, spec->second) << FullName(m);
      }
      if (p->target != AuthTarget::kNone && p->target != AuthTarget::kInHandler && p->target != AuthTarget::kGlobalAdmin) {
        EXPECT_NE(m->input_type()->FindFieldByName(p->field), nullptr) << FullName(m) << " has no field " << p->field;
      }
      static const std::set<std::string> kMutating = {"CreateAsset",  "BeginUpload",   "UploadChunk", "CommitUpload",
                                                      "UploadSession", "DeleteSession", "AlignSession", "CancelJob",
                                                      "CreateToken",  "RevokeToken"};
      if (spec != Spec().end()) {
        EXPECT_EQ(p->mutating, kMutating.count(m->name()) > 0) << FullName(m) << ": mutating calls are audited";
      }
    }
  }
  EXPECT_EQ(RpcPolicies().size(), methods) << "an entry names no RPC of the proto";
  EXPECT_GE(methods, Spec().size());
}

TEST(AccessPolicy, TokenSecretsHashesAndLifetimes) {
  const std::string a = NewTokenSecret(), b = NewTokenSecret();
  EXPECT_EQ(a.size(), 5u + 43u);  // "vlma_" + 256 bits in base64url
  EXPECT_EQ(a.rfind("vlma_", 0), 0u);
  EXPECT_NE(a, b);
  EXPECT_EQ(TokenHash(a).size(), 32u);
  EXPECT_EQ(TokenHash(a), TokenHash(a));
  EXPECT_NE(TokenHash(a), TokenHash(b));
  EXPECT_EQ(ParseTokenLifetime("90d")->count(), 90 * 86400);
  EXPECT_EQ(ParseTokenLifetime("12h")->count(), 12 * 3600);
  EXPECT_EQ(ParseTokenLifetime("never")->count(), 0);
  for (const char* bad : {"", "d", "-1d", "90", "90y", "1.5h", "99999999999d"}) {
    EXPECT_EQ(ParseTokenLifetime(bad).status().code(), StatusCode::kInvalidArgument) << bad;
  }
}

// ---------------------------------------------------------------- the archive of the matrix

/// Two assets (A: a root session, a second session with a cancelled job, an open upload;
/// B: one session) and a token of every kind, built once (see CachedDir).
struct AccessWorld {
  fs::path dir;
  std::int64_t a_root = 0, a_second = 0, b_root = 0, a_job = 0, a_upload = 0;
  std::int64_t a_change = 0;  ///< a change of a_second against a_root (stored directly)
  std::map<std::string, std::string> tokens;  ///< case name -> secret
};

void WriteWorld(const fs::path& dir, const AccessWorld& w) {
  std::ofstream out(dir / "world.txt");
  out << w.a_root << " " << w.a_second << " " << w.b_root << " " << w.a_job << " " << w.a_upload << " " << w.a_change
      << "\n";
  for (const auto& [k, v] : w.tokens) out << k << " " << v << "\n";
}

AccessWorld ReadWorld(const fs::path& dir) {
  AccessWorld w;
  w.dir = dir;
  std::ifstream in(dir / "world.txt");
  in >> w.a_root >> w.a_second >> w.b_root >> w.a_job >> w.a_upload >> w.a_change;
  std::string k, v;
  while (in >> k >> v) w.tokens[k] = v;
  return w;
}

std::string MakeToken(Archive& archive, const std::string& name, TokenRole role, std::vector<std::string> assets = {}) {
  auto t = CreateApiToken(archive, name, role, assets, std::chrono::seconds(0));
  EXPECT_TRUE(t.ok()) << t.status().ToString();
  return t.ok() ? t->secret : "";
}

void BuildWorld(const fs::path& dir) {
  const fs::path sims = SmallSessions();
  ASSERT_FALSE(sims.empty());
  AccessWorld w;
  {
    auto archive = Archive::Open(dir / "archive.db");
    ASSERT_TRUE(archive.ok()) << archive.status().ToString();
    w.tokens["reader"] = MakeToken(**archive, "reader", TokenRole::kReader);
    w.tokens["uploader"] = MakeToken(**archive, "uploader", TokenRole::kUploader);
    w.tokens["admin"] = MakeToken(**archive, "admin", TokenRole::kAdmin);
    w.tokens["other-asset"] = MakeToken(**archive, "other-asset", TokenRole::kAdmin, {kB});
    w.tokens["revoked"] = MakeToken(**archive, "revoked", TokenRole::kAdmin);
    ASSERT_TRUE((*archive)->RevokeToken("revoked").ok());
    const std::string expired = NewTokenSecret();
    NewToken t;
    t.name = "expired";
    t.role = TokenRole::kAdmin;
    t.expires_at = 1;  // 1970
    t.hash = TokenHash(expired);
    ASSERT_TRUE((*archive)->CreateToken(t).ok());
    w.tokens["expired"] = expired;
  }
  ServerOptions o;
  auto server = Server::Start(dir, o);
  ASSERT_NE(server, nullptr);
  const std::string admin = w.tokens["admin"];
  Stub& stub = server->stub();
  for (const char* asset : {kA, kB}) {
    v1::CreateAssetRequest r;
    r.set_name(asset);
    v1::Asset out;
    ASSERT_TRUE(stub.CreateAsset(Ctx(60, admin).get(), r, &out).ok());
  }
  const auto upload = [&](const char* asset, const std::string& name, int k) {
    const std::string tar = TarOf(sims / ("session_" + std::to_string(k)));
    v1::BeginUploadRequest b;
    b.set_asset(asset);
    b.set_session_name(name);
    b.set_total_bytes(static_cast<std::int64_t>(tar.size()));
    b.set_sha256(Sha256Hex(tar));
    v1::Upload up;
    EXPECT_TRUE(stub.BeginUpload(Ctx(60, admin).get(), b, &up).ok());
    for (size_t off = 0; off < tar.size(); off += 1 << 20) {
      v1::UploadChunkRequest c;
      c.set_upload_id(up.upload_id());
      c.set_offset(static_cast<std::int64_t>(off));
      c.set_data(tar.substr(off, 1 << 20));
      c.set_crc32(Crc32(c.data()));
      v1::UploadChunkResponse cr;
      EXPECT_TRUE(stub.UploadChunk(Ctx(60, admin).get(), c, &cr).ok());
    }
    v1::CommitUploadRequest c;
    c.set_upload_id(up.upload_id());
    v1::Session s;
    const grpc::Status st = stub.CommitUpload(Ctx(600, admin).get(), c, &s);
    EXPECT_TRUE(st.ok()) << st.error_message();
    return s.session_id();
  };
  w.a_root = upload(kA, "a-root", 0);
  w.a_second = upload(kA, "a-second", 1);
  w.b_root = upload(kB, "b-root", 0);
  v1::AlignSessionRequest align;
  align.set_session_id(w.a_second);
  align.set_method("lma");
  v1::Job job;
  ASSERT_TRUE(stub.AlignSession(Ctx(60, admin).get(), align, &job).ok());
  v1::CancelJobRequest cancel;
  cancel.set_job_id(job.job_id());
  v1::Job cancelled;
  ASSERT_TRUE(stub.CancelJob(Ctx(60, admin).get(), cancel, &cancelled).ok());
  w.a_job = job.job_id();
  v1::BeginUploadRequest open;
  open.set_asset(kA);
  open.set_session_name("a-open");
  open.set_total_bytes(1000);
  open.set_sha256(std::string(64, 'a'));
  v1::Upload up;
  ASSERT_TRUE(stub.BeginUpload(Ctx(60, admin).get(), open, &up).ok());
  w.a_upload = up.upload_id();
  ASSERT_TRUE(w.a_root > 0 && w.a_second > 0 && w.b_root > 0);
  server.reset();
  {  // A change report of a_second against a_root, so GetChange has an object (deleting
     // a_second, as the audit test does, takes it along).
    auto archive = Archive::Open(dir / "archive.db");
    ASSERT_TRUE(archive.ok()) << archive.status().ToString();
    NewChangeReport report;
    report.reference_session_id = w.a_root;
    changes::Change c;
    c.center = c.from_center = Eigen::Vector3d(1, 2, 1);
    c.box = Eigen::AlignedBox3d(Eigen::Vector3d(0.8, 1.8, 0.8), Eigen::Vector3d(1.2, 2.2, 1.2));
    report.report.changes = {c};
    changes::CorePoint k;
    k.change_id = 0;
    report.report.cores = {k};
    ASSERT_TRUE((*archive)->StoreChangeReport(w.a_second, report).ok());
    ChangeFilter f;
    f.asset_id = (*archive)->FindAsset(kA)->id;
    auto listed = (*archive)->ListChanges(f);
    ASSERT_TRUE(listed.ok() && listed->size() == 1u);
    w.a_change = listed->front().id;
  }
  WriteWorld(dir, w);
}

/// A private copy of the world (the matrix must not change the cached one).
AccessWorld World(const std::string& name) {
  static const fs::path cache = CachedDir("vlma_access_test_" + ExeStamp(), BuildWorld);
  EXPECT_FALSE(cache.empty());
  const fs::path dir = FreshDir(name);
  if (!cache.empty()) fs::copy(cache, dir, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  return ReadWorld(dir);
}

// ---------------------------------------------------------------- generic requests and calls

/// What a generated request points at.
struct Targets {
  std::string asset;
  std::int64_t session = 0, job = 0, upload = 0, change = 0;
};

/// Fills the fields named like the policy targets (asset / name, session_id, job_id,
/// upload_id, resume_upload_id), recursing into the first message field of a oneof (the
/// UploadSession stream's `begin`). Everything else stays at its default.
void Fill(pb::Message* m, const Targets& t) {
  const pb::Descriptor* d = m->GetDescriptor();
  const pb::Reflection* r = m->GetReflection();
  std::set<const pb::OneofDescriptor*> oneofs_done;
  for (int i = 0; i < d->field_count(); ++i) {
    const pb::FieldDescriptor* f = d->field(i);
    if (f->is_repeated()) continue;
    if (const pb::OneofDescriptor* o = f->containing_oneof(); o != nullptr) {
      if (oneofs_done.count(o) > 0) continue;
      if (f->cpp_type() != pb::FieldDescriptor::CPPTYPE_MESSAGE) continue;
      oneofs_done.insert(o);
      Fill(r->MutableMessage(m, f), t);
      continue;
    }
    const std::string& n = f->name();
    if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_STRING && (n == "asset" || n == "name")) r->SetString(m, f, t.asset);
    if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_INT64) {
      if (n == "session_id") r->SetInt64(m, f, t.session);
      if (n == "job_id") r->SetInt64(m, f, t.job);
      if (n == "change_id") r->SetInt64(m, f, t.change);
      if (n == "upload_id" || n == "resume_upload_id") r->SetInt64(m, f, t.upload);
    }
  }
}

std::unique_ptr<pb::Message> Request(const pb::MethodDescriptor* m, const Targets& t) {
  std::unique_ptr<pb::Message> req(pb::MessageFactory::generated_factory()->GetPrototype(m->input_type())->New());
  Fill(req.get(), t);
  return req;
}

/// One call of any kind (unary or streaming; one request message), reading every reply.
grpc::Status CallGrpc(const std::shared_ptr<grpc::Channel>& channel, const pb::MethodDescriptor* m,
                      const pb::Message& request, const std::string& authorization) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  if (!authorization.empty()) ctx.AddMetadata("authorization", authorization);
  grpc::CompletionQueue cq;
  grpc::GenericStub stub(channel);
  const auto wait = [&cq] {
    void* tag = nullptr;
    bool ok = false;
    return cq.Next(&tag, &ok) && ok;
  };
  grpc::Status status;
  {
    auto call = stub.PrepareCall(&ctx, FullName(m), &cq);
    call->StartCall(nullptr);
    wait();
    std::string bytes;
    request.SerializeToString(&bytes);
    grpc::Slice slice(bytes);
    call->WriteLast(grpc::ByteBuffer(&slice, 1), grpc::WriteOptions(), nullptr);
    wait();
    grpc::ByteBuffer reply;
    for (;;) {
      call->Read(&reply, nullptr);
      if (!wait()) break;
    }
    call->Finish(&status, nullptr);
    wait();
  }
  cq.Shutdown();
  void* tag = nullptr;
  bool ok = false;
  while (cq.Next(&tag, &ok)) {
  }
  return status;
}

struct HttpResult {
  int status = 0;
  std::string body;
  std::string www_authenticate;
};

/// The REST form of a generated request (path variables from its fields, the rest as the
/// JSON body or as query parameters), through the route of `m`. status 0: no route.
HttpResult CallRest(int port, const std::vector<RouteInfo>& routes, const pb::MethodDescriptor* m,
                    const pb::Message& request, const std::string& authorization) {
  const auto route = std::find_if(routes.begin(), routes.end(), [&](const RouteInfo& r) { return r.grpc_method == FullName(m); });
  if (route == routes.end()) return {};
  std::unique_ptr<pb::Message> rest(request.New());
  rest->CopyFrom(request);
  std::string path;
  for (size_t i = 0; i < route->path_template.size();) {
    if (route->path_template[i] == '{') {
      const size_t close = route->path_template.find('}', i);
      const std::string field = route->path_template.substr(i + 1, close - i - 1);
      const pb::FieldDescriptor* f = rest->GetDescriptor()->FindFieldByName(field);
      const pb::Reflection* reflection = rest->GetReflection();
      switch (f->cpp_type()) {
        case pb::FieldDescriptor::CPPTYPE_STRING: path += reflection->GetString(*rest, f); break;
        case pb::FieldDescriptor::CPPTYPE_INT32: path += std::to_string(reflection->GetInt32(*rest, f)); break;
        default: path += std::to_string(reflection->GetInt64(*rest, f)); break;
      }
      rest->GetReflection()->ClearField(rest.get(), f);
      i = close + 1;
    } else {
      path += route->path_template[i++];
    }
  }
  std::string json;
  pb::util::JsonPrintOptions print;
  (void)pb::util::MessageToJsonString(*rest, &json, print);
  httplib::Client http("127.0.0.1", port);
  http.set_read_timeout(60, 0);
  httplib::Headers headers;
  if (!authorization.empty()) headers.emplace("Authorization", authorization);
  const auto send = [&]() -> httplib::Result {
    if (route->http_method == "POST" && !route->body.empty()) {
      return http.Post(path.c_str(), headers, json, "application/json");
    }
    std::string query;  // a rule without a body: every field left is a query parameter
    pb::Struct fields;
    (void)pb::util::JsonStringToMessage(json, &fields);
    for (const auto& [k, v] : fields.fields()) {
      query += (query.empty() ? "?" : "&") + k + "=" +
               (v.has_string_value() ? v.string_value() : std::to_string(static_cast<long long>(v.number_value())));
    }
    if (route->http_method == "DELETE") return http.Delete((path + query).c_str(), headers);
    if (route->http_method == "POST") return http.Post((path + query).c_str(), headers, "", "application/json");
    return http.Get((path + query).c_str(), headers);
  };
  const httplib::Result r = send();
  if (!r) return {-1, "no response: " + httplib::to_string(r.error()), ""};
  return {r->status, r->body, r->get_header_value("WWW-Authenticate")};
}

/// " <id> " (appended: GCC 12 warns falsely on " " + temporary + " ").
std::string Spaced(std::int64_t id) {
  std::string s(1, ' ');
  s += std::to_string(id);
  s += ' ';
  return s;
}

std::string Replace(std::string s, const std::string& from, const std::string& to) {
  for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size())) s.replace(at, from.size(), to);
  return s;
}

// ---------------------------------------------------------------- the matrix

struct Case {
  const char* name;    ///< token case (AccessWorld::tokens key) or "none" / "wrong"
  bool valid;          ///< a valid token
  TokenRole role = TokenRole::kReader;
};

TEST(AccessMatrix, EveryRpcTimesEveryCallerOverGrpcAndRest) {
  AccessWorld w = World("matrix");
  auto server = Server::Start(w.dir, ServerOptions{});
  ASSERT_NE(server, nullptr);
  const auto channel = grpc::CreateChannel(server->transport().grpc_target(), grpc::InsecureChannelCredentials());
  const std::vector<RouteInfo> routes = server->transport().gateway().routes();
  const int port = server->http_port();
  const Targets in_a{kA, w.a_root, w.a_job, w.a_upload, w.a_change};
  const Targets missing{kMissingAsset, kMissingId, kMissingId, kMissingId, kMissingId};
  const std::vector<Case> cases = {
      {"none", false},           {"wrong", false},           {"revoked", false},
      {"expired", false},        {"reader", true, TokenRole::kReader},
      {"uploader", true, TokenRole::kUploader},               {"admin", true, TokenRole::kAdmin},
      {"other-asset", true, TokenRole::kAdmin},
  };
  const auto bearer = [&](const std::string& c) -> std::string {
    if (c == "none") return "";
    if (c == "wrong") return "Bearer " + NewTokenSecret();
    return "Bearer " + w.tokens.at(c);
  };
  size_t checked = 0;
  const pb::ServiceDescriptor* service = Service();
  for (int i = 0; i < service->method_count(); ++i) {
    const pb::MethodDescriptor* m = service->method(i);
    const RpcPolicy* policy = FindPolicy(FullName(m));
    ASSERT_NE(policy, nullptr) << FullName(m);
    const std::unique_ptr<pb::Message> request = Request(m, in_a);
    // The unrestricted admin's outcome: every caller the policy admits gets the same.
    const grpc::Status admin = CallGrpc(channel, m, *request, bearer("admin"));
    const bool has_target = policy->target != AuthTarget::kNone && policy->target != AuthTarget::kGlobalAdmin;
    EXPECT_NE(admin.error_code(), grpc::StatusCode::UNAUTHENTICATED) << m->name() << ": " << admin.error_message();
    EXPECT_NE(admin.error_code(), grpc::StatusCode::PERMISSION_DENIED) << m->name() << ": " << admin.error_message();
    if (has_target) {
      EXPECT_NE(admin.error_code(), grpc::StatusCode::NOT_FOUND) << m->name() << ": " << admin.error_message();
    }
    for (const Case& c : cases) {
      SCOPED_TRACE(std::string(m->name()) + " as " + c.name);
      grpc::StatusCode want = admin.error_code();
      std::string want_message = admin.error_message();
      if (!c.valid) {
        want = grpc::StatusCode::UNAUTHENTICATED;
      } else if (c.role < policy->role) {
        want = grpc::StatusCode::PERMISSION_DENIED;
      } else if (std::string(c.name) == "other-asset") {
        if (policy->target == AuthTarget::kGlobalAdmin ||
            (policy->target == AuthTarget::kAssetName && policy->mutating && std::string(policy->field) == "name")) {
          want = grpc::StatusCode::PERMISSION_DENIED;  // tokens / audit; creating an asset outside the scope
        } else if (has_target) {
          // Exactly what the same caller gets for objects that do not exist.
          const std::unique_ptr<pb::Message> unknown = Request(m, missing);
          const grpc::Status none = CallGrpc(channel, m, *unknown, bearer(c.name));
          EXPECT_EQ(none.error_code(), grpc::StatusCode::NOT_FOUND) << none.error_message();
          want = grpc::StatusCode::NOT_FOUND;
          want_message = none.error_message();
        }
      }
      const grpc::Status got = CallGrpc(channel, m, *request, bearer(c.name));
      EXPECT_EQ(got.error_code(), want) << got.error_message();
      if (std::string(c.name) == "other-asset" && want == grpc::StatusCode::NOT_FOUND) {
        // The message names the object as asked for, like the unknown one.
        std::string normalised = Replace(got.error_message(), kA, kMissingAsset);
        for (const std::int64_t id : {in_a.session, in_a.job, in_a.upload, in_a.change}) {
          normalised = Replace(normalised, Spaced(id), Spaced(kMissingId));
        }
        EXPECT_EQ(normalised, want_message);
      }
      // The same over REST (methods with a google.api.http rule).
      const HttpResult rest = CallRest(port, routes, m, *request, bearer(c.name));
      if (rest.status != 0) {
        EXPECT_EQ(rest.status, HttpStatusFromGrpc(want)) << rest.body;
        if (want == grpc::StatusCode::UNAUTHENTICATED) {
          EXPECT_EQ(rest.www_authenticate.rfind("Bearer", 0), 0u);
        }
      }
      ++checked;
    }
  }
  EXPECT_EQ(checked, static_cast<size_t>(service->method_count()) * cases.size());
}

TEST(AccessMatrix, ListsAreFilteredToTheScope) {
  AccessWorld w = World("lists");
  auto server = Server::Start(w.dir, ServerOptions{});
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  v1::ListAssetsResponse assets;
  ASSERT_TRUE(stub.ListAssets(Ctx(60, w.tokens["other-asset"]).get(), v1::ListAssetsRequest(), &assets).ok());
  ASSERT_EQ(assets.assets_size(), 1);
  EXPECT_EQ(assets.assets(0).name(), kB);
  v1::ListJobsResponse jobs;
  ASSERT_TRUE(stub.ListJobs(Ctx(60, w.tokens["other-asset"]).get(), v1::ListJobsRequest(), &jobs).ok());
  EXPECT_EQ(jobs.jobs_size(), 0) << "asset A's job is hidden";
  ASSERT_TRUE(stub.ListJobs(Ctx(60, w.tokens["reader"]).get(), v1::ListJobsRequest(), &jobs).ok());
  EXPECT_EQ(jobs.jobs_size(), 1);
  ASSERT_TRUE(stub.ListAssets(Ctx(60, w.tokens["reader"]).get(), v1::ListAssetsRequest(), &assets).ok());
  EXPECT_EQ(assets.assets_size(), 2);
  // A scoped token cannot name another asset's session as a reference or export frame.
  v1::AlignSessionRequest align;
  align.set_session_id(w.b_root);
  align.mutable_options()->add_reference_session_ids(w.a_root);
  v1::Job job;
  const grpc::Status s = stub.AlignSession(Ctx(60, w.tokens["other-asset"]).get(), align, &job);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << s.error_message();
  EXPECT_EQ(s.error_message(), "session " + std::to_string(w.a_root) + " not found");
  v1::ExportTrajectoryRequest frame;
  frame.set_session_id(w.b_root);
  frame.set_frame("session:" + std::to_string(w.a_root));
  v1::ExportTrajectoryResponse traj;
  EXPECT_EQ(stub.ExportTrajectory(Ctx(60, w.tokens["other-asset"]).get(), frame, &traj).error_code(),
            grpc::StatusCode::NOT_FOUND);
}

TEST(AccessTokens, AdminRpcsCreateListAndRevokeAndTheNewTokenWorks) {
  AccessWorld w = World("tokens");
  auto server = Server::Start(w.dir, ServerOptions{});
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  v1::CreateTokenRequest create;
  create.set_name("field-tablet");
  create.set_role(v1::TOKEN_ROLE_READER);
  create.add_assets(kA);
  create.set_ttl_seconds(3600);
  v1::CreateTokenResponse made;
  ASSERT_TRUE(stub.CreateToken(Ctx(60, w.tokens["admin"]).get(), create, &made).ok());
  EXPECT_EQ(made.secret().rfind("vlma_", 0), 0u);
  EXPECT_TRUE(made.token().has_expire_time());
  v1::GetAssetRequest get;
  get.set_name(kA);
  v1::Asset asset;
  EXPECT_TRUE(stub.GetAsset(Ctx(60, made.secret()).get(), get, &asset).ok());
  get.set_name(kB);
  EXPECT_EQ(stub.GetAsset(Ctx(60, made.secret()).get(), get, &asset).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::ListTokensResponse list;
  ASSERT_TRUE(stub.ListTokens(Ctx(60, w.tokens["admin"]).get(), v1::ListTokensRequest(), &list).ok());
  EXPECT_EQ(list.tokens_size(), 7);
  for (const v1::Token& t : list.tokens()) EXPECT_EQ(t.ByteSizeLong() > 0, true);
  v1::RevokeTokenRequest revoke;
  revoke.set_name("field-tablet");
  v1::Token revoked;
  ASSERT_TRUE(stub.RevokeToken(Ctx(60, w.tokens["admin"]).get(), revoke, &revoked).ok());
  EXPECT_TRUE(revoked.has_revoke_time());
  get.set_name(kA);
  const grpc::Status after = stub.GetAsset(Ctx(60, made.secret()).get(), get, &asset);
  EXPECT_EQ(after.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_NE(after.error_message().find("revoked"), std::string::npos) << after.error_message();
  // The secret never appears in what the server stores or lists.
  std::ifstream db(w.dir / "archive.db", std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(db)), std::istreambuf_iterator<char>());
  EXPECT_EQ(bytes.find(made.secret()), std::string::npos);
}

TEST(AccessAudit, MutatingCallsAndRefusalsAreLoggedWithTokenTargetAndResult) {
  AccessWorld w = World("audit");
  auto server = Server::Start(w.dir, ServerOptions{});
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  v1::DeleteSessionRequest del;
  del.set_session_id(w.a_second);
  v1::DeleteSessionResponse deleted;
  EXPECT_EQ(stub.DeleteSession(Ctx(60, w.tokens["reader"]).get(), del, &deleted).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(stub.DeleteSession(Ctx(60, w.tokens["admin"]).get(), del, &deleted).ok());
  v1::GetSessionRequest get;  // reads are not audited
  get.set_session_id(w.a_root);
  v1::Session session;
  EXPECT_TRUE(stub.GetSession(Ctx(60, w.tokens["reader"]).get(), get, &session).ok());
  httplib::Client http("127.0.0.1", server->http_port());
  auto r = http.Post("/v1/assets", httplib::Headers{{"Authorization", "Bearer " + w.tokens["uploader"]}},
                     R"({"name": "asset-c"})", "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200) << r->body;

  v1::ListAuditEventsRequest q;
  v1::ListAuditEventsResponse events;
  ASSERT_TRUE(stub.ListAuditEvents(Ctx(60, w.tokens["admin"]).get(), q, &events).ok());
  ASSERT_GE(events.events_size(), 3);
  const v1::AuditEvent& rest = events.events(0);  // newest first
  EXPECT_EQ(rest.token(), "uploader");
  EXPECT_EQ(rest.method(), "/vlma.v1.AlignmentService/CreateAsset");
  EXPECT_EQ(rest.target(), "asset 'asset-c'");
  EXPECT_EQ(rest.status(), "OK");
  EXPECT_EQ(rest.peer().rfind("http:", 0), 0u) << rest.peer();
  EXPECT_EQ(events.events(1).token(), "admin");
  EXPECT_EQ(events.events(1).target(), "session " + std::to_string(w.a_second));
  EXPECT_EQ(events.events(1).asset(), kA);
  EXPECT_EQ(events.events(2).token(), "reader");
  EXPECT_EQ(events.events(2).status(), "PERMISSION_DENIED");
  for (const v1::AuditEvent& e : events.events()) EXPECT_NE(e.method(), "/vlma.v1.AlignmentService/GetSession");
  q.set_asset(kA);
  ASSERT_TRUE(stub.ListAuditEvents(Ctx(60, w.tokens["admin"]).get(), q, &events).ok());
  for (const v1::AuditEvent& e : events.events()) EXPECT_EQ(e.asset(), kA);
  EXPECT_EQ(stub.ListAuditEvents(Ctx(60, w.tokens["other-asset"]).get(), q, &events).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
}

TEST(AccessHealth, HealthIsPublicEverythingElseNeedsAToken) {
  AccessWorld w = World("health");
  auto server = Server::Start(w.dir, ServerOptions{});
  ASSERT_NE(server, nullptr);
  httplib::Client http("127.0.0.1", server->http_port());
  auto healthz = http.Get("/healthz");
  ASSERT_TRUE(healthz);
  EXPECT_EQ(healthz->status, 200);
  auto metrics = http.Get("/v1/assets");
  ASSERT_TRUE(metrics);
  EXPECT_EQ(metrics->status, 401);
  auto basic = http.Get("/v1/assets", httplib::Headers{{"Authorization", "Basic dXNlcjpwdw=="}});
  ASSERT_TRUE(basic);
  EXPECT_EQ(basic->status, 401);
  EXPECT_TRUE(server->transport().IsServing()) << "gRPC health answers without a token";
}

}  // namespace
}  // namespace vlma::server
