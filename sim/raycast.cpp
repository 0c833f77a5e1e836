#include "sim/raycast.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace vlma::sim {
namespace {

constexpr float kEps = 1e-4f;

bool IntersectBox(const Eigen::Vector3f& o, const Eigen::Vector3f& d, const Eigen::Vector3f& h,
                  float t_max, float* t_out, int* face) {
  float t0 = kEps, t1 = t_max;
  int axis_in = -1;
  for (int a = 0; a < 3; ++a) {
    if (std::abs(d[a]) < 1e-12f) {
      if (o[a] < -h[a] || o[a] > h[a]) return false;
      continue;
    }
    const float inv = 1.0f / d[a];
    float tn = (-h[a] - o[a]) * inv, tf = (h[a] - o[a]) * inv;
    if (tn > tf) std::swap(tn, tf);
    if (tn > t0) {
      t0 = tn;
      axis_in = a;
    }
    t1 = std::min(t1, tf);
    if (t0 > t1) return false;
  }
  if (axis_in < 0) return false;  // origin inside the box: we only see outer surfaces
  *t_out = t0;
  *face = axis_in * 2 + (d[axis_in] > 0 ? 0 : 1);  // face 2a = -a side, 2a+1 = +a side
  return true;
}

bool IntersectCylinder(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float r, float hh,
                       float t_max, float* t_out, int* face) {
  float best = t_max;
  int best_face = -1;
  const float a = d.x() * d.x() + d.y() * d.y();
  if (a > 1e-12f) {
    const float b = o.x() * d.x() + o.y() * d.y();
    const float c = o.x() * o.x() + o.y() * o.y() - r * r;
    const float disc = b * b - a * c;
    if (disc >= 0) {
      const float t = (-b - std::sqrt(disc)) / a;
      if (t > kEps && t < best && std::abs(o.z() + t * d.z()) <= hh) {
        best = t;
        best_face = 0;
      }
    }
  }
  if (std::abs(d.z()) > 1e-12f) {
    for (int s = 0; s < 2; ++s) {
      const float zc = s == 0 ? -hh : hh;
      const float t = (zc - o.z()) / d.z();
      if (t > kEps && t < best) {
        const float x = o.x() + t * d.x(), y = o.y() + t * d.y();
        if (x * x + y * y <= r * r && (s == 0 ? d.z() > 0 : d.z() < 0)) {
          best = t;
          best_face = 1 + s;
        }
      }
    }
  }
  if (best_face < 0) return false;
  *t_out = best;
  *face = best_face;
  return true;
}

bool IntersectSphere(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float r, float t_max,
                     float* t_out) {
  const float b = o.dot(d);
  const float c = o.squaredNorm() - r * r;
  const float disc = b * b - c;
  if (disc < 0) return false;
  const float t = -b - std::sqrt(disc);
  if (t <= kEps || t >= t_max) return false;
  *t_out = t;
  return true;
}

// Surface coordinates and local normal of a hit.
void SurfaceFrame(const Primitive& p, int face, const Eigen::Vector3f& q, Eigen::Vector3f* n,
                  Eigen::Vector2f* uv) {
  switch (p.shape) {
    case Primitive::Shape::kBox: {
      const int a = face / 2;
      const float sgn = face % 2 == 0 ? -1.0f : 1.0f;
      *n = Eigen::Vector3f::Zero();
      (*n)[a] = sgn;
      const Eigen::Vector3f& h = p.tex_half.x() > 0 ? p.tex_half : p.half;
      // u along the next horizontal axis, v along z where possible (so "up" is up on walls).
      if (a == 2) {
        *uv = Eigen::Vector2f(q.x() + h.x(), q.y() + h.y());
      } else {
        const int b = a == 0 ? 1 : 0;
        *uv = Eigen::Vector2f(q[b] + h[b], q.z() + h.z());
      }
      *uv += Eigen::Vector2f(37.0f * static_cast<float>(face), 0.0f);
      break;
    }
    case Primitive::Shape::kCylinder: {
      if (face == 0) {
        *n = Eigen::Vector3f(q.x(), q.y(), 0).normalized();
        *uv = Eigen::Vector2f(std::atan2(q.y(), q.x()) * p.half.x(), q.z() + p.half.z());
      } else {
        *n = Eigen::Vector3f(0, 0, face == 1 ? -1.0f : 1.0f);
        *uv = Eigen::Vector2f(q.x() + 50.0f * static_cast<float>(face), q.y());
      }
      break;
    }
    case Primitive::Shape::kSphere: {
      *n = q.normalized();
      *uv = Eigen::Vector2f(std::atan2(q.y(), q.x()) * p.half.x(), q.z());
      break;
    }
  }
}

// Local-frame ray of a primitive (skips the rotation for axis-aligned ones).
inline void ToLocal(const Primitive& p, const Ray& ray, Eigen::Vector3f* o, Eigen::Vector3f* d) {
  if (p.axis_aligned) {
    *o = ray.origin - p.center;
    *d = ray.dir;
  } else {
    *o = p.R_world_local.transpose() * (ray.origin - p.center);
    *d = p.R_world_local.transpose() * ray.dir;
  }
}

bool IntersectDistance(const Primitive& p, const Ray& ray, float* t, int* face) {
  Eigen::Vector3f o, d;
  ToLocal(p, ray, &o, &d);
  switch (p.shape) {
    case Primitive::Shape::kBox: return IntersectBox(o, d, p.half, ray.t_max, t, face);
    case Primitive::Shape::kCylinder:
      return IntersectCylinder(o, d, p.half.x(), p.half.z(), ray.t_max, t, face);
    case Primitive::Shape::kSphere:
      *face = 0;
      return IntersectSphere(o, d, p.half.x(), ray.t_max, t);
  }
  return false;
}

void FillHit(const Primitive& p, const Ray& ray, float t, int face, Hit* hit) {
  Eigen::Vector3f o, d;
  ToLocal(p, ray, &o, &d);
  hit->t = t;
  hit->face = face;
  hit->local = o + t * d + p.tex_offset;
  Eigen::Vector3f n_local = Eigen::Vector3f::UnitZ();
  SurfaceFrame(p, face, hit->local, &n_local, &hit->uv);
  hit->normal = p.axis_aligned ? n_local : Eigen::Vector3f(p.R_world_local * n_local);
  if (hit->normal.dot(ray.dir) > 0) hit->normal = -hit->normal;
}

}  // namespace

