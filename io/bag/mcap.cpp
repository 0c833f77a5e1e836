#include "io/bag/mcap.h"

#include <lz4frame.h>
#include <zlib.h>
#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <fstream>

namespace vlma::bag {
namespace {

constexpr std::uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', 0x30, '\r', '\n'};
constexpr std::uint64_t kRecordHeader = 9;  // opcode + u64 length
constexpr std::uint64_t kFooterRecord = kRecordHeader + 20;
constexpr std::uint64_t kMaxChunkBytes = 256ull << 20;
constexpr std::uint64_t kMaxRecordBytes = 256ull << 20;

enum Op : std::uint8_t {
  kHeader = 0x01, kFooter = 0x02, kSchema = 0x03, kChannel = 0x04, kMessage = 0x05, kChunk = 0x06,
  kChunkIndex = 0x08, kStatistics = 0x0B, kDataEnd = 0x0F,
};

/// Little-endian reads from a record body with a sticky error.
class Rd {
 public:
  explicit Rd(std::span<const std::uint8_t> b) : b_(b) {}
  bool ok() const { return ok_; }
  std::size_t pos() const { return pos_; }
  std::size_t left() const { return b_.size() - pos_; }
  template <class T>
  T Int() {
    T v{};
    if (!Need(sizeof v)) return v;
    std::memcpy(&v, b_.data() + pos_, sizeof v);  // MCAP is little-endian, like every target here
    pos_ += sizeof v;
    return v;
  }
  std::string Str() {
    const auto n = Int<std::uint32_t>();
    if (!Need(n)) return {};
    std::string s(reinterpret_cast<const char*>(b_.data() + pos_), n);
    pos_ += n;
    return s;
  }
  std::span<const std::uint8_t> Bytes(std::uint64_t n) {
    if (!Need(n)) return {};
    auto s = b_.subspan(pos_, static_cast<std::size_t>(n));
    pos_ += static_cast<std::size_t>(n);
    return s;
  }
  std::span<const std::uint8_t> Rest() { return Bytes(left()); }

 private:
  bool Need(std::uint64_t n) {
    if (ok_ && n <= left()) return true;
    ok_ = false;
    return false;
  }
  std::span<const std::uint8_t> b_;
  std::size_t pos_ = 0;
  bool ok_ = true;
};

const char* OpName(std::uint8_t op) {
  switch (op) {
    case kHeader: return "Header";
    case kFooter: return "Footer";
    case kSchema: return "Schema";
    case kChannel: return "Channel";
    case kMessage: return "Message";
    case kChunk: return "Chunk";
    case kChunkIndex: return "ChunkIndex";
    case kStatistics: return "Statistics";
    case kDataEnd: return "DataEnd";
    default: return "record";
  }
}

class FileSource : public ByteSource {
 public:
  FileSource(std::ifstream in, std::uint64_t size) : in_(std::move(in)), size_(size) {}
  std::uint64_t size() const override { return size_; }
  Status ReadAt(std::uint64_t offset, std::span<std::uint8_t> out) override {
    if (offset > size_ || out.size() > size_ - offset) {
      return OutOfRange("read of " + std::to_string(out.size()) + " bytes at offset " + std::to_string(offset) +
                        " past the end of the file (" + std::to_string(size_) + " bytes)");
    }
    in_.clear();
    in_.seekg(static_cast<std::streamoff>(offset));
    in_.read(reinterpret_cast<char*>(out.data()), static_cast<std::streamsize>(out.size()));
    if (!in_ && !out.empty()) return DataLoss("read error at offset " + std::to_string(offset));
    return Status::Ok();
  }

 private:
  std::ifstream in_;
  std::uint64_t size_;
};

class MemSource : public ByteSource {
 public:
  explicit MemSource(std::span<const std::uint8_t> b) : b_(b) {}
  std::uint64_t size() const override { return b_.size(); }
  Status ReadAt(std::uint64_t offset, std::span<std::uint8_t> out) override {
    if (offset > b_.size() || out.size() > b_.size() - offset) return OutOfRange("read past the end");
    if (!out.empty()) std::memcpy(out.data(), b_.data() + offset, out.size());
    return Status::Ok();
  }

