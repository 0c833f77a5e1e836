// Archive: keyframe thumbnails, one at a time (the web page's observation views).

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

}  // namespace vlma