bool IntersectCavity(const Primitive& p, const Ray& ray, const Eigen::Vector2f& center_uv, float radius,
                     float depth, Hit* hit) {
  if (p.shape != Primitive::Shape::kBox || hit->face >= 4 || depth <= 0.0f) return false;
  const int a = hit->face / 2, b = a == 0 ? 1 : 0;
  const float sgn = hit->face % 2 == 0 ? -1.0f : 1.0f;
  const Eigen::Vector3f& h = p.tex_half.x() > 0 ? p.tex_half : p.half;
  // Disc centre in the texture frame (inverse of SurfaceFrame's uv for vertical faces).
  const float cb = center_uv.x() - 37.0f * static_cast<float>(hit->face) - h[b];
  const float cz = center_uv.y() - h.z();
  const auto radial = [&](const Eigen::Vector3f& q) { return Eigen::Vector2f(q[b] - cb, q.z() - cz); };
  if (radial(hit->local).squaredNorm() >= radius * radius) return false;
  Eigen::Vector3f o, d;
  ToLocal(p, ray, &o, &d);
  o += p.tex_offset;
  if (std::abs(d[a]) < 1e-9f) return false;
  const float t_bottom = (sgn * (h[a] - depth) - o[a]) / d[a];
  if (!(t_bottom > hit->t)) return false;
  Eigen::Vector3f n_local = Eigen::Vector3f::Zero();
  float t = t_bottom;
  if (radial(o + t_bottom * d).squaredNorm() < radius * radius) {
    n_local[a] = sgn;
  } else {  // leaves the disc through the wall before reaching the bottom: the larger root
    const Eigen::Vector2f w0 = radial(o), dd(d[b], d.z());
    const float A = dd.squaredNorm(), B = 2.0f * w0.dot(dd), C = w0.squaredNorm() - radius * radius;
    const float disc = B * B - 4.0f * A * C;
    if (A < 1e-12f || disc < 0.0f) return false;
    t = std::clamp((-B + std::sqrt(disc)) / (2.0f * A), hit->t, t_bottom);
    const Eigen::Vector2f w = radial(o + t * d);
    n_local[b] = -w.x();
    n_local.z() = -w.y();
    n_local.normalize();
  }
  const Eigen::Vector3f q = o + t * d;
  hit->t = t;
  hit->local = q;
  hit->uv = Eigen::Vector2f(q[b] + h[b] + 37.0f * static_cast<float>(hit->face), q.z() + h.z());
  hit->normal = p.axis_aligned ? n_local : Eigen::Vector3f(p.R_world_local * n_local);
  if (hit->normal.dot(ray.dir) > 0) hit->normal = -hit->normal;
  return true;
}

