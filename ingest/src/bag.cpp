#include "bag.hpp"

#include <sqlite3.h>
#include <yaml-cpp/yaml.h>
#include <zstd.h>

#include <algorithm>
#include <map>

#include "mcap_reader.hpp"

namespace pmp::ingest::bag {

namespace fs = std::filesystem;

namespace {

bool has_ext(const fs::path& p, const char* ext) { return p.extension() == ext; }

/// metadata.yaml: the storage and its files (relative to the bag folder).
struct Metadata {
  std::string storage;  ///< "mcap", "sqlite3" or "" (not stated)
  std::vector<fs::path> files;
  std::string compression_format, compression_mode;
};

Result<Metadata> read_metadata(const fs::path& dir) {
  const fs::path file = dir / "metadata.yaml";
  Metadata m;
  try {
    YAML::Node root = YAML::LoadFile(file.string());
    YAML::Node info = root["rosbag2_bagfile_information"];
    if (!info || !info.IsMap())
      return make_error(StatusCode::kCorrupt,
                        file.string() + ": no 'rosbag2_bagfile_information' map");
    if (info["storage_identifier"]) m.storage = info["storage_identifier"].as<std::string>();
    if (info["relative_file_paths"])
      for (const auto& f : info["relative_file_paths"])
        m.files.push_back(dir / f.as<std::string>());
    if (info["compression_format"])
      m.compression_format = info["compression_format"].as<std::string>();
    if (info["compression_mode"]) m.compression_mode = info["compression_mode"].as<std::string>();
  } catch (const YAML::Exception& e) {
    return make_error(StatusCode::kCorrupt, file.string() + ": " + e.what());
  }
  return m;
}

std::vector<fs::path> files_with(const fs::path& dir, const char* ext) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && has_ext(e.path(), ext)) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

/// The topic's schema: the bag's definition if it has one that parses, else the built-in.
void attach_schema(Topic& t, const std::string& encoding, const std::string& text,
                   const std::string& origin) {
  if (!text.empty() && encoding == "ros2msg") {
    auto s = ros2::Schema::parse(t.type, text, origin);
    if (s.ok()) {
      t.schema = *s;
      return;
    }
    t.schema_error = s.status().message;
  } else if (!text.empty()) {
    t.schema_error = origin + ": the definition of " + t.type + " is " + encoding +
                     ", pmp decodes ros2msg definitions";
  }
  t.schema = ros2::Schema::builtin(t.type);
  if (!t.schema && t.schema_error.empty())
    t.schema_error = t.type.empty() ? origin + ": the channel has no schema, so no definition"
                                    : origin + ": the bag has no definition of " + t.type +
                                          " and pmp knows none built in";
}

class Topics {
 public:
  size_t add(Topic t) {
    auto it = by_name_.find(t.name);
    if (it != by_name_.end()) return it->second;
    by_name_[t.name] = list_.size();
    list_.push_back(std::move(t));
    return list_.size() - 1;
  }
  const std::vector<Topic>& list() const { return list_; }

 private:
  std::vector<Topic> list_;
  std::map<std::string, size_t> by_name_;
};

class McapBag final : public Bag {
 public:
  static Result<std::unique_ptr<Bag>> open(const fs::path& path, std::vector<fs::path> files) {
    std::unique_ptr<McapBag> bag(new McapBag());
    bag->path_ = path;
    for (const auto& f : files) {
      auto file = mcap::File::open(f);
      if (!file.ok()) return file.status();
      bag->size_ += (*file)->size_bytes();
      bag->files_.push_back(std::move(*file));
    }
    return std::unique_ptr<Bag>(std::move(bag));
  }

  Status scan(const std::function<Status(const Message&)>& on_message) override {
    uint64_t index = 0;
    for (uint32_t f = 0; f < files_.size(); ++f) {
      mcap::File& file = *files_[f];
      std::map<uint16_t, size_t> topic_of;  // channel id -> topic index
      auto stats = file.scan([&](const mcap::Message& m) -> Status {
        auto it = topic_of.find(m.channel);
        if (it == topic_of.end()) {
          const mcap::Channel& ch = file.channels().at(m.channel);
          Topic t;
          t.name = ch.topic;
          t.encoding = ch.message_encoding;
          std::string encoding, text;
          if (auto s = file.schemas().find(ch.schema_id); s != file.schemas().end()) {
            t.type = s->second.name;
            encoding = s->second.encoding;
            text = s->second.data;
          }
          attach_schema(t, encoding, text, file.path().string());
          it = topic_of.emplace(m.channel, topics_.add(std::move(t))).first;
        }
        Message out;
        out.topic = it->second;
        out.log_time_ns = static_cast<int64_t>(m.log_time_ns);
        out.data = m.data;
        out.ref = {f, m.where.chunk, m.where.offset, m.where.size};
        out.index = index++;
        return on_message(out);
      });
      if (!stats.ok()) return stats.status();
    }
    return OkStatus();
  }

