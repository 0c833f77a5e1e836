#include "storage/schema.h"

#include <array>
#include <initializer_list>
#include <string>
#include <vector>

#include "align/vocabulary.h"

namespace vlma::storage_internal {
namespace {

constexpr const char* kV1CoreTables = R"sql(
CREATE TABLE assets (
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  created_at INTEGER NOT NULL,
  frame_session_id INTEGER NOT NULL DEFAULT 0,
  vocabulary BLOB
);
CREATE TABLE sessions (
  id INTEGER PRIMARY KEY,
  asset_id INTEGER NOT NULL REFERENCES assets(id) ON DELETE CASCADE,
  name TEXT NOT NULL,
  meta_asset TEXT NOT NULL DEFAULT '',
  capture_date TEXT NOT NULL DEFAULT '',
  camera TEXT NOT NULL DEFAULT '',
  lidar TEXT NOT NULL DEFAULT '',
  created_at INTEGER NOT NULL,
  calibration BLOB,
  trajectory BLOB NOT NULL,
  begin_time INTEGER NOT NULL,
  end_time INTEGER NOT NULL,
  num_poses INTEGER NOT NULL,
  num_keyframes INTEGER NOT NULL,
  num_reference_keyframes INTEGER NOT NULL,
  num_scans INTEGER NOT NULL,
  bytes INTEGER NOT NULL,
  alignment_state INTEGER NOT NULL DEFAULT 0,
  alignment_message TEXT NOT NULL DEFAULT '',
  UNIQUE (asset_id, name)
);
CREATE TABLE session_extra (
  session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  key TEXT NOT NULL,
  value TEXT NOT NULL,
  PRIMARY KEY (session_id, key)
) WITHOUT ROWID;
CREATE TABLE keyframes (
  session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  idx INTEGER NOT NULL,
  stamp INTEGER NOT NULL,
  pose BLOB NOT NULL,
  reference INTEGER NOT NULL,
  features BLOB,
  bow BLOB,
  sc_rows INTEGER,
  sc_cols INTEGER,
  sc_ring_key INTEGER,
  sc_matrix BLOB,
  thumbnail BLOB,
  asset_pose BLOB,
  ax REAL,
  ay REAL,
  az REAL,
  PRIMARY KEY (session_id, idx)
);
CREATE TABLE scans (
  session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  idx INTEGER NOT NULL,
  stamp INTEGER NOT NULL,
  data BLOB NOT NULL,
  PRIMARY KEY (session_id, idx)
);
CREATE TABLE alignments (
  session_id INTEGER PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
  state INTEGER NOT NULL,
  message TEXT NOT NULL,
  method TEXT NOT NULL,
  spline BLOB NOT NULL,
  samples BLOB NOT NULL,
  num_relative_poses INTEGER NOT NULL,
  spline_rmse_m REAL NOT NULL,
  spline_iterations INTEGER NOT NULL,
  total_ms REAL NOT NULL,
  created_at INTEGER NOT NULL
);
CREATE TABLE alignment_relative (
  session_id INTEGER NOT NULL REFERENCES alignments(session_id) ON DELETE CASCADE,
  row INTEGER NOT NULL,
  reference_session_id INTEGER NOT NULL,
  trajectory BLOB NOT NULL,
  PRIMARY KEY (session_id, row)
);
CREATE TABLE alignment_matches (
  session_id INTEGER NOT NULL REFERENCES alignments(session_id) ON DELETE CASCADE,
  row INTEGER NOT NULL,
  reference_session_id INTEGER NOT NULL,
  target_time INTEGER NOT NULL,
  reference_time INTEGER NOT NULL,
  bow_score REAL NOT NULL,
  lidar_retrieved INTEGER NOT NULL,
  verify_run INTEGER NOT NULL,
  verified INTEGER NOT NULL,
  matches INTEGER NOT NULL,
  inliers INTEGER NOT NULL,
  inlier_ratio REAL NOT NULL,
  lpr_run INTEGER NOT NULL,
  sc_distance REAL NOT NULL,
  sc_yaw_deg REAL NOT NULL,
  lpr_pass INTEGER NOT NULL,
  registered INTEGER NOT NULL,
  T_ref_target BLOB NOT NULL,
  T_frame_target BLOB NOT NULL,
  reference_index INTEGER NOT NULL,
  reference_id INTEGER NOT NULL,
  gicp_iterations INTEGER NOT NULL,
  fitness_mean REAL NOT NULL,
  fitness_inlier_ratio REAL NOT NULL,
  fitness_pass INTEGER NOT NULL,
  best_for_target INTEGER NOT NULL,
  filter_inlier INTEGER NOT NULL,
  verdict TEXT NOT NULL,
  PRIMARY KEY (session_id, row)
);
CREATE TABLE alignment_figures (
  session_id INTEGER NOT NULL REFERENCES alignments(session_id) ON DELETE CASCADE,
  key TEXT NOT NULL,
  value REAL NOT NULL,
  PRIMARY KEY (session_id, key)
) WITHOUT ROWID;
)sql";

constexpr const char* kV2JobsUploads = R"sql(
CREATE TABLE jobs (
  id INTEGER PRIMARY KEY,
  kind TEXT NOT NULL,
  session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  params TEXT NOT NULL,
  state INTEGER NOT NULL,
  stage TEXT NOT NULL DEFAULT '',
  percent REAL NOT NULL DEFAULT 0,
  message TEXT NOT NULL DEFAULT '',
  created_at INTEGER NOT NULL,
  started_at INTEGER NOT NULL DEFAULT 0,
  finished_at INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX jobs_state ON jobs(state);
CREATE INDEX jobs_session ON jobs(session_id);
CREATE TABLE uploads (
  id TEXT PRIMARY KEY,
  asset_name TEXT NOT NULL,
  total_bytes INTEGER NOT NULL,
  sha256 TEXT NOT NULL,
  received_bytes INTEGER NOT NULL DEFAULT 0,
  created_at INTEGER NOT NULL,
  state INTEGER NOT NULL
);
)sql";

constexpr const char* kV3FingerprintsIndexes = R"sql(
ALTER TABLE assets ADD COLUMN vocabulary_fingerprint INTEGER NOT NULL DEFAULT 0;
CREATE INDEX keyframes_ax ON keyframes(ax) WHERE ax IS NOT NULL;
CREATE INDEX sessions_order ON sessions(asset_id, capture_date, created_at);
)sql";

