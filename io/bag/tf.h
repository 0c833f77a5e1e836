#pragma once
/// A tf tree from /tf_static and /tf messages, for the frames of a bag: static edges keep
/// one transform, dynamic edges a time series interpolated like a Trajectory (translation
/// linear, rotation SLERP; Trajectory::At). Lookups chain edges through the tree in either
/// direction. A child with two parents keeps the first (tf forbids it anyway).
/// Thread safety: Add/Finish single-threaded; lookups const after Finish.

#include <map>
#include <string>
#include <vector>

#include "io/bag/bag.h"
#include "io/trajectory.h"

namespace vlma::bag {

class TfBuffer {
 public:
  /// T_parent_child with parent = t.header.frame_id, child = t.child_frame_id.
  void Add(const StampedPose& t, bool is_static);
  /// Sorts the dynamic series (call once after the last Add).
  void Finish();

  /// T_target_source at time t: maps points in `source` into `target`. NOT_FOUND naming
  /// both frames when no chain joins them; OUT_OF_RANGE when a dynamic edge on the chain
  /// has no samples around t.
  Result<Pose> Lookup(const std::string& target, const std::string& source, TimeNs t) const;
  /// The topmost ancestor of `frame` (itself when it has no parent).
  std::string Root(const std::string& frame) const;
  /// Every frame seen, sorted; dynamic: only children of dynamic edges.
  std::vector<std::string> Frames() const;
  bool Has(const std::string& frame) const;
  /// "a -> b (static), b -> c (dynamic, 120 samples)" for inspect.
  std::vector<std::string> Describe() const;

 private:
  struct Edge {
    std::string parent;
    bool is_static = true;
    Pose T_parent_child = Pose::Identity();
    Trajectory series;  ///< dynamic: T_parent_child over time
  };
  std::vector<std::string> Chain(const std::string& frame) const;  ///< frame, its parent, ..., the root
  Result<Pose> ToAncestor(const std::string& frame, const std::string& ancestor, TimeNs t) const;

  std::map<std::string, Edge> edges_;  ///< by child frame
};

}  // namespace vlma::bag
