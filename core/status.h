#pragma once
/// Status and Result<T>: how every fallible vlma call reports failure.
/// A Status carries a code (mapped one-to-one onto gRPC/HTTP codes by the adapters)
/// and a human message naming the problem (file, line, field where known).
/// Value types; no shared state; thread-compatible.

#include <string>
#include <utility>
#include <variant>

namespace vlma {

enum class StatusCode {
  kOk = 0,
  kCancelled,
  kInvalidArgument,
  kNotFound,
  kAlreadyExists,
  kFailedPrecondition,
  kOutOfRange,
  kResourceExhausted,
  kDataLoss,
  kUnavailable,
  kInternal,
  kUnauthenticated,   ///< no or a bad credential
  kPermissionDenied,  ///< a valid credential without the right
};

/// Name of a code, e.g. "INVALID_ARGUMENT".
const char* StatusCodeName(StatusCode code);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}
  static Status Ok() { return {}; }

  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }
  /// "INVALID_ARGUMENT: message".
  std::string ToString() const;
  /// Returns a copy whose message is "<context>: <message>".
  Status WithContext(const std::string& context) const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
};

inline Status InvalidArgument(std::string m) { return {StatusCode::kInvalidArgument, std::move(m)}; }
inline Status NotFound(std::string m) { return {StatusCode::kNotFound, std::move(m)}; }
inline Status OutOfRange(std::string m) { return {StatusCode::kOutOfRange, std::move(m)}; }
inline Status DataLoss(std::string m) { return {StatusCode::kDataLoss, std::move(m)}; }
inline Status Internal(std::string m) { return {StatusCode::kInternal, std::move(m)}; }
inline Status FailedPrecondition(std::string m) {
  return {StatusCode::kFailedPrecondition, std::move(m)};
}
inline Status AlreadyExists(std::string m) { return {StatusCode::kAlreadyExists, std::move(m)}; }
inline Status ResourceExhausted(std::string m) {
  return {StatusCode::kResourceExhausted, std::move(m)};
}
inline Status Cancelled(std::string m) { return {StatusCode::kCancelled, std::move(m)}; }
inline Status Unavailable(std::string m) { return {StatusCode::kUnavailable, std::move(m)}; }
inline Status Unauthenticated(std::string m) { return {StatusCode::kUnauthenticated, std::move(m)}; }
inline Status PermissionDenied(std::string m) { return {StatusCode::kPermissionDenied, std::move(m)}; }

/// A full disk is RESOURCE_EXHAUSTED with a message holding kDiskFullPrefix (after any
/// WithContext prefixes): the failed write kept nothing, and succeeds once there is space.
inline constexpr const char* kDiskFullPrefix = "disk full: ";
inline Status DiskFull(const std::string& what) {
  return ResourceExhausted(std::string(kDiskFullPrefix) + what);
}
inline bool IsDiskFull(const Status& s) {
  return s.code() == StatusCode::kResourceExhausted && s.message().find(kDiskFullPrefix) != std::string::npos;
}

/// Either a value or a non-ok Status. Accessing value() of an error is a programming
/// error (checked in debug builds only); callers test ok() first.
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}  // NOLINT(google-explicit-constructor)
  Result(Status status) : v_(std::move(status)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const { return std::holds_alternative<T>(v_); }
  const Status& status() const {
    static const Status kOkStatus;
    return ok() ? kOkStatus : std::get<Status>(v_);
  }
  T& value() & { return std::get<T>(v_); }
  const T& value() const& { return std::get<T>(v_); }
  T&& value() && { return std::get<T>(std::move(v_)); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &std::get<T>(v_); }
  const T* operator->() const { return &std::get<T>(v_); }

 private:
  std::variant<T, Status> v_;
};

}  // namespace vlma

/// Early-return helpers.
#define VLMA_RETURN_IF_ERROR(expr)            \
  do {                                        \
    ::vlma::Status vlma_status_ = (expr);     \
    if (!vlma_status_.ok()) return vlma_status_; \
  } while (0)

#define VLMA_CONCAT_INNER_(a, b) a##b
#define VLMA_CONCAT_(a, b) VLMA_CONCAT_INNER_(a, b)
#define VLMA_ASSIGN_OR_RETURN(lhs, expr) \
  VLMA_ASSIGN_OR_RETURN_IMPL_(VLMA_CONCAT_(vlma_result_, __LINE__), lhs, expr)
#define VLMA_ASSIGN_OR_RETURN_IMPL_(tmp, lhs, expr) \
  auto tmp = (expr);                                \
  if (!tmp.ok()) return tmp.status();               \
  lhs = std::move(tmp).value()
