// ROS 2 bags: MCAP files and rosbag2 SQLite (.db3) bags, CDR payloads (io/bag/cdr.h).
#include <sqlite3.h>

#include <algorithm>
#include <map>

#include "io/bag/cdr.h"
#include "io/bag/mcap.h"
#include "io/bag/readers.h"
#include "io/yaml.h"

namespace vlma::bag {
namespace {

/// A CDR message: bytes plus where they came from.
class CdrMessage : public BagMessage {
 public:
  CdrMessage(const std::string& topic, const std::string& type, TimeNs log_time, std::span<const std::uint8_t> data,
             std::string where)
      : topic_(topic), type_(type), log_time_(log_time), data_(data), where_(std::move(where)) {}
  const std::string& topic() const override { return topic_; }
  const std::string& type() const override { return type_; }
  TimeNs log_time() const override { return log_time_; }
  std::size_t size() const override { return data_.size(); }
  std::string where() const override { return where_; }
  Status Decode(Image& out) const override { return Checked("sensor_msgs/Image", DecodeCdr(data_, out)); }
  Status Decode(CompressedImage& out) const override {
    return Checked("sensor_msgs/CompressedImage", DecodeCdr(data_, out));
  }
  Status Decode(PointCloud2& out) const override { return Checked("sensor_msgs/PointCloud2", DecodeCdr(data_, out)); }
  Status Decode(CameraInfo& out) const override { return Checked("sensor_msgs/CameraInfo", DecodeCdr(data_, out)); }
  Status Decode(StampedPose& out) const override { return Checked(type_, DecodeCdr(data_, type_, out)); }
  Status Decode(std::vector<StampedPose>& out) const override {
    return Checked("tf2_msgs/TFMessage", DecodeCdr(data_, out));
  }

 private:
  Status Checked(const std::string& want, Status st) const {
    if (type_ != want) return InvalidArgument(topic_ + ": " + where_ + " is " + type_ + ", not " + want);
    if (!st.ok()) return InvalidArgument(topic_ + ": " + where_ + ": " + st.message());
    return st;
  }
  const std::string& topic_;
  const std::string& type_;
  TimeNs log_time_;
  std::span<const std::uint8_t> data_;
  std::string where_;
};

// ------------------------------------------------------------------ MCAP

class McapBag : public BagReader {
 public:
  McapBag(std::filesystem::path path, std::unique_ptr<McapReader> r) : path_(std::move(path)), r_(std::move(r)) {}
  std::string format() const override {
    return std::string("MCAP (") + (r_->indexed() ? "indexed" : "no chunk index: linear scan") +
           (r_->compression().empty() ? "" : ", " + r_->compression() + " chunks") + ")";
  }
  const std::filesystem::path& path() const override { return path_; }

  Result<std::vector<TopicInfo>> Topics() override {
    std::map<std::uint16_t, TopicInfo> per_channel;
    auto note = [&](const McapChannel& c) -> TopicInfo& {
      TopicInfo& t = per_channel[c.id];
      t.name = c.topic;
      t.type = NormalizeType(c.schema_name);
      return t;
    };
    VLMA_RETURN_IF_ERROR(r_->ReadMessages([](const McapChannel&) { return true; }, [&](const McapMessage& m) {
      TopicInfo& t = note(r_->channels().at(m.channel_id));
      const auto time = static_cast<TimeNs>(m.log_time);
      t.first = t.count == 0 ? time : std::min(t.first, time);
      t.last = t.count == 0 ? time : std::max(t.last, time);
      ++t.count;
      t.bytes += m.data.size();
      return Status::Ok();
    }));
    for (const auto& [id, c] : r_->channels()) note(c);
    return Merge(per_channel);
  }