  Result<std::span<const uint8_t>> read(const Ref& ref) override {
    if (ref.file >= files_.size())
      return make_error(StatusCode::kInternal,
                        "bag: reference to file " + std::to_string(ref.file));
    return files_[ref.file]->read({ref.a, ref.b, ref.size});
  }
  const std::vector<Topic>& topics() const override { return topics_.list(); }
  std::string storage() const override { return "mcap"; }
  std::vector<fs::path> files() const override {
    std::vector<fs::path> out;
    for (const auto& f : files_) out.push_back(f->path());
    return out;
  }
  uint64_t size_bytes() const override { return size_; }

 private:
  std::vector<std::unique_ptr<mcap::File>> files_;
  Topics topics_;
  uint64_t size_ = 0;
};

struct SqliteCloser {
  void operator()(sqlite3* db) const { sqlite3_close(db); }
};
struct StmtCloser {
  void operator()(sqlite3_stmt* s) const { sqlite3_finalize(s); }
};
using Db = std::unique_ptr<sqlite3, SqliteCloser>;
using Stmt = std::unique_ptr<sqlite3_stmt, StmtCloser>;

class SqliteBag final : public Bag {
 public:
  static Result<std::unique_ptr<Bag>> open(const fs::path& path, std::vector<fs::path> files,
                                           bool zstd_messages) {
    std::unique_ptr<SqliteBag> bag(new SqliteBag());
    bag->path_ = path;
    bag->zstd_ = zstd_messages;
    for (const auto& f : files) {
      std::error_code ec;
      if (!fs::is_regular_file(f, ec))
        return make_error(StatusCode::kNotFound, f.string() + ": no such SQLite file");
      sqlite3* raw = nullptr;
      const int rc = sqlite3_open_v2(f.c_str(), &raw, SQLITE_OPEN_READONLY, nullptr);
      Db db(raw);
      if (rc != SQLITE_OK)
        return make_error(StatusCode::kCorrupt,
                          f.string() + ": cannot open as SQLite: " + sqlite3_errstr(rc));
      bag->size_ += fs::file_size(f, ec);
      bag->dbs_.push_back(std::move(db));
      bag->paths_.push_back(f);
    }
    return std::unique_ptr<Bag>(std::move(bag));
  }

  Status scan(const std::function<Status(const Message&)>& on_message) override {
    uint64_t index = 0;
    for (uint32_t f = 0; f < dbs_.size(); ++f) {
      sqlite3* db = dbs_[f].get();
      const std::string where = paths_[f].string();
      // Definitions (rosbag2 Iron and later store them; older bags rely on the built-ins).
      std::map<std::string, std::pair<std::string, std::string>> definitions;
      if (table_exists(db, "message_definitions")) {
        auto stmt = prepare(db, where,
                            "SELECT topic_type, encoding, encoded_message_definition FROM "
                            "message_definitions");
        if (!stmt.ok()) return stmt.status();
        while (sqlite3_step(stmt->get()) == SQLITE_ROW)
          definitions[text(stmt->get(), 0)] = {text(stmt->get(), 1), text(stmt->get(), 2)};
      }
      std::map<int64_t, size_t> topic_of;
      {
        auto stmt = prepare(db, where, "SELECT id, name, type, serialization_format FROM topics");
        if (!stmt.ok()) return stmt.status();
        int rc;
        while ((rc = sqlite3_step(stmt->get())) == SQLITE_ROW) {
          Topic t;
          t.name = text(stmt->get(), 1);
          t.type = text(stmt->get(), 2);
          t.encoding = text(stmt->get(), 3);
          auto d = definitions.find(t.type);
          attach_schema(t, d == definitions.end() ? "" : d->second.first,
                        d == definitions.end() ? "" : d->second.second, where);
          topic_of[sqlite3_column_int64(stmt->get(), 0)] = topics_.add(std::move(t));
        }
        if (rc != SQLITE_DONE) return db_error(db, where, "reading the topics table");
      }
      auto stmt = prepare(db, where,
                          "SELECT id, topic_id, timestamp, data FROM messages ORDER BY "
                          "timestamp, id");
      if (!stmt.ok()) return stmt.status();
      int rc;
      while ((rc = sqlite3_step(stmt->get())) == SQLITE_ROW) {
        sqlite3_stmt* s = stmt->get();
        const int64_t topic_id = sqlite3_column_int64(s, 1);
        auto t = topic_of.find(topic_id);
        if (t == topic_of.end())
          return make_error(StatusCode::kCorrupt, where + ": message row " +
                                                      std::to_string(sqlite3_column_int64(s, 0)) +
                                                      " has topic_id " + std::to_string(topic_id) +
                                                      ", which the topics table lacks");
        Message m;
        m.topic = t->second;
        m.log_time_ns = sqlite3_column_int64(s, 2);
        const auto* blob = static_cast<const uint8_t*>(sqlite3_column_blob(s, 3));
        const size_t n = static_cast<size_t>(sqlite3_column_bytes(s, 3));
        m.data = std::span<const uint8_t>(blob, n);
        m.ref = {f, static_cast<uint64_t>(sqlite3_column_int64(s, 0)), 0, static_cast<uint32_t>(n)};
        m.index = index++;
        if (zstd_) {
          auto plain = decompress(m.data, where, m.index);
          if (!plain.ok()) return plain.status();
          m.data = *plain;
        }
        PMP_RETURN_IF_ERROR(on_message(m));
      }
      if (rc != SQLITE_DONE) return db_error(db, where, "reading the messages table");
    }
    return OkStatus();
  }