constexpr const char* kV4TextsJobsDepth = R"sql(
ALTER TABLE assets ADD COLUMN display_name TEXT NOT NULL DEFAULT '';
ALTER TABLE assets ADD COLUMN description TEXT NOT NULL DEFAULT '';
ALTER TABLE alignments ADD COLUMN job_id INTEGER NOT NULL DEFAULT 0;
ALTER TABLE alignment_matches ADD COLUMN depth_votes INTEGER NOT NULL DEFAULT 0;
ALTER TABLE alignment_matches ADD COLUMN depth_agreeing INTEGER NOT NULL DEFAULT 0;
ALTER TABLE alignment_matches ADD COLUMN depth_guess INTEGER NOT NULL DEFAULT 0;
ALTER TABLE alignment_matches ADD COLUMN guess_correction_m REAL NOT NULL DEFAULT 0;
)sql";

// Version 5: session and job ids are never reused (AUTOINCREMENT), relative trajectories
// and matches reference their session by a foreign key (ON DELETE CASCADE: a session
// deleted with force takes the rows that pointed at it), API tokens and the audit log.
// The AUTOINCREMENT and REFERENCES changes need the tables rebuilt (RebuildForV5), the
// rest is plain SQL.
constexpr const char* kV5TokensAudit = R"sql(
CREATE TABLE tokens (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  name TEXT NOT NULL,
  hash BLOB NOT NULL UNIQUE,
  role INTEGER NOT NULL,
  assets TEXT NOT NULL DEFAULT '',
  created_at INTEGER NOT NULL,
  expires_at INTEGER NOT NULL DEFAULT 0,
  last_used_at INTEGER NOT NULL DEFAULT 0,
  revoked_at INTEGER NOT NULL DEFAULT 0
);
CREATE UNIQUE INDEX tokens_active_name ON tokens(name) WHERE revoked_at = 0;
CREATE TABLE audit (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  time INTEGER NOT NULL,
  token TEXT NOT NULL,
  method TEXT NOT NULL,
  target TEXT NOT NULL,
  asset TEXT NOT NULL,
  code INTEGER NOT NULL,
  message TEXT NOT NULL,
  peer TEXT NOT NULL
);
CREATE INDEX audit_asset ON audit(asset, id);
)sql";

