// Archive: API token records (hashes only) and the audit log of mutating calls.

#include <algorithm>
#include <limits>
#include <utility>

#include "storage/archive.h"
#include "storage/archive_impl.h"

namespace vlma {

using storage_internal::Database;
using storage_internal::NowNs;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace {

constexpr size_t kHashBytes = 32;
constexpr size_t kMaxAuditMessage = 1024;

constexpr const char* kTokenColumns =
    "SELECT id, name, role, assets, created_at, expires_at, last_used_at, revoked_at FROM tokens ";

std::vector<std::string> SplitAssets(const std::string& joined) {
  std::vector<std::string> out;
  size_t pos = 0;
  while (pos < joined.size()) {
    const size_t comma = std::min(joined.find(',', pos), joined.size());
    if (comma > pos) out.push_back(joined.substr(pos, comma - pos));
    pos = comma + 1;
  }
  return out;
}

Result<TokenRecord> ReadToken(const Statement& s) {
  TokenRecord t;
  t.id = s.Int(0);
  t.name = s.Text(1);
  const std::int64_t role = s.Int(2);
  if (role < 0 || role > static_cast<std::int64_t>(TokenRole::kAdmin)) {
    return DataLoss("token '" + t.name + "': unknown role " + std::to_string(role));
  }
  t.role = static_cast<TokenRole>(role);
  t.assets = SplitAssets(s.Text(3));
  t.created_at = s.Int(4);
  t.expires_at = s.Int(5);
  t.last_used_at = s.Int(6);
  t.revoked_at = s.Int(7);
  return t;
}

Result<std::vector<TokenRecord>> QueryTokens(Database& db, const std::string& where, std::int64_t param) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(std::string(kTokenColumns) + where));
  if (where.find('?') != std::string::npos) stmt.Bind(1, param);
  std::vector<TokenRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    VLMA_ASSIGN_OR_RETURN(TokenRecord t, ReadToken(stmt));
    out.push_back(std::move(t));
  }
}

}  // namespace

// ---------------------------------------------------------------- tokens

Result<std::int64_t> Archive::CreateToken(const NewToken& token) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(token.name, "token name"));
  if (token.hash.size() != kHashBytes) {
    return InvalidArgument("token hash must be " + std::to_string(kHashBytes) + " bytes (SHA-256), got " +
                           std::to_string(token.hash.size()));
  }
  if (token.role < TokenRole::kReader || token.role > TokenRole::kAdmin) return InvalidArgument("token role is unknown");
  if (token.expires_at < 0) return InvalidArgument("token expires_at must be >= 0 (0 = never)");
  std::vector<std::string> assets = token.assets;
  for (const std::string& a : assets) VLMA_RETURN_IF_ERROR(ValidateArchiveName(a, "token asset"));
  std::sort(assets.begin(), assets.end());
  assets.erase(std::unique(assets.begin(), assets.end()), assets.end());
  std::string joined;
  for (const std::string& a : assets) joined += (joined.empty() ? "" : ",") + a;

  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("INSERT INTO tokens (name, hash, role, assets, created_at, expires_at) "
                                                   "VALUES (?, ?, ?, ?, ?, ?)"));
  stmt.Bind(1, token.name).BindBlob(2, token.hash).Bind(3, static_cast<int>(token.role)).Bind(4, joined);
  stmt.Bind(5, NowNs()).Bind(6, token.expires_at);
  const Status s = stmt.Run();
  if (s.code() == StatusCode::kAlreadyExists) {
    return AlreadyExists("a token named '" + token.name + "' exists (revoke it first to reuse the name)");
  }
  VLMA_RETURN_IF_ERROR(s);
  return db.LastInsertRowId();
}

Result<TokenRecord> Archive::FindTokenByHash(std::span<const std::uint8_t> hash) {
  if (hash.size() != kHashBytes) return NotFound("no such token");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kTokenColumns) + "WHERE hash = ?"));
  stmt.BindBlob(1, hash);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("no such token");
  return ReadToken(stmt);
}

Result<std::vector<TokenRecord>> Archive::ListTokens() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return QueryTokens(*impl_->db, "ORDER BY id", 0);
}

Result<TokenRecord> Archive::RevokeToken(const std::string& name) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(name, "token name"));
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(Statement find, db.Prepare("SELECT id FROM tokens WHERE name = ? AND revoked_at = 0"));
  find.Bind(1, name);
  VLMA_ASSIGN_OR_RETURN(const bool row, find.Step());
  if (!row) return NotFound("no active token named '" + name + "'");
  const std::int64_t id = find.Int(0);
  VLMA_ASSIGN_OR_RETURN(Statement revoke, db.Prepare("UPDATE tokens SET revoked_at = ? WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(revoke.Bind(1, NowNs()).Bind(2, id).Run());
  VLMA_ASSIGN_OR_RETURN(std::vector<TokenRecord> t, QueryTokens(db, "WHERE id = ?", id));
  VLMA_RETURN_IF_ERROR(tx.Commit());
  return std::move(t.front());
}

Status Archive::TouchToken(std::int64_t token_id, TimeNs when) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("UPDATE tokens SET last_used_at = ? WHERE id = ?"));
  return stmt.Bind(1, when).Bind(2, token_id).Run();
}

// ---------------------------------------------------------------- audit

Result<std::int64_t> Archive::AppendAudit(const AuditRecord& e) {
  const std::string message = e.message.substr(0, kMaxAuditMessage);
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("INSERT INTO audit (time, token, method, target, asset, code, message, peer) "
                                   "VALUES (?, ?, ?, ?, ?, ?, ?, ?)"));
  stmt.Bind(1, e.time != 0 ? e.time : NowNs()).Bind(2, e.token).Bind(3, e.method).Bind(4, e.target);
  stmt.Bind(5, e.asset).Bind(6, e.code).Bind(7, message).Bind(8, e.peer);
  VLMA_RETURN_IF_ERROR(stmt.Run());
  return db.LastInsertRowId();
}

Result<std::vector<AuditRecord>> Archive::ListAudit(const AuditFilter& filter) {
  if (filter.before_id < 0) return InvalidArgument("AuditFilter.before_id must be >= 0");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  std::string sql = "SELECT id, time, token, method, target, asset, code, message, peer FROM audit WHERE id < ?";
  if (!filter.asset.empty()) sql += " AND asset = ?";
  sql += " ORDER BY id DESC LIMIT ?";
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(sql));
  int i = 1;
  stmt.Bind(i++, filter.before_id > 0 ? filter.before_id : std::numeric_limits<std::int64_t>::max());
  if (!filter.asset.empty()) stmt.Bind(i++, filter.asset);
  stmt.Bind(i, static_cast<std::int64_t>(filter.limit));
  std::vector<AuditRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    AuditRecord e;
    e.id = stmt.Int(0);
    e.time = stmt.Int(1);
    e.token = stmt.Text(2);
    e.method = stmt.Text(3);
    e.target = stmt.Text(4);
    e.asset = stmt.Text(5);
    e.code = static_cast<int>(stmt.Int(6));
    e.message = stmt.Text(7);
    e.peer = stmt.Text(8);
    out.push_back(std::move(e));
  }
}

}  // namespace vlma
