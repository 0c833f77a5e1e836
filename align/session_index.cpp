#include "align/session_index.h"

#include <map>

#include "align/aggregate_store.h"
#include "align/keyframes.h"
#include "align/pipeline_internal.h"

namespace vlma {
namespace stages {
namespace {

/// Drops the entries whose ok flag is 0, keeping the order.
template <class T>
void KeepOk(std::vector<T>& v, const std::vector<char>& ok) {
  size_t k = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    if (!ok[i]) continue;
    if (k != i) v[k] = std::move(v[i]);  // never self-move (it empties the vectors)
    ++k;
  }
  v.resize(k);
}

/// Index entries from a (session index -> flagged entry) map, stamped from `files`.
template <class Entry>
std::vector<Entry> Entries(std::map<size_t, Entry>& m, const std::vector<StampedFile>& files, size_t Entry::*index) {
  std::vector<Entry> out;
  out.reserve(m.size());
  for (auto& [i, e] : m) {
    e.*index = i;
    e.stamp = files[i].stamp;
    out.push_back(std::move(e));
  }
  return out;
}

/// ORB features of the index's images, in parallel; images that fail to load are dropped.
void ExtractFeatures(const Session& s, const PipelineOptions& o, std::vector<IndexedImage>& images) {
  std::vector<char> ok(images.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t i = 0; i < images.size(); ++i) {
    auto img = s.LoadImage(images[i].image, true);
    if (!img.ok()) continue;
    auto f = ExtractOrb(*img, o.orb);
    if (!f.ok()) continue;
    images[i].features = std::move(f).value();
    ok[i] = 1;
  }
  KeepOk(images, ok);
}

/// ScanContext of the aggregates around the index's scans; empty aggregates are dropped.
void DescribeScans(SessionContext& ctx, const PipelineOptions& o, std::vector<IndexedScan>& scans) {
  std::vector<char> ok(scans.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t i = 0; i < scans.size(); ++i) {
    auto a = ctx.store.Get(scans[i].scan, o.aggregate.radius);
    if (a->aggregate.cloud.empty()) continue;
    auto sc = MakeScanContext(a->aggregate.cloud, o.scancontext);
    if (!sc.ok()) continue;
    scans[i].descriptor = std::move(sc).value();
    ok[i] = 1;
  }
  KeepOk(scans, ok);
}

}  // namespace

Result<SessionIndex> IndexWith(const Session& s, SessionContext& ctx, const PipelineOptions& o, const IndexOptions& what,
                               const PipelineProgress& progress) {
  VLMA_RETURN_IF_ERROR(o.Validate());
  if (s.trajectory.empty()) return InvalidArgument("cannot index a session with an empty trajectory");
  SessionIndex index;
  if (what.images && !s.images.empty()) {
    const auto t0 = Clock::now();
    std::map<size_t, IndexedImage> m;
    if (what.reference) {
      for (size_t i : SelectKeyframes(s, o.keyframes)) m[i].reference = true;
    }
    if (what.query) {
      for (size_t i : SelectImagesByRate(s, o.keyframes.max_image_rate_hz)) m[i].query = true;
    }
    index.images = Entries(m, s.images, &IndexedImage::image);
    const size_t selected = index.images.size();
    ExtractFeatures(s, o, index.images);
    index.stages.push_back({"features", selected, index.images.size(), MsSince(t0)});
  }
  Report(progress, "scancontext", 0.5);
  if (what.scans && !s.scans.empty()) {
    const auto t0 = Clock::now();
    std::map<size_t, IndexedScan> m;
    if (what.reference) {
      for (size_t i : SelectScanKeyframes(s, o.keyframes)) m[i].reference = true;
    }
    if (what.query) {
      for (TimeNs t = s.trajectory.begin_time(); t <= s.trajectory.end_time(); t += FromSeconds(o.lma_stride_s)) {
        m[ctx.store.NearestScan(t)].query = true;
      }
    }
    index.scans = Entries(m, s.scans, &IndexedScan::scan);
    const size_t selected = index.scans.size();
    DescribeScans(ctx, o, index.scans);
    index.stages.push_back({"scancontext", selected, index.scans.size(), MsSince(t0)});
  }
  Report(progress, "indexed", 1.0);
  return index;
}

}  // namespace stages

Result<SessionIndex> IndexSession(const Session& session, const PipelineOptions& options, const IndexOptions& what,
                                  const PipelineProgress& progress) {
  stages::SessionContext ctx(session, options);
  return stages::IndexWith(session, ctx, options, what, progress);
}

Result<Vocabulary> TrainVocabulary(const SessionIndex& index, const VocabularyOptions& options) {
  std::vector<std::vector<Descriptor>> training;
  for (const auto& im : index.images) {
    if (im.reference) training.push_back(im.features.descriptors);
  }
  return Vocabulary::Train(training, options);
}

void ApplyVocabulary(const Vocabulary& vocabulary, SessionIndex& index) {
  for (auto& im : index.images) im.bow = vocabulary.Transform(im.features.descriptors);
}

}  // namespace vlma
