#include "align/vocabulary.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <limits>
#include <random>
#include <string>

#include <zlib.h>

namespace vlma {
namespace {

constexpr std::array<std::uint8_t, 8> kMagic = {'V', 'L', 'M', 'A', 'V', 'O', 'C', 0};
constexpr std::uint32_t kFormatVersion = 1;
// magic, version, branching, depth, num_nodes, num_words, num_images, num_descriptors, seed
constexpr size_t kHeaderBytes = 8 + 4 * 6 + 8 + 8;
constexpr size_t kNodeBytes = sizeof(Descriptor) + 4 + 4 + 4;
constexpr size_t kWordBytes = 4 + 8;
constexpr size_t kChecksumBytes = 4;
constexpr std::uint64_t kMaxWords = std::uint64_t{1} << 24;

// ---- small deterministic helpers -------------------------------------------------------

std::uint64_t SplitMix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

std::uint64_t Fnv1a64(std::span<const std::uint8_t> bytes) {
  std::uint64_t h = 0xCBF29CE484222325ull;
  for (std::uint8_t b : bytes) {
    h ^= b;
    h *= 0x100000001B3ull;
  }
  return h;
}

/// CRC-32 (IEEE 802.3, the zlib/PNG polynomial), by zlib.
std::uint32_t Crc32(std::span<const std::uint8_t> bytes) {
  uLong c = ::crc32(0L, Z_NULL, 0);
  for (size_t done = 0; done < bytes.size();) {  // zlib takes uInt lengths
    const auto n = static_cast<uInt>(std::min<size_t>(bytes.size() - done, 1u << 30));
    c = ::crc32(c, bytes.data() + done, n);
    done += n;
  }
  return static_cast<std::uint32_t>(c);
}

bool SaneShape(std::uint64_t branching, std::uint64_t depth) {
  if (branching < 2 || branching > 64 || depth < 1 || depth > 10) return false;
  std::uint64_t words = 1;
  for (std::uint64_t i = 0; i < depth; ++i) {
    words *= branching;
    if (words > kMaxWords) return false;
  }
  return true;
}

// ---- k-median clustering ----------------------------------------------------------------

struct Cluster {
  Descriptor centre{};
  std::vector<std::uint32_t> members;
};

/// Bitwise majority vote: a bit is set when more than half of the members have it set.
Descriptor MajorityCentre(const std::vector<Descriptor>& all,
                          const std::vector<std::uint32_t>& members) {
  std::array<std::uint32_t, 256> ones{};
  for (std::uint32_t m : members) {
    const Descriptor& d = all[m];
    for (size_t byte = 0; byte < d.size(); ++byte) {
      for (int bit = 0; bit < 8; ++bit) ones[byte * 8 + bit] += (d[byte] >> bit) & 1u;
    }
  }
  Descriptor centre{};
  for (size_t byte = 0; byte < centre.size(); ++byte) {
    for (int bit = 0; bit < 8; ++bit) {
      if (2 * ones[byte * 8 + bit] > members.size()) {
        centre[byte] = static_cast<std::uint8_t>(centre[byte] | (1u << bit));
      }
    }
  }
  return centre;
}

/// Index of the nearest centre (ties to the lower index).
int Nearest(const std::vector<Descriptor>& centres, const Descriptor& d) {
  int best = 0;
  int best_distance = std::numeric_limits<int>::max();
  for (size_t c = 0; c < centres.size(); ++c) {
    const int distance = HammingDistance(centres[c], d);
    if (distance < best_distance) {
      best_distance = distance;
      best = static_cast<int>(c);
    }
  }
  return best;
}

/// k-means++ seeding with probability proportional to the squared Hamming distance; stops
/// early when every member coincides with a chosen centre (fewer than k distinct values).
std::vector<Descriptor> SeedCentres(const std::vector<Descriptor>& all,
                                    const std::vector<std::uint32_t>& members, int k,
                                    std::mt19937_64& rng) {
  std::vector<Descriptor> centres;
  centres.push_back(all[members[rng() % members.size()]]);
  std::vector<std::uint64_t> d2(members.size());
  for (size_t i = 0; i < members.size(); ++i) {
    const auto d = static_cast<std::uint64_t>(HammingDistance(all[members[i]], centres[0]));
    d2[i] = d * d;
  }
  while (static_cast<int>(centres.size()) < k) {
    std::uint64_t total = 0;
    for (std::uint64_t v : d2) total += v;
    if (total == 0) break;
    const std::uint64_t target = rng() % total;
    std::uint64_t cumulative = 0;
    size_t pick = 0;
    for (; pick < d2.size(); ++pick) {
      cumulative += d2[pick];
      if (cumulative > target) break;
    }
    centres.push_back(all[members[pick]]);
    for (size_t i = 0; i < members.size(); ++i) {
      const auto d = static_cast<std::uint64_t>(HammingDistance(all[members[i]], centres.back()));
      d2[i] = std::min(d2[i], d * d);
    }
  }
  return centres;
}

/// Assigns every member to its nearest centre; returns how many assignments changed.
size_t Assign(const std::vector<Descriptor>& all, const std::vector<std::uint32_t>& members,
              const std::vector<Descriptor>& centres, std::vector<int>& assignment) {
  const auto n = static_cast<std::int64_t>(members.size());
  std::int64_t changes = 0;
#pragma omp parallel for schedule(static) reduction(+ : changes) if (n >= 16384)
  for (std::int64_t i = 0; i < n; ++i) {
    const int c = Nearest(centres, all[members[static_cast<size_t>(i)]]);
    if (c != assignment[static_cast<size_t>(i)]) {
      assignment[static_cast<size_t>(i)] = c;
      ++changes;
    }
  }
  return static_cast<size_t>(changes);
}

/// k-median clustering of `members`. Ends with an assignment step, so every member's nearest
/// returned centre is its own cluster's (ties to the lower index): quantising a training
/// descriptor retraces the path it was trained along. Empty clusters are dropped.
std::vector<Cluster> KMedian(const std::vector<Descriptor>& all,
                             const std::vector<std::uint32_t>& members, int k, int max_iterations,
                             std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<Descriptor> centres = SeedCentres(all, members, k, rng);
  std::vector<int> assignment(members.size(), -1);
  Assign(all, members, centres, assignment);
  for (int iteration = 1; iteration < max_iterations; ++iteration) {
    std::vector<std::vector<std::uint32_t>> groups(centres.size());
    for (size_t i = 0; i < members.size(); ++i) {
      groups[static_cast<size_t>(assignment[i])].push_back(members[i]);
    }
    for (size_t c = 0; c < centres.size(); ++c) {
      if (!groups[c].empty()) centres[c] = MajorityCentre(all, groups[c]);
    }
    if (Assign(all, members, centres, assignment) == 0) break;
  }

  std::vector<Cluster> clusters(centres.size());
  for (size_t c = 0; c < centres.size(); ++c) clusters[c].centre = centres[c];
  for (size_t i = 0; i < members.size(); ++i) {
    clusters[static_cast<size_t>(assignment[i])].members.push_back(members[i]);
  }
  std::erase_if(clusters, [](const Cluster& c) { return c.members.empty(); });
  return clusters;
}

// ---- little-endian byte IO --------------------------------------------------------------

class ByteWriter {
 public:
  void U32(std::uint32_t v) {
    for (int i = 0; i < 4; ++i) bytes_.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void U64(std::uint64_t v) {
    for (int i = 0; i < 8; ++i) bytes_.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void F64(double v) { U64(std::bit_cast<std::uint64_t>(v)); }
  void Raw(std::span<const std::uint8_t> raw) { bytes_.insert(bytes_.end(), raw.begin(), raw.end()); }
  std::vector<std::uint8_t>& bytes() { return bytes_; }

 private:
  std::vector<std::uint8_t> bytes_;
};

/// Reads from a span whose length the caller has already checked; no bounds failures here.
class ByteReader {
 public:
  explicit ByteReader(std::span<const std::uint8_t> bytes) : bytes_(bytes) {}
  std::uint32_t U32() {
    std::uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v |= static_cast<std::uint32_t>(bytes_[pos_++]) << (8 * i);
    return v;
  }
  std::uint64_t U64() {
    std::uint64_t v = 0;
    for (int i = 0; i < 8; ++i) v |= static_cast<std::uint64_t>(bytes_[pos_++]) << (8 * i);
    return v;
  }
  double F64() { return std::bit_cast<double>(U64()); }
  void Raw(std::span<std::uint8_t> out) {
    std::copy_n(bytes_.begin() + static_cast<std::ptrdiff_t>(pos_), out.size(), out.begin());
    pos_ += out.size();
  }

 private:
  std::span<const std::uint8_t> bytes_;
  size_t pos_ = 0;
};

}  // namespace

// ---- training ---------------------------------------------------------------------------

/// Builds the node array depth-first; children of a node are stored contiguously.
class VocabularyBuilder {
 public:
  VocabularyBuilder(const std::vector<Descriptor>& all, const VocabularyOptions& options,
                    std::vector<Vocabulary::Node>& nodes)
      : all_(all), options_(options), nodes_(nodes) {}