 private:
  std::span<const std::uint8_t> b_;
};

Status Decompress(const std::string& compression, std::span<const std::uint8_t> in, std::vector<std::uint8_t>& out) {
  if (compression.empty()) {
    if (in.size() != out.size()) return InvalidArgument("uncompressed chunk size mismatch");
    std::copy(in.begin(), in.end(), out.begin());
    return Status::Ok();
  }
  if (compression == "zstd") {
    const std::size_t n = ZSTD_decompress(out.data(), out.size(), in.data(), in.size());
    if (ZSTD_isError(n)) return InvalidArgument(std::string("zstd: ") + ZSTD_getErrorName(n));
    if (n != out.size()) return InvalidArgument("zstd chunk decompressed to " + std::to_string(n) + " bytes, expected " +
                                                std::to_string(out.size()));
    return Status::Ok();
  }
  if (compression == "lz4") {
    LZ4F_dctx* ctx = nullptr;
    if (LZ4F_isError(LZ4F_createDecompressionContext(&ctx, LZ4F_VERSION))) return Internal("lz4: no context");
    std::size_t done_in = 0, done_out = 0;
    Status st;
    while (done_in < in.size()) {
      std::size_t src = in.size() - done_in, dst = out.size() - done_out;
      const std::size_t r = LZ4F_decompress(ctx, out.data() + done_out, &dst, in.data() + done_in, &src, nullptr);
      if (LZ4F_isError(r)) {
        st = InvalidArgument(std::string("lz4: ") + LZ4F_getErrorName(r));
        break;
      }
      done_in += src;
      done_out += dst;
      if (r == 0) break;  // frame complete
      if (src == 0 && dst == 0) {
        st = InvalidArgument("lz4: chunk larger than its uncompressed_size");
        break;
      }
    }
    LZ4F_freeDecompressionContext(ctx);
    VLMA_RETURN_IF_ERROR(st);
    if (done_out != out.size()) {
      return InvalidArgument("lz4 chunk decompressed to " + std::to_string(done_out) + " bytes, expected " +
                             std::to_string(out.size()));
    }
    return Status::Ok();
  }
  return InvalidArgument("unsupported chunk compression '" + compression + "' (lz4, zstd or none)");
}

}  // namespace

Result<std::unique_ptr<ByteSource>> OpenFileSource(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + path + "'");
  in.seekg(0, std::ios::end);
  const auto size = static_cast<std::uint64_t>(in.tellg());
  return std::unique_ptr<ByteSource>(std::make_unique<FileSource>(std::move(in), size));
}

std::unique_ptr<ByteSource> MemorySource(std::span<const std::uint8_t> bytes) { return std::make_unique<MemSource>(bytes); }

void McapReader::NoteCompression(const std::string& compression) {
  const std::string name = compression.empty() ? "none" : compression;
  if (compression_.find(name) == std::string::npos) compression_ += (compression_.empty() ? "" : "+") + name;
}

std::string McapReader::At(std::uint64_t offset) const { return name_ + ": offset " + std::to_string(offset) + ": "; }

Result<std::unique_ptr<McapReader>> McapReader::Open(std::unique_ptr<ByteSource> source, std::string name) {
  std::unique_ptr<McapReader> r(new McapReader(std::move(source), std::move(name)));
  std::uint8_t magic[8];
  if (r->src_->size() < 8 || !r->src_->ReadAt(0, magic).ok() || std::memcmp(magic, kMagic, 8) != 0) {
    return InvalidArgument(r->name_ + ": not an MCAP file (no MCAP magic)");
  }
  VLMA_RETURN_IF_ERROR(r->ReadSummary());
  return r;
}

Status McapReader::ReadSummary() {
  const std::uint64_t size = src_->size();
  std::uint8_t tail[kFooterRecord + 8];
  if (size < 8 + kFooterRecord + 8 || !src_->ReadAt(size - sizeof tail, tail).ok() ||
      std::memcmp(tail + kFooterRecord, kMagic, 8) != 0 || tail[0] != kFooter) {
    return InvalidArgument(name_ + ": truncated MCAP file: " + std::to_string(size) +
                           " bytes and no footer at its end (was the recording cut off?)");
  }
  Rd f(std::span<const std::uint8_t>(tail + kRecordHeader, 20));
  const auto summary_start = f.Int<std::uint64_t>();
  const std::uint64_t footer_at = size - sizeof tail;
  data_end_ = summary_start != 0 && summary_start <= footer_at ? summary_start : footer_at;
  if (summary_start == 0 || summary_start > footer_at) return Status::Ok();  // no summary: linear scans
  if (footer_at - summary_start > kMaxRecordBytes) return InvalidArgument(At(summary_start) + "summary section too large");
  std::vector<std::uint8_t> summary(static_cast<std::size_t>(footer_at - summary_start));
  VLMA_RETURN_IF_ERROR(src_->ReadAt(summary_start, summary));
  return Records(summary, summary_start, false, nullptr, nullptr);
}

