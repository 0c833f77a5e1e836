#pragma once
/// The change map as a file: a binary little-endian PLY of compared core points (the
/// offline `vlma changes` writes it, the server streams it from ExportChangeMap).
/// Properties per vertex: x y z nx ny nz (float, the report's frame, metres), distance_m,
/// lod_m (float; NaN for open cores), change_id (int; -1 none), significant, open (uchar).
/// Pure; thread-safe.

#include <span>
#include <string>

#include "align/changes/detect.h"

namespace vlma::changes {

std::string ChangeMapPlyBytes(std::span<const CorePoint> cores);

}  // namespace vlma::changes
