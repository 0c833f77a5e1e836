#pragma once
/// What place recognition needs of a session (ORB features + BoW of its images, ScanContext
/// of the aggregates around its scans), computed once per session: the archive stores it,
/// so an archived session never needs its images again.

#include <cstddef>
#include <vector>

#include "align/features.h"
#include "align/pipeline_options.h"
#include "align/scancontext.h"
#include "align/vocabulary.h"
#include "core/status.h"
#include "io/session.h"

namespace vlma {

/// One image of a session's index: ORB features and (once a vocabulary is applied) BoW.
struct IndexedImage {
  size_t image = 0;        ///< index into session.images
  TimeNs stamp = 0;
  bool reference = false;  ///< a place-recognition keyframe (2 m / 45 deg): database entry
  bool query = false;      ///< a rate-limited (<= 5 Hz) query image
  Features features;
  BowVector bow;           ///< empty until ApplyVocabulary
};

/// One ScanContext of a session's index, of the 2R+1 aggregate around `scan`.
struct IndexedScan {
  size_t scan = 0;         ///< index into session.scans (the aggregate's middle scan)
  TimeNs stamp = 0;        ///< session.scans[scan].stamp
  bool reference = false;  ///< a scan keyframe (motion rule): ScanContext index entry
  bool query = false;      ///< a lidar query (one per lma_stride_s)
  ScanContext descriptor;
};

/// What place recognition needs of a session, computed once (the archive stores it, so a
/// session never needs its images again). Plain value.
struct SessionIndex {
  std::vector<IndexedImage> images;  ///< by increasing stamp
  std::vector<IndexedScan> scans;    ///< by increasing stamp
  std::vector<StageReport> stages;   ///< how it was built ("features", "scancontext")
};

struct IndexOptions {
  bool reference = true;  ///< entries for when the session is a reference
  bool query = true;      ///< entries for when it is a target
  bool images = true;     ///< image features (skipped when the session has no images)
  bool scans = true;      ///< ScanContext descriptors
};

/// Builds the index of a session with options.keyframes, .orb, .aggregate, .scancontext,
/// .lma_stride_s. Images that fail to load are skipped (counted in stages). Errors: invalid
/// options, an empty trajectory.
Result<SessionIndex> IndexSession(const Session& session, const PipelineOptions& options,
                                  const IndexOptions& what = {},
                                  const PipelineProgress& progress = {});

/// Trains a vocabulary on the descriptors of the index's reference images.
Result<Vocabulary> TrainVocabulary(const SessionIndex& index, const VocabularyOptions& options);
/// Fills every image's BoW vector.
void ApplyVocabulary(const Vocabulary& vocabulary, SessionIndex& index);

}  // namespace vlma