bool IntersectPrimitive(const Primitive& p, const Ray& ray, Hit* hit) {
  float t = 0;
  int face = 0;
  if (!IntersectDistance(p, ray, &t, &face)) return false;
  FillHit(p, ray, t, face, hit);
  return true;
}

std::vector<Primitive> SplitLargeBoxes(const std::vector<Primitive>& prims, float max_length) {
  std::vector<Primitive> out;
  out.reserve(prims.size());
  for (size_t i = 0; i < prims.size(); ++i) {
    Primitive base = prims[i];
    base.source = static_cast<std::int32_t>(i);
    if (base.shape != Primitive::Shape::kBox || base.half.maxCoeff() * 2 <= max_length) {
      out.push_back(base);
      continue;
    }
    int n[3];
    for (int a = 0; a < 3; ++a) n[a] = std::max(1, static_cast<int>(std::ceil(2 * base.half[a] / max_length)));
    const Eigen::Vector3f piece(base.half.x() / n[0], base.half.y() / n[1], base.half.z() / n[2]);
    for (int ix = 0; ix < n[0]; ++ix) {
      for (int iy = 0; iy < n[1]; ++iy) {
        for (int iz = 0; iz < n[2]; ++iz) {
          Primitive p = base;
          const Eigen::Vector3f offset(-base.half.x() + piece.x() * (2 * ix + 1),
                                       -base.half.y() + piece.y() * (2 * iy + 1),
                                       -base.half.z() + piece.z() * (2 * iz + 1));
          p.half = piece;
          p.center = base.center + base.R_world_local * offset;
          p.tex_offset = offset;
          p.tex_half = base.half;
          out.push_back(p);
        }
      }
    }
  }
  return out;
}

void PrimitiveBounds(const Primitive& p, Eigen::Vector3f* lo, Eigen::Vector3f* hi) {
  Eigen::Vector3f ext;
  if (p.shape == Primitive::Shape::kSphere) {
    ext = Eigen::Vector3f::Constant(p.half.x());
  } else {
    const Eigen::Vector3f h = p.shape == Primitive::Shape::kCylinder
                                  ? Eigen::Vector3f(p.half.x(), p.half.x(), p.half.z())
                                  : p.half;
    ext = p.R_world_local.cwiseAbs() * h;
  }
  *lo = p.center - ext;
  *hi = p.center + ext;
}

void Bvh::Build(std::vector<Primitive>* primitives) {
  prims_ = primitives;
  const auto n = static_cast<std::int32_t>(primitives->size());
  order_.resize(n);
  std::iota(order_.begin(), order_.end(), 0);
  lo_.resize(n);
  hi_.resize(n);
  centroid_.resize(n);
  for (std::int32_t i = 0; i < n; ++i) {
    PrimitiveBounds((*primitives)[i], &lo_[i], &hi_[i]);
    Primitive& p = (*primitives)[i];
    p.axis_aligned = p.R_world_local.isIdentity(1e-7f);
    centroid_[i] = 0.5f * (lo_[i] + hi_[i]);
  }
  nodes_.clear();
  nodes_.reserve(2 * static_cast<size_t>(n) + 1);
  if (n > 0) BuildRecursive(0, n);
}