  Result<std::span<const uint8_t>> read(const Ref& ref) override {
    if (ref.file >= dbs_.size())
      return make_error(StatusCode::kInternal,
                        "bag: reference to file " + std::to_string(ref.file));
    sqlite3* db = dbs_[ref.file].get();
    const std::string where = paths_[ref.file].string();
    if (read_stmts_.size() < dbs_.size()) read_stmts_.resize(dbs_.size());
    Stmt& stmt = read_stmts_[ref.file];
    if (!stmt) {
      auto s = prepare(db, where, "SELECT data FROM messages WHERE id = ?");
      if (!s.ok()) return s.status();
      stmt = std::move(*s);
    }
    sqlite3_reset(stmt.get());
    sqlite3_bind_int64(stmt.get(), 1, static_cast<int64_t>(ref.a));
    if (sqlite3_step(stmt.get()) != SQLITE_ROW)
      return make_error(StatusCode::kCorrupt,
                        where + ": message row " + std::to_string(ref.a) + " vanished");
    const auto* blob = static_cast<const uint8_t*>(sqlite3_column_blob(stmt.get(), 0));
    buffer_.assign(blob, blob + sqlite3_column_bytes(stmt.get(), 0));
    if (zstd_) {
      auto plain = decompress(buffer_, where, ref.a);
      if (!plain.ok()) return plain.status();
      return *plain;
    }
    return std::span<const uint8_t>(buffer_);
  }
  const std::vector<Topic>& topics() const override { return topics_.list(); }
  std::string storage() const override { return "sqlite3"; }
  std::vector<fs::path> files() const override { return paths_; }
  uint64_t size_bytes() const override { return size_; }

 private:
  static bool table_exists(sqlite3* db, const char* name) {
    sqlite3_stmt* raw = nullptr;
    if (sqlite3_prepare_v2(db, "SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", -1,
                           &raw, nullptr) != SQLITE_OK)
      return false;
    Stmt s(raw);
    sqlite3_bind_text(raw, 1, name, -1, SQLITE_STATIC);
    return sqlite3_step(raw) == SQLITE_ROW;
  }
  static Result<Stmt> prepare(sqlite3* db, const std::string& where, const char* sql) {
    sqlite3_stmt* raw = nullptr;
    if (sqlite3_prepare_v2(db, sql, -1, &raw, nullptr) != SQLITE_OK)
      return make_error(StatusCode::kCorrupt,
                        where + ": not a rosbag2 SQLite file (" + sqlite3_errmsg(db) + ")");
    return Stmt(raw);
  }
  static std::string text(sqlite3_stmt* s, int col) {
    const auto* t = sqlite3_column_text(s, col);
    return t ? reinterpret_cast<const char*>(t) : "";
  }
  static Status db_error(sqlite3* db, const std::string& where, const std::string& what) {
    return make_error(StatusCode::kCorrupt, where + ": " + what + ": " + sqlite3_errmsg(db));
  }
  Result<std::span<const uint8_t>> decompress(std::span<const uint8_t> in, const std::string& where,
                                              uint64_t index) {
    const unsigned long long n = ZSTD_getFrameContentSize(in.data(), in.size());
    if (n == ZSTD_CONTENTSIZE_ERROR || n == ZSTD_CONTENTSIZE_UNKNOWN || n > (1ull << 32))
      return make_error(StatusCode::kCorrupt, where + ": message #" + std::to_string(index) +
                                                  ": not a zstd frame (compression_mode "
                                                  "message)");
    plain_.resize(n);
    const size_t got = ZSTD_decompress(plain_.data(), plain_.size(), in.data(), in.size());
    if (ZSTD_isError(got) || got != n)
      return make_error(StatusCode::kCorrupt,
                        where + ": message #" + std::to_string(index) + ": zstd: " +
                            (ZSTD_isError(got) ? ZSTD_getErrorName(got) : "short frame"));
    return std::span<const uint8_t>(plain_);
  }

