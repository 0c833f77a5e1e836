#include "align/pipeline_options.h"

#include <cmath>

namespace vlma {

const char* MethodName(Method m) {
  switch (m) {
    case Method::kVlma: return "vlma";
    case Method::kVlmaRigid: return "vlma-rigid";
    case Method::kVma: return "vma";
    case Method::kLma: return "lma";
    case Method::kGicp: return "gicp";
  }
  return "?";
}

Result<Method> ParseMethod(const std::string& name) {
  for (Method m : {Method::kVlma, Method::kVlmaRigid, Method::kVma, Method::kLma, Method::kGicp}) {
    if (name == MethodName(m)) return m;
  }
  return InvalidArgument("unknown method '" + name + "' (vlma | vlma-rigid | vma | lma | gicp)");
}

Status PipelineOptions::Validate() const {
  VLMA_RETURN_IF_ERROR(keyframes.Validate().WithContext("keyframes"));
  VLMA_RETURN_IF_ERROR(orb.Validate().WithContext("orb"));
  VLMA_RETURN_IF_ERROR(vocabulary.Validate().WithContext("vocabulary"));
  VLMA_RETURN_IF_ERROR(verify.Validate().WithContext("verify"));
  VLMA_RETURN_IF_ERROR(aggregate.Validate().WithContext("aggregate"));
  VLMA_RETURN_IF_ERROR(scancontext.Validate().WithContext("scancontext"));
  VLMA_RETURN_IF_ERROR(gicp.Validate().WithContext("gicp"));
  VLMA_RETURN_IF_ERROR(registration_voxels.Validate().WithContext("registration_voxels"));
  VLMA_RETURN_IF_ERROR(depth.Validate().WithContext("depth"));
  VLMA_RETURN_IF_ERROR(filter.Validate().WithContext("filter"));
  VLMA_RETURN_IF_ERROR(spline.Validate().WithContext("spline"));
  VLMA_RETURN_IF_ERROR(support.Validate());
  if (vpr_candidates < 1 || vpr_candidates > 20) return InvalidArgument("vpr_candidates must be in [1, 20]");
  if (!(scancontext_max_distance > 0 && scancontext_max_distance <= 1)) {
    return InvalidArgument("scancontext_max_distance must be in (0, 1]");
  }
  if (!(fitness_max_distance > 0) || !(fitness_max_mean > 0)) {
    return InvalidArgument("fitness_max_distance and fitness_max_mean must be > 0 m");
  }
  if (fitness_radius < 1 || fitness_radius > 500) return InvalidArgument("fitness_radius must be in [1, 500] scans");
  if (fitness_stride < 1 || fitness_stride > 1000) return InvalidArgument("fitness_stride must be in [1, 1000]");
  if (aggregate_memory_mb < 1 || aggregate_memory_mb > (size_t{1} << 20)) {
    return InvalidArgument("aggregate_memory_mb must be in [1, 2^20] MiB");
  }
  if (!(place_snap_s >= 0 && place_snap_s <= 60)) return InvalidArgument("place_snap_s must be in [0, 60] s");
  if (!(scan_voxel >= 0 && scan_voxel <= 1)) return InvalidArgument("scan_voxel must be in [0, 1] m");
  if (min_relative_poses < 1) return InvalidArgument("min_relative_poses must be >= 1");
  if (!(lma_stride_s > 0)) return InvalidArgument("lma_stride_s must be > 0");
  if (!(registration_stride_s >= 0)) return InvalidArgument("registration_stride_s must be >= 0 s");
  if (!(consistency_max_m > 0 && std::isfinite(consistency_max_m))) {
    return InvalidArgument("consistency_max_m must be > 0 m");
  }
  if (!(consistency_max_deg > 0 && std::isfinite(consistency_max_deg))) {
    return InvalidArgument("consistency_max_deg must be > 0 degrees");
  }
  if (num_threads < 1 || num_threads > 256) return InvalidArgument("num_threads must be in [1, 256]");
  return Status::Ok();
}

}  // namespace vlma