  Status Read(const std::set<std::string>& topics, const MessageVisitor& visit) override {
    auto wanted = [&](const McapChannel& c) { return topics.empty() || topics.count(c.topic) > 0; };
    std::string type;
    return r_->ReadMessages(wanted, [&](const McapMessage& m) {
      const McapChannel& c = r_->channels().at(m.channel_id);
      if (c.message_encoding != "cdr") {
        return InvalidArgument(path_.string() + ": topic " + c.topic + " is '" + c.message_encoding +
                               "' encoded; vlma reads ROS 2 (cdr) MCAP files");
      }
      type = NormalizeType(c.schema_name);
      const CdrMessage msg(c.topic, type, static_cast<TimeNs>(m.log_time), m.data,
                           "message " + std::to_string(m.index) + " (record at file offset " + std::to_string(m.offset) + ")");
      return visit(msg);
    });
  }

 private:
  static std::vector<TopicInfo> Merge(const std::map<std::uint16_t, TopicInfo>& per_channel) {
    std::map<std::string, TopicInfo> by_name;
    for (const auto& [id, t] : per_channel) MergeTopicInfo(by_name[t.name], t);
    std::vector<TopicInfo> out;
    for (auto& [name, t] : by_name) out.push_back(std::move(t));
    return out;
  }

  std::filesystem::path path_;
  std::unique_ptr<McapReader> r_;
};

// ------------------------------------------------------------------ rosbag2 SQLite

class Db3Bag : public BagReader {
 public:
  Db3Bag(std::filesystem::path path, sqlite3* db) : path_(std::move(path)), db_(db) {}
  ~Db3Bag() override { sqlite3_close(db_); }
  std::string format() const override { return "rosbag2 SQLite (.db3)"; }
  const std::filesystem::path& path() const override { return path_; }

  Status LoadTopics() {
    sqlite3_stmt* st = nullptr;
    if (sqlite3_prepare_v2(db_, "SELECT id, name, type, serialization_format FROM topics", -1, &st, nullptr) != SQLITE_OK) {
      return Error("is not a rosbag2 database (no topics table)");
    }
    int rc;
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
      Topic t;
      t.name = Text(st, 1);
      t.type = NormalizeType(Text(st, 2));
      t.serialization = Text(st, 3);
      topics_[sqlite3_column_int64(st, 0)] = std::move(t);
    }
    sqlite3_finalize(st);
    if (rc != SQLITE_DONE) return Error("cannot read its topics table");
    return Status::Ok();
  }

  Result<std::vector<TopicInfo>> Topics() override {
    std::map<std::string, TopicInfo> by_name;
    for (const auto& [id, t] : topics_) {
      by_name[t.name].name = t.name;
      by_name[t.name].type = t.type;
    }
    sqlite3_stmt* st = nullptr;
    if (sqlite3_prepare_v2(db_, "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp), SUM(LENGTH(data)) "
                                "FROM messages GROUP BY topic_id", -1, &st, nullptr) != SQLITE_OK) {
      return Error("has no messages table");
    }
    int rc;
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
      const auto t = topics_.find(sqlite3_column_int64(st, 0));
      if (t == topics_.end()) continue;
      TopicInfo& info = by_name[t->second.name];
      info.count += static_cast<std::uint64_t>(sqlite3_column_int64(st, 1));
      info.first = sqlite3_column_int64(st, 2);
      info.last = sqlite3_column_int64(st, 3);
      info.bytes += static_cast<std::uint64_t>(sqlite3_column_int64(st, 4));
    }
    sqlite3_finalize(st);
    if (rc != SQLITE_DONE) return Error(std::string("cannot count its messages: ") + sqlite3_errmsg(db_));
    std::vector<TopicInfo> out;
    for (auto& [n, t] : by_name) out.push_back(std::move(t));
    return out;
  }