Status McapReader::Record(std::uint8_t op, std::span<const std::uint8_t> body, std::uint64_t offset, bool in_chunk,
                          const std::function<bool(const McapChannel&)>* wanted, const Visitor* visit) {
  Rd r(body);
  const std::string bad = At(offset) + "malformed " + OpName(op) + " record";
  switch (op) {
    case kSchema: {
      const auto id = r.Int<std::uint16_t>();
      std::string schema = r.Str(), encoding = r.Str();
      if (!r.ok()) return InvalidArgument(bad);
      schemas_[id] = {std::move(schema), std::move(encoding)};
      return Status::Ok();
    }
    case kChannel: {
      McapChannel c;
      c.id = r.Int<std::uint16_t>();
      c.schema_id = r.Int<std::uint16_t>();
      c.topic = r.Str();
      c.message_encoding = r.Str();
      if (!r.ok()) return InvalidArgument(bad);
      if (auto s = schemas_.find(c.schema_id); s != schemas_.end()) {
        c.schema_name = s->second.first;
        c.schema_encoding = s->second.second;
      }
      channels_[c.id] = std::move(c);
      return Status::Ok();
    }
    case kMessage: {
      if (!visit) return Status::Ok();
      McapMessage m;
      m.channel_id = r.Int<std::uint16_t>();
      m.sequence = r.Int<std::uint32_t>();
      m.log_time = r.Int<std::uint64_t>();
      m.publish_time = r.Int<std::uint64_t>();
      m.data = r.Rest();
      if (!r.ok()) return InvalidArgument(bad);
      const auto c = channels_.find(m.channel_id);
      if (c == channels_.end()) {
        return InvalidArgument(At(offset) + "message on channel " + std::to_string(m.channel_id) +
                               " before any Channel record of that id");
      }
      if (!(*wanted)(c->second)) return Status::Ok();
      m.offset = offset;
      m.index = visited_++;
      return (*visit)(m);
    }
    case kChunk: {
      if (in_chunk) return InvalidArgument(At(offset) + "chunk inside a chunk");
      if (!visit) return Status::Ok();
      return Chunk(body, offset, *wanted, *visit);
    }
    case kChunkIndex: {
      if (in_chunk) return Status::Ok();
      ChunkIndex ci;
      r.Int<std::uint64_t>();
      r.Int<std::uint64_t>();
      ci.chunk_start_offset = r.Int<std::uint64_t>();
      ci.chunk_length = r.Int<std::uint64_t>();
      const auto map_bytes = r.Int<std::uint32_t>();
      Rd m(r.Bytes(map_bytes));
      while (r.ok() && m.ok() && m.left() >= 10) {
        ci.channels.push_back(m.Int<std::uint16_t>());
        m.Int<std::uint64_t>();
      }
      r.Int<std::uint64_t>();
      const std::string compression = r.Str();
      if (!r.ok() || m.left() != 0) return InvalidArgument(bad);
      NoteCompression(compression);
      chunk_indexes_.push_back(std::move(ci));
      return Status::Ok();
    }
    case kStatistics: {
      r.Int<std::uint64_t>();
      r.Int<std::uint16_t>();
      for (int i = 0; i < 4; ++i) r.Int<std::uint32_t>();
      r.Int<std::uint64_t>();
      r.Int<std::uint64_t>();
      Rd m(r.Bytes(r.Int<std::uint32_t>()));
      while (r.ok() && m.ok() && m.left() >= 10) {
        const auto id = m.Int<std::uint16_t>();
        statistics_counts_[id] = m.Int<std::uint64_t>();
      }
      if (!r.ok() || m.left() != 0) return InvalidArgument(bad);
      return Status::Ok();
    }
    default: return Status::Ok();  // Header, indexes, attachments, metadata, summary offsets
  }
}

Status McapReader::Records(std::span<const std::uint8_t> bytes, std::uint64_t base, bool in_chunk,
                           const std::function<bool(const McapChannel&)>* wanted, const Visitor* visit) {
  for (std::size_t pos = 0; pos < bytes.size();) {
    if (bytes.size() - pos < kRecordHeader) {
      return InvalidArgument(At(base + pos) + "truncated record header (" + std::to_string(bytes.size() - pos) +
                             " bytes left)");
    }
    const std::uint8_t op = bytes[pos];
    std::uint64_t len;
    std::memcpy(&len, bytes.data() + pos + 1, 8);
    if (len > bytes.size() - pos - kRecordHeader) {
      return InvalidArgument(At(base + pos) + OpName(op) + " record of " + std::to_string(len) +
                             " bytes runs past the end of its " + (in_chunk ? "chunk" : "section"));
    }
    const auto body = bytes.subspan(pos + kRecordHeader, static_cast<std::size_t>(len));
    VLMA_RETURN_IF_ERROR(Record(op, body, base + pos, in_chunk, wanted, visit));
    pos += kRecordHeader + static_cast<std::size_t>(len);
  }
  return Status::Ok();
}