/// One textual change of a table's CREATE statement.
struct ColumnEdit {
  const char* from;
  const char* to;
};

/// Rebuilds `table` from its own CREATE statement with `edits` applied (every column the
/// file has, including ones later migrations added, is kept in order), its rows and its
/// indexes. Foreign keys must be off (MigrateSchema does that for rebuilds_tables steps).
Status RebuildTable(Database& db, const std::string& table, std::initializer_list<ColumnEdit> edits) {
  std::string sql;
  std::vector<std::string> indexes;
  {  // (statements finalized before the DROP: an open read of sqlite_schema locks it)
    VLMA_ASSIGN_OR_RETURN(Statement get, db.Prepare("SELECT sql FROM sqlite_schema WHERE type = 'table' AND name = ?"));
    get.Bind(1, table);
    VLMA_ASSIGN_OR_RETURN(const bool found, get.Step());
    if (!found) return Internal("table " + table + " does not exist");
    sql = get.Text(0);
    VLMA_ASSIGN_OR_RETURN(Statement idx, db.Prepare("SELECT sql FROM sqlite_schema WHERE type = 'index' AND "
                                                    "tbl_name = ? AND sql IS NOT NULL"));
    idx.Bind(1, table);
    for (;;) {
      VLMA_ASSIGN_OR_RETURN(const bool row, idx.Step());
      if (!row) break;
      indexes.push_back(idx.Text(0));
    }
  }
  const std::string head = "CREATE TABLE " + table + " (";
  if (sql.rfind(head, 0) != 0) return Internal("unexpected CREATE statement of table " + table);
  const std::string rebuilt = table + "_rebuilt";
  sql.replace(0, head.size(), "CREATE TABLE " + rebuilt + " (");
  for (const ColumnEdit& e : edits) {
    const size_t at = sql.find(e.from);
    if (at == std::string::npos) return Internal("table " + table + " has no '" + e.from + "' column definition");
    sql.replace(at, std::string(e.from).size(), e.to);
  }
  VLMA_RETURN_IF_ERROR(db.Exec(sql));
  VLMA_RETURN_IF_ERROR(db.Exec("INSERT INTO " + rebuilt + " SELECT * FROM " + table));
  VLMA_RETURN_IF_ERROR(db.Exec("DROP TABLE " + table));
  VLMA_RETURN_IF_ERROR(db.Exec("ALTER TABLE " + rebuilt + " RENAME TO " + table));
  for (const std::string& i : indexes) VLMA_RETURN_IF_ERROR(db.Exec(i));
  return Status::Ok();
}

