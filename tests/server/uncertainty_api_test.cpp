// The per-pose uncertainty of an alignment through the API: GetAlignment's uncertainty and
// quality sigmas, ExportTrajectory with_covariance (the CSV of io/covariance.h), the history
// entry's sigmas, the same over REST, and the CLI's `export trajectory --with-covariance`.
// The archive is written directly (storage fixtures), so no alignment runs: seconds.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include "io/covariance.h"
#include "server/service.h"
#include "service_harness.h"
#include "tests/storage/archive_fixtures.h"

// Last: cpp-httplib (with OpenSSL) must come after Eigen's product kernels.
#include <httplib.h>

namespace vlma::server {
namespace {

using namespace testing_harness;  // NOLINT: the server harness of the tests
namespace st = ::vlma::storage_test;

Eigen::Matrix<double, 6, 6> CovarianceAt(size_t i) {
  Eigen::Matrix<double, 6, 6> c = Eigen::Matrix<double, 6, 6>::Zero();
  const double s = 0.01 * static_cast<double>(1 + i % 7);  // metres
  c.topLeftCorner<3, 3>().diagonal() << s * s, 4 * s * s, 9 * s * s;
  c(0, 1) = c(1, 0) = 0.5 * s * s;
  c.bottomRightCorner<3, 3>().diagonal().setConstant(std::pow(0.002 * static_cast<double>(1 + i % 3), 2));  // rad
  return c;
}

struct Fixture {
  fs::path dir;
  std::int64_t root = 0, target = 0;
  NewSession target_session;
  std::vector<Eigen::Matrix<double, 6, 6>> covariance;
};

/// An archive with a root and a target whose stored alignment has a covariance per pose.
Fixture MakeArchive(const std::string& name) {
  Fixture f;
  f.dir = FreshDir(name);
  auto archive = Archive::Open(f.dir / "archive.db");
  EXPECT_TRUE(archive.ok()) << archive.status().ToString();
  if (!archive.ok()) return f;
  const st::TwoSessions t = st::InsertTwoSessions(**archive);
  f.root = t.root;
  f.target = t.target;
  f.target_session = t.target_session;
  AlignmentRecord a = st::MakeAlignment(t.target_session, t.root, 1.0, 3);
  a.job_id = 0;
  for (size_t i = 0; i < a.T_asset_session_samples.size(); ++i) f.covariance.push_back(CovarianceAt(i));
  a.covariance = f.covariance;
  const Status s = (*archive)->StoreAlignment(t.target, a);
  EXPECT_TRUE(s.ok()) << s.ToString();
  return f;
}

TEST(UncertaintyApi, AlignmentExportAndHistoryCarryTheCovariance) {
  const Fixture f = MakeArchive("uncertainty_api");
  ASSERT_FALSE(f.covariance.empty());
  auto server = Server::Start(f.dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();

  // GetAlignment: one uncertainty per sample, sigmas and the 21 entries.
  v1::GetAlignmentRequest ga;
  ga.set_session_id(f.target);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ga, &a).ok());
  ASSERT_EQ(a.uncertainty_size(), a.samples_size());
  ASSERT_EQ(static_cast<size_t>(a.uncertainty_size()), f.covariance.size());
  for (int i = 0; i < a.uncertainty_size(); ++i) {
    const v1::PoseUncertainty& u = a.uncertainty(i);
    const Eigen::Matrix<double, 6, 6>& c = f.covariance[static_cast<size_t>(i)];
    EXPECT_NEAR(u.sigma_x_m(), std::sqrt(c(0, 0)), 1e-6) << i;
    EXPECT_NEAR(u.sigma_z_m(), std::sqrt(c(2, 2)), 1e-6) << i;
    EXPECT_NEAR(u.sigma_rx_deg(), std::sqrt(c(3, 3)) * 180.0 / M_PI, 1e-5) << i;
    EXPECT_NEAR(u.sigma_position_m(), PositionSigmaM(c), 1e-6) << i;
    ASSERT_EQ(u.covariance_size(), 21) << i;
    EXPECT_NEAR(u.covariance(1), c(0, 1), 1e-9) << i;  // c01
  }
  EXPECT_GT(a.quality().median_sigma_m(), 0.0);
  EXPECT_NEAR(a.quality().max_sigma_m(), PositionSigmaM(CovarianceAt(6)), 1e-6);

