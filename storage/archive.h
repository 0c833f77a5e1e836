#pragma once
/// The session archive: one SQLite file holding, per asset, every mapping session (its
/// trajectory, calibration, keyframes with features / BoW / ScanContext / thumbnails, and
/// compact scans), each session's alignment into the asset frame, plus the server's job and
/// upload bookkeeping.
///
/// Frames: a session's trajectory is T_world_lidar in its own world frame. The asset frame
/// is the world frame of the asset's root session (AssetRecord::frame_session_id); an
/// alignment maps a session into it (T_asset_session(t), T_asset_lidar = T_asset_session *
/// T_world_lidar).
///
/// Ids are SQLite rowids (int64 > 0) and are never reused while the row exists. Times named
/// *_at are Unix nanoseconds (system clock) set by the archive; stamps are sensor TimeNs.
///
/// Errors: unknown ids -> NOT_FOUND naming the id; invalid values (bad names, NaN poses,
/// non-increasing stamps, mismatched feature sizes, corrupt scan blobs) -> INVALID_ARGUMENT
/// naming the field, detected before anything is written; name clashes -> ALREADY_EXISTS;
/// state conflicts -> FAILED_PRECONDITION; a damaged stored blob -> DATA_LOSS; SQLite
/// lock timeouts -> UNAVAILABLE.
/// Atomicity: every method is one SQLite transaction. A failed call leaves the archive
/// exactly as it was (multi-row writes such as InsertSession and StoreAlignment are all or
/// nothing).
///
/// Thread safety: an Archive owns one SQLite connection guarded by a mutex; every method
/// may be called from any thread concurrently (calls are serialised, so a long InsertSession
/// delays readers of the same Archive). Several Archive objects or processes may open the
/// same file: WAL mode lets readers run beside one writer, and writers wait up to
/// ArchiveOptions::busy_timeout_ms for each other.

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "align/features.h"
#include "align/pipeline.h"
#include "align/scancontext.h"
#include "align/spline.h"
#include "align/vocabulary.h"
#include "core/status.h"
#include "core/types.h"
#include "io/calibration.h"
#include "io/pointcloud.h"
#include "io/session.h"
#include "io/trajectory.h"
#include "storage/change_records.h"

namespace vlma {

struct ArchiveOptions {
  bool create_if_missing = true;   ///< false: NOT_FOUND when the file does not exist
  /// PRAGMA synchronous: true = FULL (the WAL is fsync'ed at every commit: a method that
  /// returned OK survives a power cut), false = NORMAL (WAL: a power cut may lose the last
  /// commits, never corrupts; faster).
  bool synchronous_full = true;
  int busy_timeout_ms = 5000;      ///< wait for another connection's lock, ms; >= 0

  /// TESTING ONLY. 0 = migrate to the latest schema; k > 0 = apply migrations up to
  /// version k only (to build old-layout files for migration tests). An archive opened
  /// below the latest version supports only the tables that version has.
  int testing_schema_version = 0;
  /// TESTING ONLY. >= 0: inside each InsertSession / StoreAlignment, the row write after
  /// this many rows fails with INTERNAL (fault injection for the atomicity tests). -1 = off.
  std::int64_t testing_fail_after_rows = -1;
  /// TESTING ONLY. > 0: PRAGMA max_page_count, so writes that would grow the file beyond it
  /// fail with SQLITE_FULL exactly as on a full disk. 0 = off.
  std::int64_t testing_max_page_count = 0;