Status McapReader::Chunk(std::span<const std::uint8_t> body, std::uint64_t offset,
                         const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit) {
  Rd r(body);
  r.Int<std::uint64_t>();
  r.Int<std::uint64_t>();
  const auto uncompressed_size = r.Int<std::uint64_t>();
  const auto crc = r.Int<std::uint32_t>();
  const std::string compression = r.Str();
  const auto records_len = r.Int<std::uint64_t>();
  const auto records = r.Bytes(records_len);
  if (!r.ok()) return InvalidArgument(At(offset) + "malformed Chunk record");
  NoteCompression(compression);
  if (uncompressed_size > kMaxChunkBytes) {
    return InvalidArgument(At(offset) + "chunk of " + std::to_string(uncompressed_size) +
                           " uncompressed bytes (at most 256 MiB)");
  }
  std::vector<std::uint8_t> plain(static_cast<std::size_t>(uncompressed_size));
  if (Status st = Decompress(compression, records, plain); !st.ok()) return InvalidArgument(At(offset) + st.message());
  if (crc != 0) {
    const auto actual = static_cast<std::uint32_t>(crc32(0L, plain.data(), static_cast<uInt>(plain.size())));
    if (actual != crc) return InvalidArgument(At(offset) + "chunk CRC mismatch (corrupt data)");
  }
  return Records(plain, offset, true, &wanted, &visit);
}

Status McapReader::Indexed(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit) {
  std::vector<ChunkIndex> order = chunk_indexes_;
  std::sort(order.begin(), order.end(), [](const auto& a, const auto& b) { return a.chunk_start_offset < b.chunk_start_offset; });
  std::vector<std::uint8_t> buf;
  for (const ChunkIndex& ci : order) {
    const bool any = channels_.empty() || std::any_of(ci.channels.begin(), ci.channels.end(), [&](std::uint16_t id) {
                       const auto c = channels_.find(id);
                       return c == channels_.end() || wanted(c->second);
                     });
    if (!any) continue;
    if (ci.chunk_length < kRecordHeader || ci.chunk_length > kMaxChunkBytes + 4096 ||
        ci.chunk_start_offset + ci.chunk_length > data_end_) {
      return InvalidArgument(At(ci.chunk_start_offset) + "chunk index points outside the data section");
    }
    buf.resize(static_cast<std::size_t>(ci.chunk_length));
    VLMA_RETURN_IF_ERROR(src_->ReadAt(ci.chunk_start_offset, buf));
    if (buf[0] != kChunk) return InvalidArgument(At(ci.chunk_start_offset) + "chunk index does not point at a Chunk");
    VLMA_RETURN_IF_ERROR(Records(buf, ci.chunk_start_offset, false, &wanted, &visit));
  }
  return Status::Ok();
}

Status McapReader::Linear(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit) {
  std::vector<std::uint8_t> buf;
  std::uint8_t head[kRecordHeader];
  for (std::uint64_t pos = 8; pos < data_end_;) {
    if (data_end_ - pos < kRecordHeader) return InvalidArgument(At(pos) + "truncated record header");
    VLMA_RETURN_IF_ERROR(src_->ReadAt(pos, head));
    std::uint64_t len;
    std::memcpy(&len, head + 1, 8);
    const std::uint8_t op = head[0];
    if (op == kDataEnd || op == kFooter) break;
    if (len > data_end_ - pos - kRecordHeader) {
      return InvalidArgument(At(pos) + OpName(op) + " record of " + std::to_string(len) + " bytes, but only " +
                             std::to_string(data_end_ - pos - kRecordHeader) + " are left in the data section (truncated file?)");
    }
    if (op == kSchema || op == kChannel || op == kMessage || op == kChunk) {
      if (len > kMaxRecordBytes + 4096) return InvalidArgument(At(pos) + OpName(op) + " record too large");
      buf.resize(static_cast<std::size_t>(len));
      VLMA_RETURN_IF_ERROR(src_->ReadAt(pos + kRecordHeader, buf));
      VLMA_RETURN_IF_ERROR(Record(op, buf, pos, false, &wanted, &visit));
    }
    pos += kRecordHeader + len;
  }
  return Status::Ok();
}

Status McapReader::ReadMessages(const std::function<bool(const McapChannel&)>& wanted, const Visitor& visit) {
  visited_ = 0;
  return indexed() ? Indexed(wanted, visit) : Linear(wanted, visit);
}

}  // namespace vlma::bag