/// v5 data step: rebuilds sessions and jobs with AUTOINCREMENT (the sequence starts above
/// every id the file still mentions, so ids of sessions deleted before the migration are
/// not handed out again either) and the alignment tables with the foreign key on
/// reference_session_id (rows pointing at deleted sessions are dropped first: they are
/// the dangling references this version makes impossible).
Status RebuildForV5(Database& db) {
  constexpr const char* kRefFrom = "reference_session_id INTEGER NOT NULL,";
  constexpr const char* kRefTo =
      "reference_session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,";
  constexpr const char* kIdFrom = "id INTEGER PRIMARY KEY,";
  constexpr const char* kIdTo = "id INTEGER PRIMARY KEY AUTOINCREMENT,";
  VLMA_ASSIGN_OR_RETURN(
      const std::int64_t max_session_id,
      db.QueryInt("SELECT max(coalesce((SELECT max(id) FROM sessions), 0),"
                  " coalesce((SELECT max(reference_session_id) FROM alignment_relative), 0),"
                  " coalesce((SELECT max(reference_session_id) FROM alignment_matches), 0),"
                  " coalesce((SELECT max(frame_session_id) FROM assets), 0))"));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t max_job_id, db.QueryInt("SELECT coalesce(max(id), 0) FROM jobs"));
  for (const char* t : {"alignment_relative", "alignment_matches"}) {
    VLMA_RETURN_IF_ERROR(
        db.Exec(std::string("DELETE FROM ") + t + " WHERE reference_session_id NOT IN (SELECT id FROM sessions)"));
  }
  VLMA_RETURN_IF_ERROR(RebuildTable(db, "sessions", {{kIdFrom, kIdTo}}));
  VLMA_RETURN_IF_ERROR(RebuildTable(db, "jobs", {{kIdFrom, kIdTo}}));
  VLMA_RETURN_IF_ERROR(RebuildTable(db, "alignment_relative", {{kRefFrom, kRefTo}}));
  VLMA_RETURN_IF_ERROR(RebuildTable(db, "alignment_matches", {{kRefFrom, kRefTo}}));
  // sqlite_sequence has no key on name: replace the rows the copies made.
  VLMA_RETURN_IF_ERROR(db.Exec("DELETE FROM sqlite_sequence WHERE name IN ('sessions', 'jobs')"));
  VLMA_ASSIGN_OR_RETURN(Statement seq, db.Prepare("INSERT INTO sqlite_sequence (name, seq) VALUES (?, ?)"));
  VLMA_RETURN_IF_ERROR(seq.Bind(1, "sessions").Bind(2, max_session_id).Run());
  VLMA_RETURN_IF_ERROR(seq.Bind(1, "jobs").Bind(2, max_job_id).Run());
  return Status::Ok();
}

// Version 6: per-pose support of an alignment (storage/blobs.h EncodePoseSupport); NULL for
// alignments stored before it (support unknown).
constexpr const char* kV6PoseSupport = R"sql(
ALTER TABLE alignments ADD COLUMN support BLOB;
)sql";