  /// INVALID_ARGUMENT naming the offending field.
  Status Validate() const;
};

// ---------------------------------------------------------------- enums

enum class AlignmentState {
  kPending,    ///< not aligned yet
  kRoot,       ///< defines the asset frame (T_asset_session = identity)
  kAligned,    ///< aligned into the asset frame
  kNoOverlap,  ///< the pipeline found no overlap with the asset's sessions
  kFailed,     ///< the alignment job failed (message says why)
};
enum class JobState { kQueued, kRunning, kSucceeded, kFailed, kCancelled, kInterrupted };
enum class UploadState { kOpen, kCommitted, kAborted };
/// What an API token may do: reader (read), uploader (read, upload, align), admin
/// (everything). Ordered: a higher role includes the lower ones.
enum class TokenRole { kReader, kUploader, kAdmin };

/// Lower-case names ("pending", "root", "aligned", "no_overlap", "failed"; "queued",
/// "running", "succeeded", "failed", "cancelled", "interrupted"; "open", "committed",
/// "aborted") and their inverses (INVALID_ARGUMENT for an unknown name).
const char* AlignmentStateName(AlignmentState state);
const char* JobStateName(JobState state);
const char* UploadStateName(UploadState state);
const char* TokenRoleName(TokenRole role);  ///< "reader", "uploader", "admin"
Result<TokenRole> ParseTokenRole(std::string_view name);
Result<AlignmentState> ParseAlignmentState(std::string_view name);
Result<JobState> ParseJobState(std::string_view name);
Result<UploadState> ParseUploadState(std::string_view name);

/// Asset, session and upload-token names: 1-128 characters of [A-Za-z0-9._-].
/// INVALID_ARGUMENT naming `field` otherwise.
Status ValidateArchiveName(std::string_view name, std::string_view field);

// ---------------------------------------------------------------- assets, sessions

struct AssetRecord {
  std::int64_t id = 0;
  std::string name;
  std::string display_name;                   ///< free text, <= 256 bytes; may be empty
  std::string description;                    ///< free text, <= 16 KiB; may be empty
  TimeNs created_at = 0;
  std::int64_t frame_session_id = 0;          ///< root session; 0 until one defines the frame
  bool has_vocabulary = false;
  std::uint64_t vocabulary_fingerprint = 0;   ///< Vocabulary::fingerprint(); 0 without one
  size_t num_sessions = 0;
};

/// One keyframe of a session. On insert `index` is ignored (the archive numbers keyframes
/// by their position in NewSession::keyframes, from 0).
struct KeyframeRecord {
  std::int64_t index = 0;
  TimeNs stamp = 0;
  Pose T_world_lidar = Pose::Identity();
  /// true: a place-recognition keyframe (every 2 m / 45 deg); false: a 5 Hz query frame.
  bool reference = false;
  Features features;                  ///< ORB keypoints + descriptors; may be empty
  BowVector bow;                      ///< BoW of `features` under the asset's vocabulary; may be empty
  std::optional<ScanContext> scancontext;  ///< only some keyframes have one; keys rebuilt on load
  ScanContextRingKey scancontext_ring_key = ScanContextRingKey::kMean;  ///< how to rebuild the ring key
  std::vector<std::uint8_t> thumbnail_jpeg;  ///< caller's JPEG bytes (not checked); empty = none
  /// Set by StoreAlignment (or at insert for a root session: = T_world_lidar); ignored on
  /// insert otherwise.
  std::optional<Pose> T_asset_lidar;
};

/// One scan to insert: `data` is EncodeScan output (storage/scan_codec.h).
struct NewScan {
  TimeNs stamp = 0;
  std::vector<std::uint8_t> data;
};

/// Everything InsertSession writes, in one transaction.
struct NewSession {
  std::string name;            ///< unique within the asset; ValidateArchiveName rules
  SessionMetadata metadata;    ///< capture_date should be ISO 8601 (sessions sort by it as text)
  std::optional<Calibration> calibration;  ///< absent for lidar-only sessions
  Trajectory trajectory;       ///< T_world_lidar; non-empty, strictly increasing stamps
  std::vector<KeyframeRecord> keyframes;   ///< stamps non-decreasing
  std::vector<NewScan> scans;  ///< stamps strictly increasing; index = position
  /// The asset's vocabulary (Vocabulary::Serialize bytes), set with the session; the asset
  /// must not have one yet (FAILED_PRECONDITION).
  std::optional<std::vector<std::uint8_t>> vocabulary;
  /// The session becomes the asset's root (state kRoot, keyframe T_asset_lidar =
  /// T_world_lidar); FAILED_PRECONDITION if the asset already has a frame session.
  bool defines_asset_frame = false;
};

struct SessionRecord {
  std::int64_t id = 0;
  std::int64_t asset_id = 0;
  std::string name;
  SessionMetadata metadata;
  TimeNs created_at = 0;
  bool has_calibration = false;
  TimeNs begin_time = 0, end_time = 0;  ///< trajectory span
  size_t num_poses = 0, num_keyframes = 0, num_reference_keyframes = 0, num_scans = 0;
  std::int64_t bytes = 0;  ///< blob bytes written by InsertSession (trajectory, calibration,
                           ///< keyframes, scans)
  AlignmentState alignment_state = AlignmentState::kPending;
  std::string alignment_message;
};

/// What LoadKeyframes reads (the large columns are opt-in).
struct KeyframeSelect {
  bool reference_only = false;   ///< only keyframes with reference == true
  bool with_features = false;    ///< ORB keypoints + descriptors (56 B each, ~28 KB for 500)
  bool with_bow = true;
  bool with_scancontext = true;
  bool with_thumbnails = false;
};

// ---------------------------------------------------------------- alignment

struct AlignmentQuality {
  int num_relative_poses = 0;    ///< consistent relative poses the spline was fitted to
  double spline_rmse_m = 0.0;    ///< translation RMS residual of the fit, metres
  int spline_iterations = 0;
  double total_ms = 0.0;         ///< pipeline wall time, ms
  std::map<std::string, double> figures;  ///< free-form key/value figures (finite)
};

/// Relative trajectory to one reference session: T_reference_session samples (maps this
/// session's world into the reference session's world) at target times.
struct RelativeTrajectory {
  std::int64_t reference_session_id = 0;  ///< may name a session deleted since
  Trajectory T_reference_session;
};

/// One match row; every MatchCandidate field round-trips (its reference / reference_id are
/// the pipeline call's own; reference_session_id is the archive session it was matched to).
struct StoredMatch {
  std::int64_t reference_session_id = 0;
  MatchCandidate candidate;  ///< every double finite, poses valid
};

struct KeyframeAssetPose {
  std::int64_t keyframe_index = 0;  ///< KeyframeRecord::index of this session
  Pose T_asset_lidar = Pose::Identity();
};

/// A session's alignment. StoreAlignment replaces any earlier one as a whole.
struct AlignmentRecord {
  AlignmentState state = AlignmentState::kAligned;  ///< not kPending
  std::string message;
  std::string method;   ///< e.g. "vlma" (MethodName)
  /// T_asset_session(t) spline; empty control poses allowed unless state == kAligned.
  SE3SplineParameters T_asset_session;
  Trajectory T_asset_session_samples;  ///< the spline at the session's trajectory stamps; may be empty
  /// One per T_asset_session_samples entry: how well the alignment constrains that pose
  /// (align/support.h); empty = unknown (alignments stored before schema version 6).
  std::vector<PoseSupport> support;
  /// One per T_asset_session_samples entry: the 6x6 covariance of the placed pose
  /// T_asset_lidar (= sample * the session's T_world_lidar) over [position (m, asset axes);
  /// rotation (rad, asset axes, left perturbation)], the references' placement taken as
  /// exact (AlignmentResult::covariance); empty = unknown (before schema version 8, rigid
  /// baselines). Stored at float precision.
  std::vector<Eigen::Matrix<double, 6, 6>> covariance;
  std::vector<RelativeTrajectory> relative;
  std::vector<StoredMatch> matches;
  AlignmentQuality quality;
  /// Only for kAligned / kRoot; replaces the keyframes' T_asset_lidar (others become unset).
  std::vector<KeyframeAssetPose> keyframe_poses;
  std::int64_t job_id = 0;  ///< the job that computed it; 0 = none (e.g. the root's own)
  TimeNs created_at = 0;  ///< set by StoreAlignment; ignored on input
};

/// A keyframe's stored thumbnail (LoadThumbnailNear).
struct KeyframeThumbnail {
  std::int64_t keyframe_index = 0;  ///< KeyframeRecord::index
  TimeNs stamp = 0;                 ///< the keyframe's stamp, session clock
  std::vector<std::uint8_t> jpeg;   ///< as stored at ingest
};

/// What identifies a session's placement (ListPlacementStamps): a new alignment has a new
/// created_at.
struct PlacementStamp {
  std::int64_t session_id = 0;
  AlignmentState state = AlignmentState::kPending;
  TimeNs alignment_created_at = 0;   ///< of the stored alignment; 0 without one
  std::int64_t alignment_job_id = 0; ///< of the stored alignment; 0 without one
};

struct NearbyKeyframe {
  std::int64_t session_id = 0;
  std::int64_t keyframe_index = 0;
  TimeNs stamp = 0;
  Pose T_asset_lidar = Pose::Identity();
  double distance_m = 0.0;  ///< |t(T_asset_lidar) - p_asset|
};

// ---------------------------------------------------------------- jobs, uploads

struct JobRecord {
  std::int64_t id = 0;
  std::string kind;          ///< e.g. "align"
  std::int64_t session_id = 0;
  std::string params;        ///< opaque to the archive (e.g. JSON)
  JobState state = JobState::kQueued;
  std::string stage;         ///< pipeline stage last reported
  double percent = 0.0;      ///< [0, 100]
  std::string message;
  TimeNs created_at = 0, started_at = 0, finished_at = 0;  ///< 0 = not yet
};

/// Unset fields match every job.
struct JobFilter {
  std::optional<JobState> state = std::nullopt;
  std::optional<std::int64_t> session_id = std::nullopt;
};

/// A resumable upload's record (the bytes themselves live in the server's file).
struct UploadRecord {
  std::string id;             ///< caller-chosen token; ValidateArchiveName rules
  std::string asset_name;     ///< ValidateArchiveName rules; the asset need not exist yet
  std::uint64_t total_bytes = 0;      ///< declared size, <= 2^63 - 1
  std::string sha256_hex;     ///< declared SHA-256, 64 hex digits (stored lower case)
  std::uint64_t received_bytes = 0;   ///< <= total_bytes
  TimeNs created_at = 0;
  UploadState state = UploadState::kOpen;
};

// ---------------------------------------------------------------- tokens, audit

/// An API token. The secret itself is never stored: only its SHA-256 (`hash`).
struct TokenRecord {
  std::int64_t id = 0;
  std::string name;             ///< ValidateArchiveName rules; unique among unrevoked tokens
  TokenRole role = TokenRole::kReader;
  std::vector<std::string> assets;  ///< asset names it may see, sorted; empty = every asset
  TimeNs created_at = 0;
  TimeNs expires_at = 0;        ///< 0 = never
  TimeNs last_used_at = 0;      ///< 0 = never used (updated at most once a minute)
  TimeNs revoked_at = 0;        ///< 0 = active
};

struct NewToken {
  std::string name;
  TokenRole role = TokenRole::kReader;
  std::vector<std::string> assets;  ///< ValidateArchiveName rules each; empty = every asset
  TimeNs expires_at = 0;            ///< 0 = never
  std::vector<std::uint8_t> hash;   ///< SHA-256 of the secret, 32 bytes
};

/// One audited call.
struct AuditRecord {
  std::int64_t id = 0;      ///< set by the archive (increasing)
  TimeNs time = 0;          ///< set by the archive when 0
  std::string token;        ///< token name; "" when the call carried none or a bad one
  std::string method;       ///< e.g. "/vlma.v1.AlignmentService/DeleteSession"
  std::string target;       ///< e.g. "session 5", "asset 'bridge'"
  std::string asset;        ///< asset name the target belongs to; "" when none / unknown
  int code = 0;             ///< gRPC status code of the reply
  std::string message;      ///< the reply's error message (truncated to 1 KiB)
  std::string peer;         ///< client address
};

struct AuditFilter {
  std::int64_t before_id = 0;  ///< only events with a smaller id; 0 = from the newest
  size_t limit = 100;          ///< at most this many, newest first
  std::string asset;           ///< "" = every asset
};

// ---------------------------------------------------------------- checks

enum class CheckDepth {
  /// PRAGMA quick_check, foreign_key_check and the archive's own references (frame
  /// sessions, alignment states); proportional to the file size, no blob decoding.
  kQuick,
  /// PRAGMA integrity_check, foreign_key_check, the references, and every stored blob
  /// decoded (the scan codec's and the vocabulary's CRC-32s, every pose, trajectory,
  /// calibration, feature and spline blob).
  kFull,
};

struct CheckReport {
  CheckDepth depth = CheckDepth::kQuick;
  std::vector<std::string> problems;  ///< empty when the archive is sound (at most 100 listed)
  size_t problem_count = 0;           ///< all problems found, listed or not
  size_t sessions = 0, scans = 0, keyframes = 0, alignments = 0;  ///< rows checked
  size_t blobs_checked = 0;           ///< kFull: blobs decoded
  double seconds = 0;
  bool ok() const { return problem_count == 0; }
};

// ---------------------------------------------------------------- the archive

class Archive {
 public:
  /// Creates (unless !create_if_missing) or opens the archive file and migrates it to the
  /// current schema (forward migrations in one transaction). Sets WAL, foreign_keys = ON,
  /// synchronous, busy_timeout. FAILED_PRECONDITION naming both versions when the file's
  /// schema is newer than this build, or when it is not a vlma archive; NOT_FOUND when the
  /// file (with !create_if_missing) or its directory does not exist; DATA_LOSS when it is
  /// not a SQLite file.
  static Result<std::unique_ptr<Archive>> Open(const std::filesystem::path& db_file,
                                               const ArchiveOptions& options = {});
  ~Archive();
  Archive(const Archive&) = delete;
  Archive& operator=(const Archive&) = delete;

