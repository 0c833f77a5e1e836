#pragma once
/// Internal to vlma_service: what the AlignmentService handler files share (service.cpp,
/// service_access.cpp and any later handler file).

#include <grpcpp/support/status.h>

#include <string>

#include "core/status.h"
#include "server/auth.h"
#include "server/status_map.h"

namespace vlma::server {

/// Full-name prefix of the service's methods, for VLMA_AUTHORIZE.
inline constexpr const char* kAlignmentServicePrefix = "/vlma.v1.AlignmentService/";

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
