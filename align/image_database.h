#pragma once
/// Inverted-file image database over BoW vectors (DBoW2's Database in spirit): for every
/// word, the entries containing it and their weights. A query visits only the postings of
/// its own words, so its cost grows with the entries that share words with it, not with the
/// database size; the scores equal Vocabulary::Score computed against every entry.
///
/// Entries carry a caller-defined 64-bit id (the archive packs (session, keyframe) into it,
/// see PackEntryId). All vectors must come from the same vocabulary (the database stores
/// no vocabulary; keep one database per vocabulary fingerprint).
///
/// Thread safety: const methods (Query, Get, size) may run concurrently with each other;
/// Add and Clear need exclusive access (no concurrent readers or writers).

#include <cstdint>
#include <functional>
#include <unordered_map>
#include <vector>

#include "align/vocabulary.h"
#include "core/status.h"

namespace vlma {

using EntryId = std::uint64_t;

/// (session, keyframe) -> EntryId: session in the high 32 bits, keyframe in the low 32.
constexpr EntryId PackEntryId(std::uint32_t session, std::uint32_t keyframe) {
  return (EntryId{session} << 32) | keyframe;
}
constexpr std::uint32_t EntrySession(EntryId id) { return static_cast<std::uint32_t>(id >> 32); }
constexpr std::uint32_t EntryKeyframe(EntryId id) { return static_cast<std::uint32_t>(id); }

struct QueryResult {
  EntryId id = 0;
  double score = 0;  ///< Vocabulary::Score(query, entry), in [0, 1]
};

/// Diagnostics of one query.
struct QueryStats {
  size_t postings_visited = 0;    ///< (word, entry) pairs read from the inverted index
  size_t entries_scored = 0;      ///< entries sharing at least one word with the query
  double time_ms = 0;             ///< wall time of the query
};

class ImageDatabase {
 public:
  /// `num_words` = Vocabulary::num_words(): word ids at or above it are rejected by Add.
  explicit ImageDatabase(size_t num_words);

  /// Adds one image. INVALID_ARGUMENT if the vector is not a valid BowVector (words sorted,
  /// unique, below num_words; weights finite and > 0); ALREADY_EXISTS for a repeated id.
  /// An empty vector is accepted (it never matches anything).
  Status Add(EntryId id, const BowVector& bow);

  /// Entries sharing at least one word with `bow`, best first (score descending, ties by
  /// ascending id), at most max_results of them (0 = all). `accept` (optional) filters
  /// entries before ranking, e.g. to skip the query's own session. `stats` may be null.
  std::vector<QueryResult> Query(const BowVector& bow, size_t max_results,
                                 const std::function<bool(EntryId)>& accept = {},
                                 QueryStats* stats = nullptr) const;

  /// The stored vector of an entry, or nullptr.
  const BowVector* Get(EntryId id) const;
  size_t size() const { return entries_.size(); }
  size_t num_words() const { return postings_.size(); }
  void Clear();

 private:
  struct Posting {
    std::uint32_t entry;  ///< index into entries_
    double weight;
  };
  struct Entry {
    EntryId id;
    BowVector bow;
  };

  std::vector<std::vector<Posting>> postings_;  ///< word -> postings, in insertion order
  std::vector<Entry> entries_;
  std::unordered_map<EntryId, std::uint32_t> index_of_;
};

}  // namespace vlma