  /// Schema version of the open file (PRAGMA user_version) / the newest this build knows.
  int SchemaVersion() const;
  static int LatestSchemaVersion();
  const std::filesystem::path& path() const;

  // ---- assets
  /// ALREADY_EXISTS if the name is taken; INVALID_ARGUMENT for a bad name or texts over
  /// their limits (display_name 256 bytes, description 16 KiB). One row, one statement.
  Result<std::int64_t> CreateAsset(const std::string& name, const std::string& display_name = {},
                                   const std::string& description = {});
  Result<AssetRecord> GetAsset(std::int64_t asset_id);
  Result<AssetRecord> FindAsset(const std::string& name);  ///< NOT_FOUND naming the name
  Result<std::vector<AssetRecord>> ListAssets();           ///< by name
  /// `bytes` = Vocabulary::Serialize output (INVALID_ARGUMENT if it does not deserialize).
  /// FAILED_PRECONDITION if the asset already has a vocabulary (it is set once).
  Status SetAssetVocabulary(std::int64_t asset_id, std::span<const std::uint8_t> bytes);
  /// NOT_FOUND if the asset has none.
  Result<Vocabulary> GetAssetVocabulary(std::int64_t asset_id);

  // ---- sessions
  /// One transaction: session row, metadata, every keyframe and scan (and the vocabulary /
  /// asset frame if asked). Returns the session id.
  Result<std::int64_t> InsertSession(std::int64_t asset_id, const NewSession& session);
  Result<SessionRecord> GetSession(std::int64_t session_id);
  /// Time order: capture_date (text), then created_at, then id.
  Result<std::vector<SessionRecord>> ListSessions(std::int64_t asset_id);
  /// Deletes the session and everything of it (keyframes, scans, alignment, jobs).
  /// FAILED_PRECONDITION naming what is in the way (and nothing deleted):
  ///  * a job of it is queued or running;
  ///  * it is placed (root or aligned) and a job of its asset is queued or running (the job
  ///    may use it as a reference);
  ///  * it is the asset's frame session while other sessions are kAligned (their poses are
  ///    expressed in its frame), whatever `cascade_references`;
  ///  * other sessions' alignments hold relative trajectories or matches against it, or
  ///    other sessions' change reports use it as their reference, unless
  ///    `cascade_references`, which deletes those rows (and reports) with it (their
  ///    alignments stay). Its own change reports always go with it.
  /// Deleting the frame session otherwise resets frame_session_id to 0 (the vocabulary
  /// stays). Ids are never reused.
  Status DeleteSession(std::int64_t session_id, bool cascade_references = false);
  Result<Trajectory> LoadTrajectory(std::int64_t session_id);
  Result<Calibration> LoadCalibration(std::int64_t session_id);  ///< NOT_FOUND if it has none
  /// In index order.
  Result<std::vector<KeyframeRecord>> LoadKeyframes(std::int64_t session_id, const KeyframeSelect& select = {});
  /// The JPEG thumbnail of the session's keyframe nearest in time to `stamp` among those
  /// that have one (only reference keyframes do). NOT_FOUND when the session has none (e.g.
  /// a lidar-only session) or does not exist.
  Result<KeyframeThumbnail> LoadThumbnailNear(std::int64_t session_id, TimeNs stamp);
  /// Every session of the asset (by id) with its state and stored alignment's identity, in
  /// one query (cheap enough to ask on every request). NOT_FOUND for an unknown asset.
  Result<std::vector<PlacementStamp>> ListPlacementStamps(std::int64_t asset_id);
  /// Stamp of every scan; scan i = element i.
  Result<std::vector<TimeNs>> ScanStamps(std::int64_t session_id);
  /// NOT_FOUND naming the index when out of range; DATA_LOSS for a damaged blob.
  Result<PointCloud> LoadScan(std::int64_t session_id, std::int64_t index);
  Result<std::vector<PointCloud>> LoadScans(std::int64_t session_id, std::span<const std::int64_t> indices);
  /// The stored EncodeScan bytes (e.g. to send unchanged to a client).
  Result<std::vector<std::uint8_t>> LoadScanBlob(std::int64_t session_id, std::int64_t index);

