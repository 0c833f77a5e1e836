#pragma once
/// Internal to vlma_service: what the AlignmentService handler files share (service.cpp,
/// service_access.cpp and any later handler file).

#include <grpcpp/support/status.h>

#include <cstdint>
#include <string>

#include "core/status.h"
#include "server/auth.h"
#include "server/status_map.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

/// Full-name prefix of the service's methods, for VLMA_AUTHORIZE.
inline constexpr const char* kAlignmentServicePrefix = "/vlma.v1.AlignmentService/";

/// A token role in the API's terms (service_access.cpp).
v1::TokenRole ToProtoRole(TokenRole role);

struct ServerOptions;
/// INVALID_ARGUMENT "<field> is required (> 0)" unless id > 0 (service.cpp).
Status RequireId(std::int64_t id, const std::string& field);
/// Page size of a list RPC: <= 0 -> the default; clamped to the maximum.
size_t PageSize(int requested, const ServerOptions& o);
/// Page tokens: "<tag><decimal>" (offset or id cursor) or "<tag><name>"; INVALID_ARGUMENT
/// for a token of another tag or a malformed number. Empty -> "" / 0.
Result<std::string> TokenBody(const std::string& token, char tag);
Result<std::int64_t> TokenNumber(const std::string& token, char tag);

}  // namespace vlma::server

/// Evaluates a Result<T> expression into `lhs` or returns its status as a grpc::Status.
#define VLMA_GRPC_ASSIGN_OR_RETURN(lhs, expr) \
  VLMA_GRPC_ASSIGN_OR_RETURN_IMPL_(VLMA_CONCAT_(vlma_grpc_result_, __LINE__), lhs, expr)
#define VLMA_GRPC_ASSIGN_OR_RETURN_IMPL_(tmp, lhs, expr)        \
  auto tmp = (expr);                                            \
  if (!tmp.ok()) return ::vlma::server::ToGrpcStatus(tmp.status()); \
  lhs = std::move(tmp).value()
#define VLMA_GRPC_RETURN_IF_ERROR(expr)                                                 \
  do {                                                                                  \
    const ::vlma::Status vlma_grpc_status_ = (expr);                                    \
    if (!vlma_grpc_status_.ok()) return ::vlma::server::ToGrpcStatus(vlma_grpc_status_); \
  } while (0)

/// First line of every AlignmentService handler: authenticates the call and applies the
/// method's entry of RpcPolicies() (server/auth.h) to `request`; returns its error, else
/// declares `principal` (the caller). Needs `authorizer_` (an Authorizer*) in scope.
#define VLMA_AUTHORIZE(ctx, request)                                                          \
  VLMA_GRPC_ASSIGN_OR_RETURN([[maybe_unused]] const ::vlma::server::Principal principal,    \
                             authorizer_->Authorize(                                          \
                                 (ctx), std::string(::vlma::server::kAlignmentServicePrefix) + __func__, *(request)))