  void Build(NodeId node, const std::vector<std::uint32_t>& members, int level) {
    // The root always splits (so it is never a word); deeper nodes stop at the depth limit
    // or when they cannot be split.
    if (level > 0 && (level >= options_.depth || members.size() <= 1)) return;
    std::vector<Cluster> clusters =
        KMedian(all_, members, options_.branching, options_.max_iterations,
                SplitMix64(options_.seed ^ SplitMix64(node)));
    if (level > 0 && clusters.size() <= 1) return;

    const auto first = static_cast<NodeId>(nodes_.size());
    nodes_[node].first_child = first;
    nodes_[node].num_children = static_cast<std::uint32_t>(clusters.size());
    for (const Cluster& c : clusters) {
      Vocabulary::Node child;
      child.centre = c.centre;
      nodes_.push_back(child);
    }
    for (size_t i = 0; i < clusters.size(); ++i) {
      Build(first + static_cast<NodeId>(i), clusters[i].members, level + 1);
    }
  }

 private:
  const std::vector<Descriptor>& all_;
  const VocabularyOptions& options_;
  std::vector<Vocabulary::Node>& nodes_;
};

Status VocabularyOptions::Validate() const {
  if (branching < 2 || branching > 64) {
    return InvalidArgument("VocabularyOptions.branching must lie in [2, 64]");
  }
  if (depth < 1 || depth > 10) return InvalidArgument("VocabularyOptions.depth must lie in [1, 10]");
  if (!SaneShape(static_cast<std::uint64_t>(branching), static_cast<std::uint64_t>(depth))) {
    return InvalidArgument("VocabularyOptions: branching^depth must not exceed 2^24 words");
  }
  if (max_iterations < 1) return InvalidArgument("VocabularyOptions.max_iterations must be >= 1");
  return Status::Ok();
}

Result<Vocabulary> Vocabulary::Train(const std::vector<std::vector<Descriptor>>& images,
                                     const VocabularyOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (images.size() < 2) {
    return InvalidArgument("Vocabulary::Train needs at least 2 training images (IDF weights "
                           "log(N / n_i) are all 0 for N = 1)");
  }
  if (images.size() > std::numeric_limits<std::uint32_t>::max()) {
    return InvalidArgument("Vocabulary::Train: too many training images");
  }
  std::vector<Descriptor> all;
  for (const auto& image : images) all.insert(all.end(), image.begin(), image.end());
  if (all.empty()) return InvalidArgument("Vocabulary::Train: the training images hold no descriptors");
  if (all.size() > std::numeric_limits<std::uint32_t>::max()) {
    return InvalidArgument("Vocabulary::Train: more than 2^32 descriptors");
  }

  Vocabulary vocabulary;
  vocabulary.info_ = {options.branching, options.depth, options.seed,
                      static_cast<std::uint32_t>(images.size()), all.size()};
  vocabulary.nodes_.emplace_back();  // root
  std::vector<std::uint32_t> members(all.size());
  for (size_t i = 0; i < members.size(); ++i) members[i] = static_cast<std::uint32_t>(i);
  VocabularyBuilder(all, options, vocabulary.nodes_).Build(0, members, 0);
  vocabulary.FinishWords();

  // IDF from the training images: n_i = number of images in which word i occurs.
  std::vector<std::uint32_t> images_with_word(vocabulary.num_words(), 0);
  std::vector<std::uint32_t> last_image(vocabulary.num_words(), 0);
  for (size_t i = 0; i < images.size(); ++i) {
    const auto tag = static_cast<std::uint32_t>(i + 1);
    for (const Descriptor& d : images[i]) {
      const WordId w = vocabulary.Quantize(d);
      if (last_image[w] != tag) {
        last_image[w] = tag;
        ++images_with_word[w];
      }
    }
  }
  const auto n = static_cast<double>(images.size());
  for (size_t w = 0; w < vocabulary.num_words(); ++w) {
    // Every word holds training descriptors, so n_i >= 1; guard anyway (treat as seen once).
    const double ni = std::max<double>(1.0, images_with_word[w]);
    vocabulary.idf_[w] = std::log(n / ni);
  }
  vocabulary.UpdateFingerprint();
  return vocabulary;
}

void Vocabulary::FinishWords() {
  word_nodes_.clear();
  for (size_t n = 1; n < nodes_.size(); ++n) {
    if (nodes_[n].num_children == 0) {
      nodes_[n].word = static_cast<WordId>(word_nodes_.size());
      word_nodes_.push_back(static_cast<NodeId>(n));
    } else {
      nodes_[n].word = kNoWord;
    }
  }
  idf_.assign(word_nodes_.size(), 0.0);
}

// ---- quantisation and scoring -----------------------------------------------------------

std::pair<WordId, NodeId> Vocabulary::Descend(const Descriptor& descriptor, int level) const {
  NodeId node = 0;
  NodeId at_level = 0;
  int depth_here = 0;
  while (nodes_[node].num_children > 0) {
    const Node& parent = nodes_[node];
    NodeId best = parent.first_child;
    int best_distance = std::numeric_limits<int>::max();
    for (NodeId c = parent.first_child; c < parent.first_child + parent.num_children; ++c) {
      const int distance = HammingDistance(nodes_[c].centre, descriptor);
      if (distance < best_distance) {
        best_distance = distance;
        best = c;
      }
    }
    node = best;
    if (++depth_here <= level) at_level = node;
  }
  return {nodes_[node].word, at_level};
}

WordId Vocabulary::Quantize(const Descriptor& descriptor) const {
  return Descend(descriptor, info_.depth).first;
}

BowVector Vocabulary::Transform(const std::vector<Descriptor>& descriptors) const {
  return Transform(descriptors, info_.depth, nullptr);
}

BowVector Vocabulary::Transform(const std::vector<Descriptor>& descriptors, int direct_index_level,
                                DirectIndex* direct_index) const {
  if (direct_index != nullptr) direct_index->clear();
  if (empty() || descriptors.empty()) return {};
  const int level = std::clamp(direct_index_level, 1, info_.depth);

  std::vector<WordId> words(descriptors.size());
  std::vector<std::pair<NodeId, std::uint32_t>> node_of_feature;
  if (direct_index != nullptr) node_of_feature.resize(descriptors.size());
  for (size_t i = 0; i < descriptors.size(); ++i) {
    const auto [word, node] = Descend(descriptors[i], level);
    words[i] = word;
    if (direct_index != nullptr) node_of_feature[i] = {node, static_cast<std::uint32_t>(i)};
  }

  // Term frequency times IDF; the 1/n_features of TF cancels in the L1 normalisation.
  std::sort(words.begin(), words.end());
  BowVector bow;
  double total = 0;
  for (auto it = words.begin(); it != words.end();) {
    const auto run_end = std::upper_bound(it, words.end(), *it);
    const double weight = static_cast<double>(run_end - it) * idf_[*it];
    if (weight > 0) {
      bow.emplace_back(*it, weight);
      total += weight;
    }
    it = run_end;
  }
  for (auto& entry : bow) entry.second /= total;

  if (direct_index != nullptr) {
    std::sort(node_of_feature.begin(), node_of_feature.end());
    for (const auto& [node, feature] : node_of_feature) {
      if (direct_index->empty() || direct_index->back().first != node) {
        direct_index->emplace_back(node, std::vector<std::uint32_t>{});
      }
      direct_index->back().second.push_back(feature);
    }
  }
  return bow;
}

double Vocabulary::Score(const BowVector& a, const BowVector& b) {
  double sum = 0;
  auto ia = a.begin();
  auto ib = b.begin();
  while (ia != a.end() && ib != b.end()) {
    if (ia->first < ib->first) {
      ++ia;
    } else if (ib->first < ia->first) {
      ++ib;
    } else {
      sum += std::abs(ia->second) + std::abs(ib->second) - std::abs(ia->second - ib->second);
      ++ia;
      ++ib;
    }
  }
  return std::clamp(0.5 * sum, 0.0, 1.0);
}

// ---- serialisation ----------------------------------------------------------------------

/// Encodes/decodes the binary format. Layout (little-endian):
///   magic[8] "VLMAVOC\0", u32 version, u32 branching, u32 depth, u32 num_nodes,
///   u32 num_words, u32 num_training_images, u64 num_training_descriptors, u64 seed,
///   num_nodes x {u8 centre[32], u32 first_child, u32 num_children, u32 word (~0 = none)},
///   num_words x {u32 node, f64 idf}, u32 CRC-32 of all preceding bytes.
class VocabularyCodec {
 public:
  static std::vector<std::uint8_t> Body(const Vocabulary& v) {
    ByteWriter w;
    w.Raw(kMagic);
    w.U32(kFormatVersion);
    w.U32(static_cast<std::uint32_t>(v.info_.branching));
    w.U32(static_cast<std::uint32_t>(v.info_.depth));
    w.U32(static_cast<std::uint32_t>(v.nodes_.size()));
    w.U32(static_cast<std::uint32_t>(v.word_nodes_.size()));
    w.U32(v.info_.num_training_images);
    w.U64(v.info_.num_training_descriptors);
    w.U64(v.info_.seed);
    for (const Vocabulary::Node& n : v.nodes_) {
      w.Raw(n.centre);
      w.U32(n.first_child);
      w.U32(n.num_children);
      w.U32(n.word);
    }
    for (size_t i = 0; i < v.word_nodes_.size(); ++i) {
      w.U32(v.word_nodes_[i]);
      w.F64(v.idf_[i]);
    }
    return std::move(w.bytes());
  }