  // ---- alignment
  /// One transaction: replaces the session's alignment, its keyframes' T_asset_lidar and
  /// its alignment state/message. kRoot is only accepted for the asset's frame session or
  /// when the asset has none (the session then becomes it); the frame session only accepts
  /// kRoot. NOT_FOUND for a keyframe index the session does not have. The change reports
  /// with the session as target or reference are deleted (they compared the old placement).
  Status StoreAlignment(std::int64_t session_id, const AlignmentRecord& alignment);
  Result<AlignmentRecord> LoadAlignment(std::int64_t session_id);  ///< NOT_FOUND if none
  // ---- change reports (storage/change_records.h; schema version 7; older archives opened at
  //      an older testing_schema_version answer FAILED_PRECONDITION)
  /// One transaction: replaces the (session, reference) report with this one, its changes
  /// and change map. INVALID_ARGUMENT for a reference that is the session itself or of
  /// another asset, non-finite figures, change ids out of order or core change_ids out of
  /// range, thumbnails not one per change; NOT_FOUND for unknown sessions. Returns its id.
  Result<std::int64_t> StoreChangeReport(std::int64_t session_id, const NewChangeReport& report);
  /// The reports whose target is `session_id` (0: every session of `asset_id`), by id.
  /// NOT_FOUND for an unknown asset or session.
  Result<std::vector<ChangeReportRecord>> ListChangeReports(std::int64_t asset_id, std::int64_t session_id = 0);
  /// The report of (session, reference); NOT_FOUND when there is none.
  Result<ChangeReportRecord> FindChangeReport(std::int64_t session_id, std::int64_t reference_session_id);
  /// Changes matching the filter, by id (INVALID_ARGUMENT for a bad region, negative
  /// minimums or limit; NOT_FOUND for an unknown asset).
  Result<std::vector<ChangeRecord>> ListChanges(const ChangeFilter& filter);
  /// One change with its thumbnails; NOT_FOUND naming the id.
  Result<ChangeRecord> GetChange(std::int64_t change_id);
  /// The change map of a report (changes::CorePoint, storage/change_blobs.h precision);
  /// NOT_FOUND for an unknown report, DATA_LOSS for a damaged blob.
  Result<std::vector<changes::CorePoint>> LoadChangeMap(std::int64_t report_id);

