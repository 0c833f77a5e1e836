#pragma once
/// Status code conversions between vlma::Status, grpc::Status and HTTP.
/// Pure functions; thread-safe.

#include <grpcpp/support/status.h>

#include "core/status.h"

namespace vlma::server {

/// vlma codes map one-to-one onto the gRPC codes of the same name.
grpc::Status ToGrpcStatus(const Status& status);

/// Inverse of ToGrpcStatus; gRPC codes without a vlma twin become: UNKNOWN, ABORTED,
/// UNIMPLEMENTED -> kInternal (the message keeps the gRPC code name as a prefix),
/// DEADLINE_EXCEEDED -> kUnavailable.
Status FromGrpcStatus(const grpc::Status& status);

/// "NOT_FOUND", ... ("UNKNOWN" for values outside the enum).
const char* GrpcCodeName(grpc::StatusCode code);

/// HTTP status for a gRPC code (google.rpc.Code mapping): OK 200, INVALID_ARGUMENT and
/// OUT_OF_RANGE 400, UNAUTHENTICATED 401, PERMISSION_DENIED 403, NOT_FOUND 404,
/// ALREADY_EXISTS, ABORTED and FAILED_PRECONDITION 409 (the resource is in the wrong
/// state), RESOURCE_EXHAUSTED 429, CANCELLED 499 (client closed request),
/// UNIMPLEMENTED 501, UNAVAILABLE 503, DEADLINE_EXCEEDED 504, others 500.
int HttpStatusFromGrpc(grpc::StatusCode code);

/// JSON error body {"code": <gRPC code number>, "status": "<NAME>", "message": "..."}.
std::string JsonErrorBody(grpc::StatusCode code, const std::string& message);

/// `s` as a JSON string literal, quotes included (control characters escaped, UTF-8
/// passed through).
std::string JsonQuote(const std::string& s);

}  // namespace vlma::server
