// A real full disk under the server: its data directory (archive.db, uploads/, staging/) on
// a small tmpfs that another file fills -- while an upload is received, before its commit
// (staging) and with room for the unpacked session but not for the archive. Needs root (or
// CAP_SYS_ADMIN) for mount(2); skips with a message otherwise. The bad-input table's
// commit-disk-full row (SQLite max_page_count) runs everywhere.

#include <fcntl.h>
#include <sys/mount.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <string>

#include "server/files.h"
#include "tests/server/service_harness.h"
#include "tests/server/small_sessions.h"

namespace vlma::server {
namespace {

using namespace testing_harness;  // NOLINT(build/namespaces)

constexpr size_t kChunk = 256 << 10;

class RealDiskFull : public ::testing::Test {
 protected:
  void SetUp() override {
    mnt_ = FreshDir("tmpfs");
    if (::mount("vlma-disk-full-test", mnt_.c_str(), "tmpfs", MS_NOSUID | MS_NODEV, "size=48m,mode=0700") != 0) {
      GTEST_SKIP() << "cannot mount a tmpfs on " << mnt_ << " (" << std::strerror(errno)
                   << "): needs root or CAP_SYS_ADMIN; the full disk is then only simulated (bad-input table, "
                      "commit-disk-full)";
    }
    mounted_ = true;
    data_ = mnt_ / "data";
  }
  void TearDown() override {
    server_.reset();
    if (mounted_) ::umount2(mnt_.c_str(), MNT_DETACH);
  }

  /// Writes a filler file until the file system has at most `leave` bytes free (ENOSPC
  /// for leave = 0). Returns the filler's size.
  std::uint64_t Fill(std::uint64_t leave = 0) {
    const int fd = ::open((mnt_ / "filler").c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0600);
    EXPECT_GE(fd, 0) << std::strerror(errno);
    const std::string block(1 << 20, 'x');
    for (size_t step = block.size(); step >= 4096; step /= 4) {
      for (;;) {
        const auto free = FreeBytes(mnt_);
        if (!free.ok() || *free <= leave || *free - leave < step) break;
        if (::write(fd, block.data(), step) < 0) break;  // ENOSPC
      }
    }
    if (leave == 0) {  // the last pages: small writes until ENOSPC
      while (::write(fd, block.data(), 512) > 0) {
      }
      EXPECT_EQ(errno, ENOSPC);
    }
    ::close(fd);
    return fs::file_size(mnt_ / "filler");
  }
  void Free() { fs::remove(mnt_ / "filler"); }

  v1::Upload Get(std::int64_t id) {
    v1::GetUploadRequest r;
    r.set_upload_id(id);
    v1::Upload u;
    EXPECT_TRUE(server_->stub().GetUpload(Ctx().get(), r, &u).ok());
    return u;
  }
  grpc::Status Commit(std::int64_t id, v1::Session* session) {
    v1::CommitUploadRequest r;
    r.set_upload_id(id);
    return server_->stub().CommitUpload(Ctx().get(), r, session);
  }
  /// RESOURCE_EXHAUSTED, "disk full", no server path.
  void ExpectDiskFull(const grpc::Status& s, const std::string& when) {
    EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << when << ": " << s.error_message();
    EXPECT_NE(s.error_message().find("disk full"), std::string::npos) << when << ": " << s.error_message();
    EXPECT_EQ(s.error_message().find(mnt_.string()), std::string::npos) << when << " names a server path: "
                                                                         << s.error_message();
  }
  /// The upload kept every byte it had and takes chunks / a commit again.
  void ExpectResumable(std::int64_t id, std::int64_t received, const std::string& when) {
    const v1::Upload u = Get(id);
    EXPECT_EQ(u.state(), v1::UPLOAD_STATE_RECEIVING) << when << ": " << u.ShortDebugString();
    EXPECT_EQ(u.received_bytes(), received) << when;
    EXPECT_EQ(StagingEntries(data_), 0u) << when << ": staging left behind";
  }
  std::vector<std::string> SessionNames() {
    v1::ListSessionsRequest r;
    r.set_asset("bridge");
    v1::ListSessionsResponse out;
    EXPECT_TRUE(server_->stub().ListSessions(Ctx().get(), r, &out).ok());
    std::vector<std::string> names;
    for (const auto& s : out.sessions()) names.push_back(s.name());
    return names;
  }

