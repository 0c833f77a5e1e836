#pragma once
/// M3C2 (Lague, Brodu & Leroux 2013): the signed distance between two point clouds measured
/// along the local surface normal, with its level of detection.
///
/// At a core point p with unit normal n (estimated at scale D: the least-spread direction of
/// the reference points within D/2), each cloud's points inside the cylinder of radius d/2
/// around the axis (p, n), within +-max_depth along it, are projected onto the axis:
/// h = (q - p) . n, and onto the disc: (u, v). A cloud's surface there is a run of
/// projections (a "layer": runs separated by more than layer_gap are different surfaces,
/// e.g. an object in front of a wall) restricted to the points within surface_band of the
/// run's median. The reference layer is the one at the core (nearest h = 0), the target
/// layer the outermost (largest h: what the target sees first along n).
/// With n_i points, mean m_i and standard deviation s_i of each layer:
///   distance = m_target - m_reference   (> 0: the surface moved along n: material gained),
///   LoD95    = 1.96 * (sqrt(s1^2 / n1 + s2^2 / n2) + sigma_registration_along_n),
/// Lague et al.'s eq. 1 with the registration term taken from the alignment's uncertainty.
/// A plane h = c + a u + b v is also fitted to each layer (when it has min_plane_points
/// points spanning the disc): a core where the two planes' tilts differ by more than
/// max_tilt_difference_deg, or where a layer is not compact (fewer than min_compactness of
/// its run's points within surface_band of the median: a face running along the axis), is
/// "inconsistent" (the sessions sampled different faces of an edge, whose means differ by
/// the sampling, not by a change): not compared.
/// Units: metres. Pure functions; thread-safe.

#include <span>
#include <vector>

#include <Eigen/Core>