  /// Keyframes of the asset whose stored T_asset_lidar lies within radius_m (metres) of
  /// p_asset, nearest first. INVALID_ARGUMENT for a non-finite point or radius <= 0.
  Result<std::vector<NearbyKeyframe>> KeyframesNear(std::int64_t asset_id, const Eigen::Vector3d& p_asset,
                                                    double radius_m);

  // ---- jobs (state machine: queued -> running -> succeeded | failed | cancelled;
  //      queued -> cancelled; running -> interrupted (server restart);
  //      interrupted | failed | cancelled -> queued (RequeueJob))
  /// kind: ValidateArchiveName rules. NOT_FOUND if the session does not exist.
  Result<std::int64_t> CreateJob(const std::string& kind, std::int64_t session_id, const std::string& params);
  Result<JobRecord> GetJob(std::int64_t job_id);
  Result<std::vector<JobRecord>> ListJobs(const JobFilter& filter = {});  ///< by id
  /// queued -> running (sets started_at); FAILED_PRECONDITION from any other state, so of
  /// two workers racing for a job exactly one wins.
  Status StartJob(std::int64_t job_id);
  /// Running jobs only (FAILED_PRECONDITION otherwise); percent in [0, 100].
  Status UpdateJobProgress(std::int64_t job_id, const std::string& stage, double percent);
  /// `state` must be kSucceeded, kFailed or kCancelled; the job queued (cancel only) or
  /// running. Sets finished_at (and percent = 100 on success).
  Status FinishJob(std::int64_t job_id, JobState state, const std::string& message);
  /// interrupted | failed | cancelled -> queued; clears stage, percent, message and times
  /// except created_at.
  Status RequeueJob(std::int64_t job_id);
  /// Every running job becomes interrupted (message says so; finished_at set). Call once
  /// at server start, before workers run. Returns how many.
  Result<size_t> MarkRunningJobsInterrupted();