  fs::path mnt_, data_;
  bool mounted_ = false;
  std::unique_ptr<Server> server_;
};

TEST_F(RealDiskFull, UploadsStayResumableAndNothingIsLost) {
  ServerOptions o = NoAuth();
  o.min_free_bytes = 0;  // BeginUpload's reservation is another test's; here the disk fills later
  server_ = Server::Start(data_, o);
  ASSERT_TRUE(server_);
  ASSERT_TRUE(CreateAsset(server_->stub(), "bridge").ok());
  const fs::path sessions = SmallSessions();
  ASSERT_FALSE(sessions.empty());
  const std::string tar0 = TarOf(sessions / "session_0");
  const std::string tar1 = TarOf(sessions / "session_1");
  const Uploaded first = UploadChunked(server_->stub(), "bridge", "visit-0", tar0, {}, kChunk);  // stored before the disk fills
  ASSERT_TRUE(first.status.ok()) << first.status.error_message();

  grpc::Status s;
  const std::int64_t id = Begin(server_->stub(), "bridge", "visit-1", tar1, &s).upload_id();
  ASSERT_TRUE(s.ok()) << s.error_message();
  const size_t half = tar1.size() / 2;
  ASSERT_TRUE(SendRange(server_->stub(), id, tar1, 0, half, kChunk).ok());

  // 1. The disk fills while the upload is received.
  Fill();
  ExpectDiskFull(SendRange(server_->stub(), id, tar1, half, tar1.size(), kChunk), "a chunk on a full disk");
  ExpectResumable(id, static_cast<std::int64_t>(half), "after the refused chunk");
  Free();
  ASSERT_TRUE(SendRange(server_->stub(), id, tar1, half, tar1.size(), kChunk).ok()) << "the rest, once there is space";

  // 2. The disk is full at the commit: not even room to mark the upload COMMITTING.
  Fill();
  v1::Session session;
  ExpectDiskFull(Commit(id, &session), "a commit on a full disk");
  ExpectResumable(id, static_cast<std::int64_t>(tar1.size()), "after the commit on a full disk");

  // 3. Room for half the unpacked session: the disk fills while the tar is unpacked.
  Free();
  Fill(tar1.size() / 2);
  ExpectDiskFull(Commit(id, &session), "a commit that fills the disk while unpacking");
  ExpectResumable(id, static_cast<std::int64_t>(tar1.size()), "after the commit that filled the disk unpacking");

  // 4. Room to unpack the session but not to archive it: SQLite's transaction fails. After a
  //    restart (the server closes the archive, SQLite removes its WAL: the insert must grow
  //    it) the upload is still there.
  Free();
  server_.reset();
  server_ = Server::Start(data_, o);
  ASSERT_TRUE(server_);
  ExpectResumable(id, static_cast<std::int64_t>(tar1.size()), "after a restart");
  // The unpacked files in 4 KiB pages and the .pb fit; the session's archive rows (3.7 MB
  // for session 0 of these 12.7 MB tars) do not.
  const std::uint64_t room = tar1.size() + (512 << 10);
  Fill(room);
  const grpc::Status archived = Commit(id, &session);
  if (!archived.ok()) {
    ExpectDiskFull(archived, "a commit with room for staging only");
    EXPECT_NE(archived.error_message().find("archiving"), std::string::npos) << archived.error_message();
    ExpectResumable(id, static_cast<std::int64_t>(tar1.size()), "after the commit with room for staging only");
  } else {
    ADD_FAILURE() << "the commit fitted into " << room << " free bytes: the session's archive rows are smaller "
                                                                  "than expected";
  }

  // 5. Space again: the same upload commits, with nothing resent; session 0 is intact.
  Free();
  const grpc::Status committed = Commit(id, &session);
  ASSERT_TRUE(committed.ok()) << committed.error_message();
  EXPECT_EQ(session.name(), "visit-1");
  EXPECT_EQ(SessionNames(), (std::vector<std::string>{"visit-0", "visit-1"}));
  v1::GetSessionRequest g;
  g.set_session_id(first.session.session_id());
  v1::Session again;
  ASSERT_TRUE(server_->stub().GetSession(Ctx().get(), g, &again).ok());
  EXPECT_EQ(again.pose_count(), first.session.pose_count());
  EXPECT_EQ(again.scan_count(), first.session.scan_count());
}

}  // namespace
}  // namespace vlma::server