namespace {
float HalfArea(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi) {
  const Eigen::Vector3f e = (hi - lo).cwiseMax(0.0f);
  return e.x() * e.y() + e.y() * e.z() + e.z() * e.x();
}
}  // namespace

// Binned surface-area-heuristic split; falls back to a median split when no bin helps.
std::int32_t Bvh::SahSplit(std::int32_t first, std::int32_t count, const Eigen::Vector3f& lo,
                           const Eigen::Vector3f& hi, const Eigen::Vector3f& clo,
                           const Eigen::Vector3f& chi) {
  constexpr int kBins = 16;
  float best_cost = static_cast<float>(count) * HalfArea(lo, hi);
  int best_axis = -1, best_bin = 0;
  for (int axis = 0; axis < 3; ++axis) {
    const float extent = chi[axis] - clo[axis];
    if (extent < 1e-6f) continue;
    Eigen::Vector3f blo[kBins], bhi[kBins];
    int cnt[kBins] = {};
    for (int b = 0; b < kBins; ++b) {
      blo[b] = Eigen::Vector3f::Constant(1e30f);
      bhi[b] = -blo[b];
    }
    for (std::int32_t i = first; i < first + count; ++i) {
      const std::int32_t k = order_[i];
      const int b = std::min(kBins - 1, static_cast<int>(kBins * (centroid_[k][axis] - clo[axis]) / extent));
      cnt[b]++;
      blo[b] = blo[b].cwiseMin(lo_[k]);
      bhi[b] = bhi[b].cwiseMax(hi_[k]);
    }
    float right_area[kBins];
    int right_count[kBins];
    Eigen::Vector3f rl = Eigen::Vector3f::Constant(1e30f), rh = -rl;
    int rc = 0;
    for (int b = kBins - 1; b > 0; --b) {
      rl = rl.cwiseMin(blo[b]);
      rh = rh.cwiseMax(bhi[b]);
      rc += cnt[b];
      right_area[b] = rc ? HalfArea(rl, rh) : 0.0f;
      right_count[b] = rc;
    }
    Eigen::Vector3f ll = Eigen::Vector3f::Constant(1e30f), lh = -ll;
    int lc = 0;
    for (int b = 0; b < kBins - 1; ++b) {
      ll = ll.cwiseMin(blo[b]);
      lh = lh.cwiseMax(bhi[b]);
      lc += cnt[b];
      if (lc == 0 || right_count[b + 1] == 0) continue;
      const float cost = 0.5f * HalfArea(lo, hi) + static_cast<float>(lc) * HalfArea(ll, lh) +
                         static_cast<float>(right_count[b + 1]) * right_area[b + 1];
      if (cost < best_cost) {
        best_cost = cost;
        best_axis = axis;
        best_bin = b;
      }
    }
  }
  auto begin = order_.begin() + first, end = order_.begin() + first + count;
  if (best_axis >= 0) {
    const float extent = chi[best_axis] - clo[best_axis];
    const auto split = std::partition(begin, end, [&](std::int32_t k) {
      return std::min(kBins - 1, static_cast<int>(kBins * (centroid_[k][best_axis] - clo[best_axis]) / extent)) <= best_bin;
    });
    const auto mid = static_cast<std::int32_t>(split - order_.begin());
    if (mid > first && mid < first + count) return mid;
  }
  int axis = 0;
  (chi - clo).maxCoeff(&axis);
  const std::int32_t mid = first + count / 2;
  std::nth_element(begin, order_.begin() + mid, end, [&](std::int32_t a, std::int32_t b) {
    return centroid_[a][axis] < centroid_[b][axis];
  });
  return mid;
}