  static Result<Vocabulary> Decode(std::span<const std::uint8_t> bytes) {
    if (bytes.size() < kHeaderBytes + kChecksumBytes) {
      return DataLoss("vocabulary: " + std::to_string(bytes.size()) +
                      " bytes is too short for a vocabulary (truncated?)");
    }
    if (!std::equal(kMagic.begin(), kMagic.end(), bytes.begin())) {
      return DataLoss("vocabulary: bad magic, not a vlma vocabulary");
    }
    ByteReader r(bytes.subspan(kMagic.size()));
    const std::uint32_t version = r.U32();
    if (version != kFormatVersion) {
      return DataLoss("vocabulary: unsupported format version " + std::to_string(version));
    }
    Vocabulary v;
    const std::uint32_t branching = r.U32();
    const std::uint32_t depth = r.U32();
    const std::uint32_t num_nodes = r.U32();
    const std::uint32_t num_words = r.U32();
    v.info_.num_training_images = r.U32();
    v.info_.num_training_descriptors = r.U64();
    v.info_.seed = r.U64();
    const std::uint64_t expected = kHeaderBytes + std::uint64_t{num_nodes} * kNodeBytes +
                                   std::uint64_t{num_words} * kWordBytes + kChecksumBytes;
    if (expected != bytes.size()) {
      return DataLoss("vocabulary: size " + std::to_string(bytes.size()) + " bytes, header says " +
                      std::to_string(expected) + " (truncated or trailing bytes)");
    }
    const std::span<const std::uint8_t> body = bytes.first(bytes.size() - kChecksumBytes);
    std::uint32_t stored_crc = 0;
    for (size_t i = 0; i < kChecksumBytes; ++i) {
      stored_crc |= static_cast<std::uint32_t>(bytes[body.size() + i]) << (8 * i);
    }
    if (Crc32(body) != stored_crc) return DataLoss("vocabulary: checksum mismatch (corrupt data)");
    if (!SaneShape(branching, depth)) {
      return DataLoss("vocabulary: implausible branching " + std::to_string(branching) +
                      " / depth " + std::to_string(depth));
    }
    v.info_.branching = static_cast<int>(branching);
    v.info_.depth = static_cast<int>(depth);

    v.nodes_.resize(num_nodes);
    for (Vocabulary::Node& n : v.nodes_) {
      r.Raw(n.centre);
      n.first_child = r.U32();
      n.num_children = r.U32();
      n.word = r.U32();
    }
    v.word_nodes_.resize(num_words);
    v.idf_.resize(num_words);
    for (size_t i = 0; i < num_words; ++i) {
      v.word_nodes_[i] = r.U32();
      v.idf_[i] = r.F64();
    }
    VLMA_RETURN_IF_ERROR(CheckTree(v));
    v.UpdateFingerprint();
    return v;
  }