// Version 7: change reports. One report per (target
// session, reference session): the changes found in the target against the reference (asset
// frame) and the compared core points (the change map, storage/change_blobs.h). Both
// sessions are foreign keys with ON DELETE CASCADE: deleting the target takes its reports;
// DeleteSession refuses to delete a reference of other sessions' reports unless forced (as
// for alignments against it).
constexpr const char* kV7ChangeReports = R"sql(
CREATE TABLE change_reports (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  reference_session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
  created_at INTEGER NOT NULL,
  job_id INTEGER NOT NULL DEFAULT 0,
  method TEXT NOT NULL,
  measured_cores INTEGER NOT NULL,
  open_loss_cores INTEGER NOT NULL,
  open_gain_cores INTEGER NOT NULL,
  unseen_cores INTEGER NOT NULL,
  median_lod_m REAL NOT NULL,
  median_registration_sigma_m REAL NOT NULL,
  total_ms REAL NOT NULL,
  map_points INTEGER NOT NULL,
  change_map BLOB NOT NULL,
  UNIQUE (session_id, reference_session_id)
);
CREATE INDEX change_reports_reference ON change_reports(reference_session_id);
CREATE TABLE changes (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  report_id INTEGER NOT NULL REFERENCES change_reports(id) ON DELETE CASCADE,
  change_index INTEGER NOT NULL,
  kind INTEGER NOT NULL,
  cx REAL NOT NULL, cy REAL NOT NULL, cz REAL NOT NULL,
  from_x REAL NOT NULL, from_y REAL NOT NULL, from_z REAL NOT NULL,
  min_x REAL NOT NULL, min_y REAL NOT NULL, min_z REAL NOT NULL,
  max_x REAL NOT NULL, max_y REAL NOT NULL, max_z REAL NOT NULL,
  area_m2 REAL NOT NULL,
  volume_m3 REAL NOT NULL,
  magnitude_m REAL NOT NULL,
  max_magnitude_m REAL NOT NULL,
  mean_distance_m REAL NOT NULL,
  lod_m REAL NOT NULL,
  confidence REAL NOT NULL,
  cores INTEGER NOT NULL,
  open_cores INTEGER NOT NULL,
  reference_time INTEGER NOT NULL,
  target_time INTEGER NOT NULL,
  before_thumbnail BLOB,
  after_thumbnail BLOB,
  UNIQUE (report_id, change_index)
);
)sql";

// Version 8: per-pose covariance of an alignment's placed poses (storage/blobs.h
// EncodePoseCovariances; deleted with its alignments row, which cascades from sessions); NULL
// for alignments stored before it (uncertainty unknown).
constexpr const char* kV8PoseCovariance = R"sql(
ALTER TABLE alignments ADD COLUMN covariance BLOB;
)sql";

/// v3 data step: the fingerprint of every vocabulary stored before the column existed.
Status FillVocabularyFingerprints(Database& db) {
  VLMA_ASSIGN_OR_RETURN(Statement select,
                        db.Prepare("SELECT id, vocabulary FROM assets WHERE vocabulary IS NOT NULL"));
  VLMA_ASSIGN_OR_RETURN(Statement update, db.Prepare("UPDATE assets SET vocabulary_fingerprint = ? WHERE id = ?"));
  std::vector<std::pair<std::int64_t, std::uint64_t>> fingerprints;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, select.Step());
    if (!row) break;
    Result<Vocabulary> vocabulary = Vocabulary::Deserialize(select.BlobView(1));
    if (!vocabulary.ok()) {
      return vocabulary.status().WithContext("migration 3: vocabulary of asset " + std::to_string(select.Int(0)));
    }
    fingerprints.emplace_back(select.Int(0), vocabulary->fingerprint());
  }
  for (const auto& [id, fingerprint] : fingerprints) {
    VLMA_RETURN_IF_ERROR(update.Bind(1, static_cast<std::int64_t>(fingerprint)).Bind(2, id).Run());
  }
  return Status::Ok();
}

constexpr std::array<Migration, 8> kMigrations = {{
    {1, "core tables: assets, sessions, keyframes, scans, alignments", kV1CoreTables, nullptr, false},
    {2, "jobs and uploads", kV2JobsUploads, nullptr, false},
    {3, "vocabulary fingerprints; keyframe position and session order indexes", kV3FingerprintsIndexes,
     &FillVocabularyFingerprints, false},
    {4, "asset display name and description; the job that made an alignment; depth-guess figures of matches",
     kV4TextsJobsDepth, nullptr, false},
    {5, "ids never reused, foreign keys on references, API tokens and the audit log", kV5TokensAudit, &RebuildForV5,
     true},
    {6, "per-pose support of alignments (supported / extrapolated / unsupported)", kV6PoseSupport, nullptr,
     false},
    {7, "change reports: changes between aligned sessions and their change maps", kV7ChangeReports, nullptr, false},
    {8, "per-pose covariance of alignments (position and rotation uncertainty)", kV8PoseCovariance, nullptr, false},
}};

}  // namespace

