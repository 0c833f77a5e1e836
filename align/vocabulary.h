#pragma once
/// Hierarchical k-median vocabulary tree over 256-bit binary descriptors (the bag-of-words
/// model of Galvez-Lopez & Tardos' DBoW2, written afresh): branching k, depth L, at most k^L
/// leaf words. Each node's children are the k-median clustering (k-means++ seeding, Hamming
/// distance, bitwise majority-vote centres) of the training descriptors that reached it.
/// Words carry IDF weights log(N / n_i) from the N training images (n_i = number of those
/// images containing word i). Images become sparse TF-IDF vectors, L1-normalised, compared
/// with DBoW2's L1 score.
///
/// BoW vectors are only comparable when made by the same vocabulary; fingerprint() tells
/// vocabularies apart (an archive stores it next to every vector).
///
/// Thread safety: a Vocabulary is immutable after Train/Deserialize; all const methods may
/// run concurrently. Value type (copyable, movable).

#include <cstdint>
#include <span>
#include <utility>
#include <vector>

#include "align/features.h"
#include "core/status.h"

namespace vlma {

using WordId = std::uint32_t;  ///< leaf index in [0, num_words())
using NodeId = std::uint32_t;  ///< tree node index in [0, num_nodes()); 0 is the root

/// Sparse bag-of-words vector: (word, weight) pairs sorted by word, words unique, weights
/// > 0 and summing to 1 (L1-normalised TF-IDF). Empty for an image without features.
using BowVector = std::vector<std::pair<WordId, double>>;

/// Direct index: (node, indices of the features quantised below it) sorted by node, indices
/// ascending. Features that share a node are the candidates for matching (DBoW2's
/// FeatureVector), which avoids an all-pairs search.
using DirectIndex = std::vector<std::pair<NodeId, std::vector<std::uint32_t>>>;

struct VocabularyOptions {
  int branching = 9;             ///< k: children per node, in [2, 64]
  int depth = 3;                 ///< L: levels below the root, in [1, 10]; k^L <= 2^24
  std::uint64_t seed = 1;        ///< k-means++ seeding; same seed + data => same tree
  int max_iterations = 25;       ///< k-median assignment/update rounds per node, >= 1

  Status Validate() const;
};

/// What training saw and produced (diagnostics; also serialised).
struct VocabularyInfo {
  int branching = 0;
  int depth = 0;
  std::uint64_t seed = 0;
  std::uint32_t num_training_images = 0;
  std::uint64_t num_training_descriptors = 0;
};

class Vocabulary {
 public:
  /// An empty vocabulary: Transform() gives empty vectors. Use Train or Deserialize.
  Vocabulary() = default;

  /// Trains the tree on all descriptors of `images` (one vector per training image) and sets
  /// IDF weights from the same images. INVALID_ARGUMENT for bad options, no images or no
  /// descriptors at all. Deterministic for given descriptors and options.
  static Result<Vocabulary> Train(const std::vector<std::vector<Descriptor>>& images,
                                  const VocabularyOptions& options = {});

  bool empty() const { return nodes_.empty(); }
  size_t num_words() const { return word_nodes_.size(); }
  size_t num_nodes() const { return nodes_.size(); }
  const VocabularyInfo& info() const { return info_; }
  /// 64-bit FNV-1a hash of the tree and weights; equal vocabularies have equal fingerprints.
  std::uint64_t fingerprint() const { return fingerprint_; }
  /// IDF weight of a word (natural log); 0 for an out-of-range id.
  double idf(WordId word) const { return word < idf_.size() ? idf_[word] : 0.0; }

  /// Leaf word of one descriptor (greedy descent, nearest child by Hamming distance, ties to
  /// the lower child). Precondition: !empty().
  WordId Quantize(const Descriptor& descriptor) const;

  /// TF-IDF vector of an image's descriptors.
  BowVector Transform(const std::vector<Descriptor>& descriptors) const;
  /// Same, and fills `direct_index` (if not null) with the features under each node at
  /// `direct_index_level` levels below the root (1 = the root's children, depth() = the
  /// words; a leaf above that level stands for itself). Values outside [1, depth] are clamped.
  BowVector Transform(const std::vector<Descriptor>& descriptors, int direct_index_level,
                      DirectIndex* direct_index) const;

  /// DBoW2's L1 score s = 1 - 0.5 * |a - b|_1 for L1-normalised a, b; in [0, 1], 1 for
  /// identical vectors. Computed over the common words only as
  /// 0.5 * sum (|a_i| + |b_i| - |a_i - b_i|), so an empty vector scores 0 against anything.
  static double Score(const BowVector& a, const BowVector& b);

  /// Versioned little-endian binary format: magic, version, header, nodes, words, CRC-32
  /// (layout in vocabulary.cpp). An empty vocabulary serialises to bytes Deserialize rejects.
  std::vector<std::uint8_t> Serialize() const;
  /// DATA_LOSS for anything that is not a complete, checksum-correct and structurally valid
  /// serialised vocabulary (wrong magic, unknown version, truncation, bad tree); never crashes.
  static Result<Vocabulary> Deserialize(std::span<const std::uint8_t> bytes);

 private:
  struct Node {
    Descriptor centre{};          ///< unused for the root
    NodeId first_child = 0;       ///< children are first_child .. first_child+num_children-1
    std::uint32_t num_children = 0;
    WordId word = kNoWord;        ///< leaf's word, kNoWord for internal nodes
  };
  static constexpr WordId kNoWord = 0xFFFFFFFFu;

  friend class VocabularyBuilder;
  friend class VocabularyCodec;

  /// Descends to a leaf; also returns the node passed at `level` (clamped as above).
  std::pair<WordId, NodeId> Descend(const Descriptor& descriptor, int level) const;
  void FinishWords();  ///< numbers leaves, sizes idf_, computes nothing else
  void UpdateFingerprint();

  VocabularyInfo info_;
  std::vector<Node> nodes_;
  std::vector<NodeId> word_nodes_;  ///< word -> its leaf node
  std::vector<double> idf_;         ///< word -> IDF weight
  std::uint64_t fingerprint_ = 0;
};

}  // namespace vlma