  // The root defines the frame: exact.
  ga.set_session_id(f.root);
  v1::Alignment root;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ga, &root).ok());
  ASSERT_EQ(root.uncertainty_size(), root.samples_size());
  EXPECT_EQ(root.uncertainty(0).sigma_position_m(), 0.0);

  // ExportTrajectory with_covariance: the CSV parses and matches the trajectory's stamps.
  v1::ExportTrajectoryRequest er;
  er.set_session_id(f.target);
  er.set_with_covariance(true);
  v1::ExportTrajectoryResponse exported;
  ASSERT_TRUE(stub.ExportTrajectory(Ctx().get(), er, &exported).ok());
  ASSERT_EQ(exported.uncertainty_size(), exported.samples_size());
  auto csv = ParseCovarianceCsv(exported.covariance_csv(), "export");
  ASSERT_TRUE(csv.ok()) << csv.status().ToString();
  ASSERT_EQ(csv->stamps.size(), f.target_session.trajectory.size());
  for (size_t i = 0; i < csv->stamps.size(); ++i) {
    EXPECT_EQ(csv->stamps[i], f.target_session.trajectory.stamps[i]) << i;
    // Stored at float precision (~6e-8 relative).
    EXPECT_LE((csv->covariance[i] - f.covariance[i]).cwiseAbs().maxCoeff(), 1e-6 * f.covariance[i].cwiseAbs().maxCoeff())
        << i;
  }
  // Without the flag: no covariance (the reply stays small).
  er.set_with_covariance(false);
  ASSERT_TRUE(stub.ExportTrajectory(Ctx().get(), er, &exported).ok());
  EXPECT_EQ(exported.uncertainty_size(), 0);
  EXPECT_TRUE(exported.covariance_csv().empty());
  // Another frame than the covariance's: refused, naming the reason.
  er.set_with_covariance(true);
  er.set_frame("session");
  const grpc::Status wrong = stub.ExportTrajectory(Ctx().get(), er, &exported);
  EXPECT_EQ(wrong.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(wrong.error_message().find("asset"), std::string::npos) << wrong.error_message();

  // History: the target's sigmas.
  v1::GetAssetHistoryRequest h;
  h.set_asset("bridge");
  v1::AssetHistory history;
  ASSERT_TRUE(stub.GetAssetHistory(Ctx().get(), h, &history).ok());
  bool found = false;
  for (const v1::HistoryEntry& e : history.entries()) {
    if (e.session_id() != f.target) continue;
    found = true;
    EXPECT_NEAR(e.max_sigma_m(), PositionSigmaM(CovarianceAt(6)), 1e-6);
    EXPECT_GT(e.median_sigma_m(), 0.0);
    EXPECT_GT(e.median_sigma_deg(), 0.0);
  }
  EXPECT_TRUE(found);

  // REST: the same fields as JSON.
  httplib::Client http("127.0.0.1", server->http_port());
  http.set_read_timeout(30, 0);
  auto alignment = http.Get("/v1/sessions/" + std::to_string(f.target) + "/alignment");
  ASSERT_TRUE(alignment);
  EXPECT_EQ(alignment->status, 200) << alignment->body;
  EXPECT_NE(alignment->body.find("\"sigmaPositionM\""), std::string::npos);
  auto trajectory = http.Get("/v1/sessions/" + std::to_string(f.target) + "/trajectory?with_covariance=true");
  ASSERT_TRUE(trajectory);
  EXPECT_EQ(trajectory->status, 200) << trajectory->body;
  EXPECT_NE(trajectory->body.find("\"covarianceCsv\""), std::string::npos);
  auto rest_history = http.Get("/v1/assets/bridge/history");
  ASSERT_TRUE(rest_history);
  EXPECT_NE(rest_history->body.find("\"medianSigmaM\""), std::string::npos) << rest_history->body;

  // The CLI writes the CSV beside the trajectory and shows sigma in the history table.
  const char* bin = std::getenv("VLMA_BIN_DIR");
  if (!bin || !fs::exists(fs::path(bin) / "vlma")) GTEST_SKIP() << "vlma binary not found ($VLMA_BIN_DIR)";
  const std::string server_arg = " --server 127.0.0.1:" + std::to_string(server->transport().grpc_port());
  const fs::path out = f.dir / "exported.tum";
  const std::string cmd = std::string(bin) + "/vlma export trajectory " + std::to_string(f.target) + " --out " +
                          out.string() + " --with-covariance" + server_arg + " > " + (f.dir / "cli.log").string() + " 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  auto written = ReadCovarianceCsv(f.dir / "exported_covariance.csv");
  ASSERT_TRUE(written.ok()) << written.status().ToString();
  EXPECT_EQ(written->stamps.size(), f.target_session.trajectory.size());
  const std::string hist = std::string(bin) + "/vlma history --asset bridge" + server_arg + " > " +
                           (f.dir / "history.txt").string() + " 2>&1";
  ASSERT_EQ(std::system(hist.c_str()), 0) << hist;
  std::ifstream in(f.dir / "history.txt");
  std::stringstream text;
  text << in.rdbuf();
  EXPECT_NE(text.str().find("SIGMA m"), std::string::npos) << text.str();
}

}  // namespace
}  // namespace vlma::server
