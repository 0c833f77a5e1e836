#include "align/image_database.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>

namespace vlma {
namespace {

Status CheckBow(const BowVector& bow, size_t num_words) {
  for (size_t i = 0; i < bow.size(); ++i) {
    const auto& [word, weight] = bow[i];
    if (word >= num_words) {
      return InvalidArgument("BoW word " + std::to_string(word) + " >= vocabulary size " +
                             std::to_string(num_words));
    }
    if (i > 0 && bow[i - 1].first >= word) {
      return InvalidArgument("BoW words must be sorted and unique (at position " +
                             std::to_string(i) + ")");
    }
    if (!std::isfinite(weight) || weight <= 0) {
      return InvalidArgument("BoW weight of word " + std::to_string(word) +
                             " must be finite and > 0");
    }
  }
  return Status::Ok();
}

/// Best first; ties by id so results do not depend on insertion order.
bool Better(const QueryResult& a, const QueryResult& b) {
  return a.score != b.score ? a.score > b.score : a.id < b.id;
}

}  // namespace

ImageDatabase::ImageDatabase(size_t num_words) : postings_(num_words) {}

Status ImageDatabase::Add(EntryId id, const BowVector& bow) {
  VLMA_RETURN_IF_ERROR(CheckBow(bow, postings_.size()).WithContext("ImageDatabase::Add"));
  if (index_of_.contains(id)) {
    return AlreadyExists("ImageDatabase::Add: entry " + std::to_string(id) + " already present");
  }
  if (entries_.size() >= std::numeric_limits<std::uint32_t>::max()) {
    return ResourceExhausted("ImageDatabase::Add: too many entries");
  }
  const auto entry = static_cast<std::uint32_t>(entries_.size());
  entries_.push_back({id, bow});
  index_of_.emplace(id, entry);
  for (const auto& [word, weight] : bow) postings_[word].push_back({entry, weight});
  return Status::Ok();
}

std::vector<QueryResult> ImageDatabase::Query(const BowVector& bow, size_t max_results,
                                              const std::function<bool(EntryId)>& accept,
                                              QueryStats* stats) const {
  const auto start = std::chrono::steady_clock::now();
  // Sum over common words of |q| + |d| - |q - d|, accumulated in ascending word order, the
  // same order Vocabulary::Score uses, so the two agree to the last bit.
  std::vector<double> sums(entries_.size(), 0.0);
  std::vector<char> seen(entries_.size(), 0);
  std::vector<std::uint32_t> touched;
  size_t postings_visited = 0;
  for (const auto& [word, q] : bow) {
    if (word >= postings_.size()) continue;
    for (const Posting& p : postings_[word]) {
      if (seen[p.entry] == 0) {
        seen[p.entry] = 1;
        touched.push_back(p.entry);
      }
      sums[p.entry] += std::abs(q) + std::abs(p.weight) - std::abs(q - p.weight);
    }
    postings_visited += postings_[word].size();
  }

  std::vector<QueryResult> results;
  results.reserve(touched.size());
  for (std::uint32_t e : touched) {
    const EntryId id = entries_[e].id;
    if (accept && !accept(id)) continue;
    results.push_back({id, std::clamp(0.5 * sums[e], 0.0, 1.0)});
  }
  const size_t keep = max_results == 0 ? results.size() : std::min(max_results, results.size());
  std::partial_sort(results.begin(), results.begin() + static_cast<std::ptrdiff_t>(keep),
                    results.end(), Better);
  results.resize(keep);

  if (stats != nullptr) {
    stats->postings_visited = postings_visited;
    stats->entries_scored = touched.size();
    stats->time_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  }
  return results;
}

const BowVector* ImageDatabase::Get(EntryId id) const {
  const auto it = index_of_.find(id);
  return it == index_of_.end() ? nullptr : &entries_[it->second].bow;
}

void ImageDatabase::Clear() {
  for (auto& list : postings_) list.clear();
  entries_.clear();
  index_of_.clear();
}

}  // namespace vlma
