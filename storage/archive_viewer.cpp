// Archive: small reads for viewers (the web page): one keyframe thumbnail, the placement
// identity of every session of an asset.

#include "storage/archive.h"
#include "storage/archive_impl.h"

namespace vlma {

using storage_internal::Database;
using storage_internal::SessionAsset;
using storage_internal::Statement;
using storage_internal::Transaction;

Result<KeyframeThumbnail> Archive::LoadThumbnailNear(std::int64_t session_id, TimeNs stamp) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
  // Two steps so that only one thumbnail blob is read: `IS NOT NULL` needs no blob pages.
  VLMA_ASSIGN_OR_RETURN(Statement nearest,
                        db.Prepare("SELECT idx, stamp FROM keyframes WHERE session_id = ? AND thumbnail IS NOT NULL "
                                   "ORDER BY abs(stamp - ?), idx LIMIT 1"));
  nearest.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(stamp));
  VLMA_ASSIGN_OR_RETURN(const bool found, nearest.Step());
  if (!found) return NotFound("session " + std::to_string(session_id) + " has no keyframe thumbnails (no images)");
  KeyframeThumbnail out;
  out.keyframe_index = nearest.Int(0);
  out.stamp = nearest.Int(1);
  VLMA_ASSIGN_OR_RETURN(Statement blob, db.Prepare("SELECT thumbnail FROM keyframes WHERE session_id = ? AND idx = ?"));
  blob.Bind(1, session_id).Bind(2, out.keyframe_index);
  VLMA_ASSIGN_OR_RETURN(const bool row, blob.Step());
  if (!row) return Internal("session " + std::to_string(session_id) + ": keyframe vanished inside a read transaction");
  out.jpeg = blob.Blob(0);
  return out;
}

Result<std::vector<PlacementStamp>> Archive::ListPlacementStamps(std::int64_t asset_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(storage_internal::RequireAsset(db, asset_id));
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("SELECT s.id, s.alignment_state, coalesce(a.created_at, 0), coalesce(a.job_id, 0) "
                                   "FROM sessions s LEFT JOIN alignments a ON a.session_id = s.id "
                                   "WHERE s.asset_id = ? ORDER BY s.id"));
  stmt.Bind(1, asset_id);
  std::vector<PlacementStamp> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    PlacementStamp p;
    p.session_id = stmt.Int(0);
    const std::int64_t state = stmt.Int(1);
    if (state < 0 || state > static_cast<std::int64_t>(AlignmentState::kFailed)) {
      return DataLoss("session " + std::to_string(p.session_id) + ": unknown alignment state " + std::to_string(state));
    }
    p.state = static_cast<AlignmentState>(state);
    p.alignment_created_at = stmt.Int(2);
    p.alignment_job_id = stmt.Int(3);
    out.push_back(p);
  }
}

}  // namespace vlma
