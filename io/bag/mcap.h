#pragma once
/// A small MCAP reader (https://mcap.dev/spec, version 0): the records vlma needs --
/// Header, Schema, Channel, Message, Chunk (none / lz4 frame / zstd, CRC-checked),
/// ChunkIndex, Statistics, Footer -- and the rest skipped by their length. Reads through
/// the summary's chunk indexes when the file has them (chunks without a wanted channel are
/// not even decompressed), else by a linear scan of the data section (unindexed, or
/// unfinished files). Every length is checked against the bytes it claims to hold; a chunk
/// may decompress to at most 256 MiB. Errors name the record's opcode and file offset.
/// Thread safety: single-threaded.

#include <cstdint>
#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "core/status.h"

namespace vlma::bag {

struct McapChannel {
  std::uint16_t id = 0, schema_id = 0;
  std::string topic, message_encoding;
  std::string schema_name, schema_encoding;  ///< from its Schema record (empty when 0)
};

struct McapMessage {
  std::uint16_t channel_id = 0;
  std::uint32_t sequence = 0;
  std::uint64_t log_time = 0, publish_time = 0;  ///< ns
  std::span<const std::uint8_t> data;
  std::uint64_t offset = 0;  ///< file offset of the record (of its chunk's record, + in-chunk offset)
  std::uint64_t index = 0;   ///< 0-based count of messages visited
};

/// Random-access bytes: a file, or memory (fuzzing, tests).
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  virtual std::uint64_t size() const = 0;
  /// Reads exactly out.size() bytes at `offset`; OUT_OF_RANGE past the end.
  virtual Status ReadAt(std::uint64_t offset, std::span<std::uint8_t> out) = 0;
};
Result<std::unique_ptr<ByteSource>> OpenFileSource(const std::string& path);
std::unique_ptr<ByteSource> MemorySource(std::span<const std::uint8_t> bytes);

class McapReader {
 public:
  /// Checks the magic and reads the summary (if the footer and summary are sound).
  static Result<std::unique_ptr<McapReader>> Open(std::unique_ptr<ByteSource> source, std::string name);

  bool indexed() const { return !chunk_indexes_.empty(); }
  /// "zstd", "lz4", "none" or a mix ("lz4+zstd"); "unchunked" without chunks; "" unknown.
  const std::string& compression() const { return compression_; }
  /// Channels known so far (all of them after Open for an indexed file, else after a scan).
  const std::map<std::uint16_t, McapChannel>& channels() const { return channels_; }
  /// Message counts per channel from the Statistics record (empty when absent).
  const std::map<std::uint16_t, std::uint64_t>& statistics_counts() const { return statistics_counts_; }

  /// Visits every message of `wanted` channels (all when `want_all`) in file order; the
  /// visitor sees channels() filled up to that message. `wanted` is re-read at every chunk,
  /// so a visitor may add channels as Channel records appear (linear scans).
  using Visitor = std::function<Status(const McapMessage&)>;
  Status ReadMessages(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit);

 private:
  struct ChunkIndex {
    std::uint64_t chunk_start_offset = 0, chunk_length = 0;
    std::vector<std::uint16_t> channels;
  };
  McapReader(std::unique_ptr<ByteSource> source, std::string name) : src_(std::move(source)), name_(std::move(name)) {}
  Status ReadSummary();
  Status Linear(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit);
  Status Indexed(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit);
  /// Parses records in `bytes` (a chunk's content or a summary section); base: file offset.
  Status Records(std::span<const std::uint8_t> bytes, std::uint64_t base, bool in_chunk,
                 const std::function<bool(const McapChannel&)>* wanted, const Visitor* visit);
  Status Chunk(std::span<const std::uint8_t> body, std::uint64_t offset,
               const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit);
  Status Record(std::uint8_t op, std::span<const std::uint8_t> body, std::uint64_t offset, bool in_chunk,
                const std::function<bool(const McapChannel&)>* wanted, const Visitor* visit);
  std::string At(std::uint64_t offset) const;
  void NoteCompression(const std::string& compression);

  std::unique_ptr<ByteSource> src_;
  std::string name_;
  std::map<std::uint16_t, std::pair<std::string, std::string>> schemas_;  ///< id -> name, encoding
  std::map<std::uint16_t, McapChannel> channels_;
  std::map<std::uint16_t, std::uint64_t> statistics_counts_;
  std::vector<ChunkIndex> chunk_indexes_;
  std::string compression_;
  std::uint64_t data_end_ = 0;  ///< end of the data section (summary start or footer)
  std::uint64_t visited_ = 0;
};

}  // namespace vlma::bag