std::int32_t Bvh::BuildRecursive(std::int32_t first, std::int32_t count) {
  const auto index = static_cast<std::int32_t>(nodes_.size());
  nodes_.push_back({});
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(1e30f), hi = -lo;
  Eigen::Vector3f clo = lo, chi = hi;
  for (std::int32_t i = first; i < first + count; ++i) {
    lo = lo.cwiseMin(lo_[order_[i]]);
    hi = hi.cwiseMax(hi_[order_[i]]);
    clo = clo.cwiseMin(centroid_[order_[i]]);
    chi = chi.cwiseMax(centroid_[order_[i]]);
  }
  nodes_[index].lo = lo;
  nodes_[index].hi = hi;
  if (count <= 2) {
    nodes_[index].left_or_first = first;
    nodes_[index].count = count;
    return index;
  }
  const std::int32_t mid = SahSplit(first, count, lo, hi, clo, chi);
  BuildRecursive(first, mid - first);  // left child: always index + 1
  const std::int32_t right = BuildRecursive(mid, first + count - mid);
  nodes_[index].left_or_first = right;
  nodes_[index].count = 0;
  return index;
}

namespace {
// Ray-box slab test with precomputed inverse direction and origin * inverse.
inline bool SlabTest(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi,
                     const Eigen::Array3f& inv, const Eigen::Array3f& o_inv, float t_max,
                     float* t_enter) {
  const Eigen::Array3f t1 = lo.array() * inv - o_inv;
  const Eigen::Array3f t2 = hi.array() * inv - o_inv;
  const float t0 = std::max(t1.min(t2).maxCoeff(), 0.0f);
  const float t3 = std::min(t1.max(t2).minCoeff(), t_max);
  *t_enter = t0;
  return t0 <= t3;
}
}  // namespace

bool Bvh::Intersect(const Ray& ray_in, Hit* hit, std::int32_t hint) const {
  if (nodes_.empty()) return false;
  Ray ray = ray_in;
  auto safe_inv = [](float d) { return 1.0f / (std::abs(d) > 1e-12f ? d : 1e-12f); };
  const Eigen::Array3f inv(safe_inv(ray.dir.x()), safe_inv(ray.dir.y()), safe_inv(ray.dir.z()));
  const Eigen::Array3f o_inv = ray.origin.array() * inv;
  bool found = false;
  std::int32_t best = -1;
  int best_face = 0;
  // A coherent neighbour's primitive first: a tight t_max prunes most of the tree.
  if (hint >= 0 && static_cast<size_t>(hint) < prims_->size()) {
    float t = 0;
    int face = 0;
    if (IntersectDistance((*prims_)[static_cast<size_t>(hint)], ray, &t, &face)) {
      ray.t_max = t;
      best = hint;
      best_face = face;
      found = true;
    }
  }
  struct Entry {
    std::int32_t node;
    float t_enter;
  };
  Entry stack[64];
  int top = 0;
  float t_root = 0;
  if (!SlabTest(nodes_[0].lo, nodes_[0].hi, inv, o_inv, ray.t_max, &t_root)) {
    if (found) {
      FillHit((*prims_)[static_cast<size_t>(best)], ray, ray.t_max, best_face, hit);
      hit->primitive = best;
    }
    return found;
  }
  stack[top++] = {0, t_root};
  while (top > 0) {
    const Entry e = stack[--top];
    if (e.t_enter > ray.t_max) continue;
    const Node& node = nodes_[static_cast<size_t>(e.node)];
    if (node.count > 0) {
      for (std::int32_t i = node.left_or_first; i < node.left_or_first + node.count; ++i) {
        const std::int32_t k = order_[static_cast<size_t>(i)];
        if (k == hint) continue;
        float t = 0;
        int face = 0;
        if (IntersectDistance((*prims_)[static_cast<size_t>(k)], ray, &t, &face)) {
          ray.t_max = t;
          best = k;
          best_face = face;
          found = true;
        }
      }
      continue;
    }
    const std::int32_t left = e.node + 1;
    const std::int32_t right = node.left_or_first;
    float tl = 0, tr = 0;
    const bool hl = SlabTest(nodes_[static_cast<size_t>(left)].lo, nodes_[static_cast<size_t>(left)].hi, inv, o_inv, ray.t_max, &tl);
    const bool hr = SlabTest(nodes_[static_cast<size_t>(right)].lo, nodes_[static_cast<size_t>(right)].hi, inv, o_inv, ray.t_max, &tr);
    if (hl && hr) {  // nearer child on top
      if (tl < tr) {
        stack[top++] = {right, tr};
        stack[top++] = {left, tl};
      } else {
        stack[top++] = {left, tl};
        stack[top++] = {right, tr};
      }
    } else if (hl) {
      stack[top++] = {left, tl};
    } else if (hr) {
      stack[top++] = {right, tr};
    }
  }
  if (found) {
    FillHit((*prims_)[static_cast<size_t>(best)], ray, ray.t_max, best_face, hit);
    hit->primitive = best;
  }
  return found;
}