  // ---- uploads
  /// `upload.id`, asset_name, total_bytes and sha256_hex are used; the rest is reset
  /// (received 0, state open). ALREADY_EXISTS if the id is taken.
  Status CreateUpload(const UploadRecord& upload);
  Result<UploadRecord> GetUpload(const std::string& upload_id);
  Result<std::vector<UploadRecord>> ListUploads(std::optional<UploadState> state = {});  ///< by created_at
  /// Open uploads only; received_bytes <= total_bytes.
  Status UpdateUploadReceived(const std::string& upload_id, std::uint64_t received_bytes);
  /// open -> committed (requires received == total) or aborted; FAILED_PRECONDITION else.
  Status SetUploadState(const std::string& upload_id, UploadState state);

  // ---- size, integrity
  /// Bytes on disk: the database file plus its WAL.
  Result<std::uint64_t> SizeBytes();
  /// Current blob bytes of a session, counted now: its trajectory, calibration, keyframe
  /// and scan blobs (= SessionRecord::bytes until an alignment changes the keyframe
  /// poses) plus its stored alignment's blobs.
  Result<std::int64_t> SessionBytes(std::int64_t session_id);
  /// PRAGMA integrity_check and foreign_key_check; DATA_LOSS listing the first problems.
  Status CheckIntegrity();
  /// The checks of `depth` (see CheckDepth); problems are listed, not returned as an error
  /// (the status is an error only when the checks themselves cannot run).
  Result<CheckReport> Check(CheckDepth depth);

