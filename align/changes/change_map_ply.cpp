#include "align/changes/change_map_ply.h"

#include <cstring>

namespace vlma::changes {
namespace {

template <class T>
void Put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}

}  // namespace

std::string ChangeMapPlyBytes(std::span<const CorePoint> cores) {
  std::string out =
      "ply\nformat binary_little_endian 1.0\ncomment vlma change map: M3C2 distance (target - reference along the "
      "normal, m) and LoD95 at each compared core point\nelement vertex " +
      std::to_string(cores.size()) +
      "\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
      "property float distance_m\nproperty float lod_m\nproperty int change_id\nproperty uchar significant\n"
      "property uchar open\nend_header\n";
  out.reserve(out.size() + cores.size() * 38);
  for (const auto& c : cores) {
    for (int k = 0; k < 3; ++k) Put(out, c.position[k]);
    for (int k = 0; k < 3; ++k) Put(out, c.normal[k]);
    Put(out, c.distance);
    Put(out, c.lod);
    Put(out, c.change_id);
    Put(out, static_cast<unsigned char>(c.significant ? 1 : 0));
    Put(out, static_cast<unsigned char>(c.open ? 1 : 0));
  }
  return out;
}

}  // namespace vlma::changes