namespace {
// False if the box lies entirely on the outer side of one of the planes through origin.
bool BoxInFrustum(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, const Eigen::Vector3f& o,
                  const Eigen::Vector3f* normals, int num_planes) {
  for (int i = 0; i < num_planes; ++i) {
    const Eigen::Vector3f& n = normals[i];
    const Eigen::Vector3f p(n.x() >= 0 ? hi.x() : lo.x(), n.y() >= 0 ? hi.y() : lo.y(),
                            n.z() >= 0 ? hi.z() : lo.z());
    if (n.dot(p - o) < 0) return false;
  }
  return true;
}
float BoxDistance(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, const Eigen::Vector3f& o) {
  const Eigen::Vector3f d = (lo - o).cwiseMax(o - hi).cwiseMax(0.0f);
  return d.norm();
}
}  // namespace

void Bvh::CollectFrustum(const Eigen::Vector3f& origin, const Eigen::Vector3f* normals,
                         int num_planes, std::vector<std::int32_t>* out,
                         std::vector<float>* near_distance) const {
  out->clear();
  near_distance->clear();
  if (nodes_.empty()) return;
  std::vector<std::pair<float, std::int32_t>> found;
  std::int32_t stack[64];
  int top = 0;
  stack[top++] = 0;
  while (top > 0) {
    const std::int32_t index = stack[--top];
    const Node& node = nodes_[static_cast<size_t>(index)];
    if (!BoxInFrustum(node.lo, node.hi, origin, normals, num_planes)) continue;
    if (node.count > 0) {
      for (std::int32_t i = node.left_or_first; i < node.left_or_first + node.count; ++i) {
        const std::int32_t k = order_[static_cast<size_t>(i)];
        if (!BoxInFrustum(lo_[static_cast<size_t>(k)], hi_[static_cast<size_t>(k)], origin, normals, num_planes)) continue;
        found.emplace_back(BoxDistance(lo_[static_cast<size_t>(k)], hi_[static_cast<size_t>(k)], origin), k);
      }
      continue;
    }
    stack[top++] = node.left_or_first;
    stack[top++] = index + 1;
  }
  std::sort(found.begin(), found.end());
  for (const auto& [d, k] : found) {
    out->push_back(k);
    near_distance->push_back(d);
  }
}

bool Bvh::IntersectCandidates(const Ray& ray_in, const std::vector<std::int32_t>& candidates,
                              const std::vector<float>& near_distance, Hit* hit) const {
  Ray ray = ray_in;
  std::int32_t best = -1;
  int best_face = 0;
  for (size_t i = 0; i < candidates.size(); ++i) {
    if (near_distance[i] > ray.t_max) break;
    float t = 0;
    int face = 0;
    if (IntersectDistance((*prims_)[static_cast<size_t>(candidates[i])], ray, &t, &face)) {
      ray.t_max = t;
      best = candidates[i];
      best_face = face;
    }
  }
  if (best < 0) return false;
  FillHit((*prims_)[static_cast<size_t>(best)], ray, ray.t_max, best_face, hit);
  hit->primitive = best;
  return true;
}

}  // namespace vlma::sim
