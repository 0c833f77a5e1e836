#pragma once
/// The change map blob of a change report: its compared core points, compact enough to
/// stream as PLY.
///
/// "VCM1" | u32 n | u32 deflated bytes | zlib deflate of n points stored by column: x, y, z
/// (f32, asset frame, metres), distance_m, lod_m (f32; NaN for open cores), change_id
/// (i32), normal (3 x i8, unit * 127), flags (u8: 1 open, 2 from_target, 4 significant).
/// About 28 bytes a point before deflate. Positions, distances and LoDs round-trip exactly;
/// normals to ~0.5 degrees; registration_sigma is not stored (0 after decoding).
/// Decoding returns DATA_LOSS naming the blob for truncation, a wrong magic, sizes that do
/// not match, or a failed inflate; it never crashes. Pure and thread-safe.

#include <cstdint>
#include <span>
#include <vector>

#include "align/changes/detect.h"
#include "core/status.h"

namespace vlma {

std::vector<std::uint8_t> EncodeChangeMap(std::span<const changes::CorePoint> cores);
Result<std::vector<changes::CorePoint>> DecodeChangeMap(std::span<const std::uint8_t> bytes);

}  // namespace vlma
