#pragma once
/// Ingest and archive alignment: the glue between a Session / the Archive and the engine.
/// No algorithm here; everything is the engine's (align/pipeline.h) applied to archive rows.
///
/// Ingest: a validated session directory becomes a NewSession: its place-recognition index
/// (IndexSession: ORB at <= 5 Hz with 2 m / 45 deg reference flags, ScanContext of the
/// aggregates at scan keyframes and once per second), BoW under the asset's vocabulary
/// (trained from this session when the asset has none: the first session defines the
/// vocabulary and the asset frame), a JPEG thumbnail per reference keyframe, every scan
/// encoded compactly (storage/scan_codec.h).
///
/// Alignment: the target session against every session of its asset that has a place in the
/// asset frame (root or aligned), composed with each one's stored T_asset_session(t); the
/// result is an AlignmentRecord ready for Archive::StoreAlignment.
///
/// Thread safety: functions are reentrant; the Archive is thread-safe.

#include <atomic>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>

#include "align/pipeline.h"
#include "core/status.h"
#include "io/session.h"
#include "storage/archive.h"

namespace vlma {

struct IngestOptions {
  PipelineOptions pipeline;       ///< keyframes, orb, aggregate, scancontext, vocabulary
  double scan_quantum_m = 0.002;  ///< scan coordinate step in the archive, m
  int thumbnail_width_px = 160;   ///< JPEG thumbnails of reference keyframes; 0 = none
  int thumbnail_quality = 80;     ///< JPEG quality [1, 100]
  Status Validate() const;
};

/// stage name, fraction [0, 1]; may be empty.
using IngestProgress = std::function<void(const std::string& stage, double fraction)>;

/// Everything InsertSession needs. `vocabulary`: the asset's, or nullptr when the asset has
/// none yet (then one is trained from this session's reference keyframes and returned in
/// NewSession::vocabulary). `defines_asset_frame`: the asset has no frame session yet (the
/// first session; NewSession::defines_asset_frame). A session without images is indexed
/// with ScanContext only (lidar-only assets work with method lma).
/// Stored keyframe rows: one per indexed image (features, BoW, reference flag; thumbnail for
/// reference keyframes) and one per indexed scan (ScanContext only, no features).
/// Errors: invalid options; a session with no scans or an empty trajectory
/// (INVALID_ARGUMENT); unreadable scans (their error, with the scan index).
Result<NewSession> PrepareSession(const Session& session, const std::string& name,
                                  const Vocabulary* vocabulary, bool defines_asset_frame,
                                  const IngestOptions& options,
                                  const IngestProgress& progress = {});

/// An archived session as an engine Session: trajectory, calibration, scan stamps, scans
/// read (and decoded) from the archive on demand. The Archive must outlive the Session.
Result<Session> ArchivedSession(Archive& archive, std::int64_t session_id);

/// The engine index of an archived session from its stored keyframe rows. As a reference
/// only its reference rows are read (the database and ScanContext entries); as a target
/// every row (all of them serve as queries).
Result<SessionIndex> ArchivedIndex(Archive& archive, std::int64_t session_id, bool as_reference);

struct ArchiveAlignOptions {
  PipelineOptions pipeline;
  /// Align against these sessions only (each must be kRoot or kAligned in the same asset);
  /// empty = every such session of the asset.
  std::vector<std::int64_t> reference_session_ids;
  Status Validate() const { return pipeline.Validate(); }
};

struct ArchiveAlignment {
  AlignmentRecord record;                 ///< for Archive::StoreAlignment
  AlignmentResult result;                 ///< the engine's full result (stages, candidates)
  std::vector<std::int64_t> references;   ///< session ids aligned against
};

/// Aligns session `session_id` into its asset's frame against every other session of the
/// asset in state kRoot or kAligned (or the chosen ones). Does not write to the archive. No
/// such session: record.state = kNoOverlap with a message (ok result). `cancel` (optional) is polled
/// between stages and between registrations: when set the call returns CANCELLED.
/// Errors: unknown id (NOT_FOUND); the session is the asset's root (FAILED_PRECONDITION); a
/// chosen reference that is the session itself, of another asset or not placed
/// (INVALID_ARGUMENT naming it).
Result<ArchiveAlignment> AlignInArchive(Archive& archive, std::int64_t session_id,
                                        const ArchiveAlignOptions& options,
                                        const PipelineProgress& progress = {},
                                        const std::atomic<bool>* cancel = nullptr);

}  // namespace vlma