 private:
  /// Every node reachable from the root through exactly one parent of lower index, depth
  /// within the header's, leaves <-> words a bijection, weights finite and >= 0.
  static Status CheckTree(const Vocabulary& v) {
    const size_t n = v.nodes_.size();
    if (n < 2) return DataLoss("vocabulary: a tree needs a root and at least one word");
    std::vector<int> level(n, -1);
    level[0] = 0;
    for (size_t i = 0; i < n; ++i) {
      const Vocabulary::Node& node = v.nodes_[i];
      const std::string where = "vocabulary: node " + std::to_string(i) + ": ";
      if (level[i] < 0) return DataLoss(where + "unreachable from the root");
      if (node.num_children == 0) {
        if (i == 0) return DataLoss(where + "the root has no children");
        if (node.word >= v.word_nodes_.size() || v.word_nodes_[node.word] != i) {
          return DataLoss(where + "leaf with an inconsistent word id");
        }
        continue;
      }
      if (node.word != Vocabulary::kNoWord) return DataLoss(where + "inner node carries a word");
      if (node.num_children > static_cast<std::uint32_t>(v.info_.branching)) {
        return DataLoss(where + "more children than the branching factor");
      }
      if (node.first_child <= i || std::uint64_t{node.first_child} + node.num_children > n) {
        return DataLoss(where + "child range out of bounds");
      }
      if (level[i] >= v.info_.depth) return DataLoss(where + "deeper than the header's depth");
      for (size_t c = node.first_child; c < node.first_child + node.num_children; ++c) {
        if (level[c] >= 0) return DataLoss(where + "shares a child with another node");
        level[c] = level[i] + 1;
      }
    }
    for (size_t w = 0; w < v.word_nodes_.size(); ++w) {
      const NodeId node = v.word_nodes_[w];
      if (node >= n || v.nodes_[node].word != w) {
        return DataLoss("vocabulary: word " + std::to_string(w) + " points at a wrong node");
      }
      if (!std::isfinite(v.idf_[w]) || v.idf_[w] < 0) {
        return DataLoss("vocabulary: word " + std::to_string(w) + " has an invalid IDF weight");
      }
    }
    return Status::Ok();
  }
};

std::vector<std::uint8_t> Vocabulary::Serialize() const {
  std::vector<std::uint8_t> bytes = VocabularyCodec::Body(*this);
  const std::uint32_t crc = Crc32(bytes);
  for (int i = 0; i < 4; ++i) bytes.push_back(static_cast<std::uint8_t>(crc >> (8 * i)));
  return bytes;
}

Result<Vocabulary> Vocabulary::Deserialize(std::span<const std::uint8_t> bytes) {
  return VocabularyCodec::Decode(bytes);
}

void Vocabulary::UpdateFingerprint() { fingerprint_ = Fnv1a64(VocabularyCodec::Body(*this)); }

}  // namespace vlma