  std::vector<Db> dbs_;
  std::vector<fs::path> paths_;
  std::vector<Stmt> read_stmts_;
  std::vector<uint8_t> buffer_, plain_;
  Topics topics_;
  uint64_t size_ = 0;
  bool zstd_ = false;
};

}  // namespace

bool Bag::is_bag(const fs::path& path) {
  std::error_code ec;
  if (fs::is_regular_file(path, ec)) return has_ext(path, ".mcap") || has_ext(path, ".db3");
  if (!fs::is_directory(path, ec)) return false;
  // Without metadata.yaml (a recorder that died before writing it) a folder is one bag only if
  // it holds one storage file; several are a folder of single-file bags.
  return fs::exists(path / "metadata.yaml", ec) ||
         files_with(path, ".mcap").size() + files_with(path, ".db3").size() == 1;
}

Result<std::unique_ptr<Bag>> Bag::open(const fs::path& path) {
  std::error_code ec;
  if (fs::is_regular_file(path, ec)) {
    if (has_ext(path, ".db3")) return SqliteBag::open(path, {path}, false);
    if (mcap::has_magic(path)) return McapBag::open(path, {path});
    return make_error(StatusCode::kInvalidArgument,
                      path.string() + ": neither an MCAP file nor a .db3 SQLite bag");
  }
  if (!fs::is_directory(path, ec))
    return make_error(StatusCode::kNotFound, path.string() + ": no such bag (file or folder)");
  Metadata meta;
  if (fs::exists(path / "metadata.yaml", ec)) {
    auto m = read_metadata(path);
    if (!m.ok()) return m.status();
    meta = std::move(*m);
  }
  if (meta.compression_mode == "FILE" || meta.compression_mode == "file")
    return make_error(StatusCode::kUnsupported,
                      (path / "metadata.yaml").string() + ": the bag is compressed per file (" +
                          meta.compression_format +
                          "); decompress it first (`ros2 bag decompress`, or zstd -d each file "
                          "and edit metadata.yaml)");
  const bool zstd_messages =
      (meta.compression_mode == "MESSAGE" || meta.compression_mode == "message") &&
      meta.compression_format == "zstd";
  if (!meta.compression_mode.empty() && meta.compression_mode != "NONE" &&
      meta.compression_mode != "none" && !zstd_messages)
    return make_error(StatusCode::kUnsupported, (path / "metadata.yaml").string() +
                                                    ": compression " + meta.compression_mode + "/" +
                                                    meta.compression_format);
  if (meta.files.empty()) {  // no metadata.yaml (or no list): the files in the folder
    meta.files = files_with(path, ".mcap");
    if (meta.files.empty()) meta.files = files_with(path, ".db3");
  }
  if (meta.files.empty())
    return make_error(StatusCode::kNotFound,
                      path.string() + ": a bag folder without .mcap or .db3 files");
  std::string storage = meta.storage;
  if (storage.empty()) storage = has_ext(meta.files.front(), ".db3") ? "sqlite3" : "mcap";
  for (const auto& f : meta.files)
    if (!fs::exists(f, ec))
      return make_error(StatusCode::kNotFound,
                        f.string() + ": listed in metadata.yaml but missing");
  if (storage == "sqlite3") return SqliteBag::open(path, meta.files, zstd_messages);
  if (storage == "mcap") {
    if (zstd_messages)
      return make_error(StatusCode::kUnsupported,
                        path.string() + ": per-message compression of an MCAP bag");
    return McapBag::open(path, meta.files);
  }
  return make_error(StatusCode::kUnsupported, (path / "metadata.yaml").string() +
                                                  ": storage_identifier '" + storage +
                                                  "' (pmp reads mcap and sqlite3)");
}

}  // namespace pmp::ingest::bag