Status CheckApplicationId(Database& db, const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const std::int64_t app_id, db.QueryInt("PRAGMA application_id"));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t tables, db.QueryInt("SELECT count(*) FROM sqlite_schema"));
  if (app_id == kApplicationId || (app_id == 0 && tables == 0)) return Status::Ok();
  return FailedPrecondition("archive '" + path.string() + "' is a SQLite database but not a vlma archive (application_id " +
                            std::to_string(app_id) + ")");
}

std::span<const Migration> Migrations() { return kMigrations; }
int LatestSchemaVersion() { return kMigrations.back().version; }

namespace {

/// The steps after `current` up to `target`, in one transaction.
Status ApplyMigrations(Database& db, std::int64_t current, int target, const std::filesystem::path& path,
                       bool rebuilds) {
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_RETURN_IF_ERROR(CheckApplicationId(db, path));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t now, db.QueryInt("PRAGMA user_version"));
  if (now != current) return Unavailable("archive '" + path.string() + "' was migrated by another process meanwhile");
  if (current == 0) {
    VLMA_RETURN_IF_ERROR(db.Exec("PRAGMA application_id = " + std::to_string(kApplicationId)));
  }
  for (const Migration& m : kMigrations) {
    if (m.version <= current || m.version > target) continue;
    const std::string context = "migration " + std::to_string(m.version) + " (" + m.description + ")";
    VLMA_RETURN_IF_ERROR(db.Exec(m.sql).WithContext(context));
    if (m.fixup != nullptr) VLMA_RETURN_IF_ERROR(m.fixup(db).WithContext(context));
  }
  if (rebuilds) {
    VLMA_ASSIGN_OR_RETURN(Statement check, db.Prepare("PRAGMA foreign_key_check"));
    VLMA_ASSIGN_OR_RETURN(const bool violation, check.Step());
    if (violation) {
      return DataLoss("archive '" + path.string() + "': after the migration table " + check.Text(0) + " row " +
                      std::to_string(check.Int(1)) + " references a missing row of " + check.Text(2));
    }
  }
  VLMA_RETURN_IF_ERROR(db.Exec("PRAGMA user_version = " + std::to_string(target)));
  return tx.Commit();
}

}  // namespace

Status MigrateSchema(Database& db, int target_version, const std::filesystem::path& path) {
  const int latest = LatestSchemaVersion();
  const int target = target_version <= 0 ? latest : target_version;
  if (target > latest) {
    return InvalidArgument("schema version " + std::to_string(target) + " requested, this build knows " +
                           std::to_string(latest));
  }
  VLMA_RETURN_IF_ERROR(CheckApplicationId(db, path));
  for (int attempt = 0;; ++attempt) {
    VLMA_ASSIGN_OR_RETURN(const std::int64_t current, db.QueryInt("PRAGMA user_version"));
    if (current > target) {
      return FailedPrecondition("archive '" + path.string() + "' has schema version " + std::to_string(current) +
                                ", newer than the version " + std::to_string(target) +
                                " this build supports; upgrade vlma to open it");
    }
    if (current == target) return db.Exec("PRAGMA foreign_keys = ON");
    bool rebuilds = false;
    for (const Migration& m : kMigrations) rebuilds |= m.version > current && m.version <= target && m.rebuilds_tables;
    // PRAGMA foreign_keys is a no-op inside a transaction: switch it around the migration.
    VLMA_RETURN_IF_ERROR(db.Exec(rebuilds ? "PRAGMA foreign_keys = OFF" : "PRAGMA foreign_keys = ON"));
    Status s = ApplyMigrations(db, current, target, path, rebuilds);
    VLMA_RETURN_IF_ERROR(db.Exec("PRAGMA foreign_keys = ON"));
    if (s.code() == StatusCode::kUnavailable && attempt < 3) continue;  // another opener migrated first
    return s;
  }
}

}  // namespace vlma::storage_internal