  // ---- tokens (hash lookups; the server derives roles and scopes from them), audit log
  /// ALREADY_EXISTS when an unrevoked token has the name; INVALID_ARGUMENT for bad names,
  /// asset names or a hash that is not 32 bytes.
  Result<std::int64_t> CreateToken(const NewToken& token);
  /// The token with this hash (revoked and expired ones too: the caller decides). NOT_FOUND.
  Result<TokenRecord> FindTokenByHash(std::span<const std::uint8_t> hash);
  Result<std::vector<TokenRecord>> ListTokens();  ///< by id, revoked ones too
  /// Revokes the unrevoked token named `name`. NOT_FOUND when there is none.
  Result<TokenRecord> RevokeToken(const std::string& name);
  /// Sets last_used_at (one row, one statement).
  Status TouchToken(std::int64_t token_id, TimeNs when);
  /// Appends one event (id and, when 0, time set here). One row, one statement.
  Result<std::int64_t> AppendAudit(const AuditRecord& event);
  Result<std::vector<AuditRecord>> ListAudit(const AuditFilter& filter = {});

  struct Impl;  ///< opaque; defined in storage/archive_impl.h (internal to vlma_storage)

  /// A consistent copy of the archive `db_file` at `out_file` (SQLite's online backup, one
  /// read transaction: safe while servers write; the copy is a single file in rollback
  /// journal mode, fsync'ed, then integrity-checked, then renamed into place).
  /// ALREADY_EXISTS if out_file exists; FAILED_PRECONDITION for a file that is not a vlma
  /// archive or is newer than this build.
  static Status Backup(const std::filesystem::path& db_file, const std::filesystem::path& out_file);
  /// Makes `db_file` (which must not exist) from a backup: checks it (vlma archive,
  /// integrity_check), copies it, then opens it once, which migrates it to this build's
  /// schema. ALREADY_EXISTS if db_file exists; DATA_LOSS for a damaged backup.
  static Status Restore(const std::filesystem::path& backup_file, const std::filesystem::path& db_file);

 private:
  explicit Archive(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace vlma