namespace vlma::changes {

struct M3c2Params {
  float normal_radius = 0.25f;    ///< D / 2, metres: neighbourhood of the normal estimate
  float cylinder_radius = 0.1f;   ///< d / 2, metres
  float max_depth = 0.8f;         ///< half-length of the cylinder along n, metres
  float layer_gap = 0.1f;         ///< metres: larger gaps between projections split surfaces
  /// Metres: a layer's surface is its points within this of the layer's median (about 3
  /// sigma of the range noise), so a surface crossing the cylinder does not drag it.
  float surface_band = 0.06f;
  int min_points = 5;             ///< a layer needs this many points (per cloud)
  int min_plane_points = 8;       ///< fewer: no plane (no tilt check)
  float max_tilt_difference_deg = 20.0f;
  float min_compactness = 0.7f;   ///< layers less compact than this make a core inconsistent
  int min_normal_points = 10;     ///< the normal estimate needs this many points
  /// Larger normal neighbourhoods are thinned evenly (every k-th point, in scan order) to about
  /// this many: the normal's precision saturates long before (~1000 returns of 40 scans).
  int max_normal_points = 400;
  /// The normal neighbourhood must be a surface patch, not a scan line: the spread along its
  /// weaker in-plane axis at least this fraction of normal_radius, and the spread across it
  /// at most max_normal_thickness of the weaker in-plane spread.
  float min_normal_spread = 0.2f;
  float max_normal_thickness = 0.5f;
};

/// A point in the cylinder's frame: h along the axis, (u, v) on the disc, metres.
struct AxisPoint {
  float h = 0, u = 0, v = 0;
};

/// One surface layer inside the cylinder.
struct LayerStats {
  int n = 0;
  double position = 0.0;  ///< mean h, metres along n
  double se = 0.0;        ///< its standard error sigma / sqrt(n), metres
  double sigma = 0.0;     ///< sample standard deviation of h, metres
  Eigen::Vector2d slope = Eigen::Vector2d::Zero();  ///< dh/du, dh/dv of the fitted plane
  bool plane = false;     ///< a plane was fitted (slope is set)
  /// Fraction of the run's points within surface_band of its median: low when a surface
  /// runs along the axis (the cylinder crosses an edge or a face parallel to it).
  double compactness = 1.0;
  double top = 0.0;       ///< largest h of the layer's run, metres
  Eigen::Vector2d centroid = Eigen::Vector2d::Zero();  ///< mean (u, v) of its points, metres
};

/// Unit normal (direction of least spread, PCA) of the points. False for fewer than 3 points,
/// or when the points do not span a patch: the standard deviation along the middle axis is
/// below min_spread (metres), or the one along the normal exceeds max_thickness times it
/// (a line of points, e.g. one lidar ring, or no dominant plane).
bool FitNormal(std::span<const Eigen::Vector3f> points, Eigen::Vector3f* normal, float min_spread = 0.0f,
               float max_thickness = 1.0f);

/// The normal of the surface the core lies on when the neighbourhood may hold more than one
/// (a wall's foot holds floor and wall, an object's edge two faces; plain PCA tilts between
/// them): a plane seeded by PCA of the points within half the neighbourhood's radius of
/// `core`, then refitted (a few rounds) to the points within `band` metres of it (the range
/// noise's ~3 sigma). False when FitNormal fails on those inliers, when fewer than
/// min_points remain, or when the core itself lies farther than `band` from the plane (it
/// sits on the minor surface). `radius`: the neighbourhood's radius around `core`, metres.
bool FitSurfaceNormal(std::span<const Eigen::Vector3f> points, const Eigen::Vector3f& core, float radius, float band,
                      int min_points, float min_spread, float max_thickness, Eigen::Vector3f* normal);

/// The orthonormal basis (e1, e2) of the disc orthogonal to unit n that ProjectOntoAxis uses.
void DiscBasis(const Eigen::Vector3f& n, Eigen::Vector3f* e1, Eigen::Vector3f* e2);

/// Appends the points within `radius` of the axis (core, unit normal) and within
/// +-max_depth along it, in the cylinder's frame.
void ProjectOntoAxis(std::span<const Eigen::Vector3f> points, const Eigen::Vector3f& core,
                     const Eigen::Vector3f& normal, float radius, float max_depth, std::vector<AxisPoint>* out);

enum class LayerChoice {
  kNearestZero,  ///< the layer whose range contains 0, or the nearest to 0
  kOutermost,    ///< the layer with the largest projections
};

/// Sorts the points by h, splits them into layers at gaps > params.layer_gap, and fills
/// `out` with the chosen layer among those with >= params.min_points points (statistics over
/// its points within params.surface_band of its median); false when there is none.
bool SelectLayer(std::vector<AxisPoint>& points, const M3c2Params& params, LayerChoice choice, LayerStats* out);

/// 1.96 * (sqrt(a.se^2 + b.se^2) + registration_sigma).
double LevelOfDetection95(const LayerStats& a, const LayerStats& b, double registration_sigma);

struct M3c2Distance {
  enum class Outcome {
    kMeasured,       ///< both clouds have a layer: distance and lod are set
    kNoTarget,       ///< the reference surface is there, the target has no layer in the cylinder
    kNoReference,    ///< no reference layer at the core
    kObstructed,     ///< the reference has a layer in front of the core along n (ambiguous)
    kInconsistent,   ///< the layers' planes disagree (different faces sampled)
  };
  Outcome outcome = Outcome::kNoReference;
  double distance = 0.0;  ///< metres, target - reference along n
  double lod = 0.0;       ///< LoD95, metres
  LayerStats reference, target;
  /// Both layers had a plane fitted (>= min_plane_points spanning the disc) and passed the
  /// tilt check: a distance from fewer points is reported but never significant.
  bool confident = false;
  bool significant() const { return outcome == Outcome::kMeasured && confident && std::abs(distance) > lod; }
};

/// M3C2 at one core with a given unit normal, from the points near it (any superset of the
/// cylinder: they are filtered here).
M3c2Distance MeasureM3c2(const Eigen::Vector3f& core, const Eigen::Vector3f& normal,
                         std::span<const Eigen::Vector3f> reference, std::span<const Eigen::Vector3f> target,
                         const M3c2Params& params, double registration_sigma);

}  // namespace vlma::changes