  Status Read(const std::set<std::string>& topics, const MessageVisitor& visit) override {
    sqlite3_stmt* st = nullptr;
    if (sqlite3_prepare_v2(db_, "SELECT id, topic_id, timestamp, data FROM messages ORDER BY timestamp, id", -1, &st,
                           nullptr) != SQLITE_OK) {
      return Error("has no messages table");
    }
    Status result;
    int rc;
    std::uint64_t index = 0;
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
      const auto t = topics_.find(sqlite3_column_int64(st, 1));
      if (t == topics_.end() || (!topics.empty() && !topics.count(t->second.name))) continue;
      if (t->second.serialization != "cdr") {
        result = Error("topic " + t->second.name + " is '" + t->second.serialization + "' serialized; vlma reads cdr");
        break;
      }
      const auto* data = static_cast<const std::uint8_t*>(sqlite3_column_blob(st, 3));
      const auto size = static_cast<std::size_t>(sqlite3_column_bytes(st, 3));
      const CdrMessage msg(t->second.name, t->second.type, sqlite3_column_int64(st, 2),
                           std::span<const std::uint8_t>(data, data ? size : 0),
                           "message " + std::to_string(index++) + " (row id " + std::to_string(sqlite3_column_int64(st, 0)) + ")");
      result = visit(msg);
      if (!result.ok()) break;
    }
    if (result.ok() && rc != SQLITE_DONE) result = Error(std::string("cannot read its messages: ") + sqlite3_errmsg(db_));
    sqlite3_finalize(st);
    return result;
  }

 private:
  struct Topic {
    std::string name, type, serialization;
  };
  static std::string Text(sqlite3_stmt* st, int col) {
    const unsigned char* s = sqlite3_column_text(st, col);
    return s ? reinterpret_cast<const char*>(s) : "";
  }
  Status Error(const std::string& what) const { return InvalidArgument(path_.string() + " " + what); }

  std::filesystem::path path_;
  sqlite3* db_;
  std::map<std::int64_t, Topic> topics_;
};

}  // namespace

Result<std::unique_ptr<BagReader>> OpenMcap(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(auto src, OpenFileSource(path.string()));
  VLMA_ASSIGN_OR_RETURN(auto r, McapReader::Open(std::move(src), path.string()));
  return std::unique_ptr<BagReader>(std::make_unique<McapBag>(path, std::move(r)));
}

Result<std::unique_ptr<BagReader>> OpenDb3(const std::filesystem::path& path) {
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr);
  if (rc != SQLITE_OK) {
    const std::string why = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return InvalidArgument("cannot open " + path.string() + " as SQLite: " + why);
  }
  auto bag = std::make_unique<Db3Bag>(path, db);
  VLMA_RETURN_IF_ERROR(bag->LoadTopics());
  return std::unique_ptr<BagReader>(std::move(bag));
}

Result<std::filesystem::path> Rosbag2File(const std::filesystem::path& dir) {
  const std::filesystem::path meta = dir / "metadata.yaml";
  VLMA_ASSIGN_OR_RETURN(const YamlNode root, ReadYamlFile(meta.string()));
  const YamlNode* info = root.Find("rosbag2_bagfile_information");
  if (!info || !info->IsMap()) return InvalidArgument(meta.string() + ": no rosbag2_bagfile_information");
  if (const YamlNode* c = info->Find("compression_format"); c && c->IsScalar() && !c->scalar.empty()) {
    return InvalidArgument(meta.string() + ":" + std::to_string(c->line) + ": field 'compression_format': '" +
                           c->scalar + "' compressed rosbag2 bags are not supported; decompress it first (ros2 bag convert)");
  }
  const YamlNode* files = info->Find("relative_file_paths");
  if (!files || !files->IsSequence() || files->items.size() != 1 || !files->items[0].IsScalar()) {
    return InvalidArgument(meta.string() + ": field 'relative_file_paths': vlma reads rosbag2 bags of one file; pass "
                                           "the files of a split bag one by one");
  }
  const std::filesystem::path file = std::filesystem::path(files->items[0].scalar).filename();
  if (file.empty() || !std::filesystem::exists(dir / file)) {
    return NotFound(meta.string() + ": its file '" + files->items[0].scalar + "' is missing");
  }
  return dir / file;
}

}  // namespace vlma::bag
