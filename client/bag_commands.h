#pragma once
/// The `vlma` commands that read bags (io/bag/): `inspect BAG` and `import bag BAG... --out
/// DIR`, the import flags they share with `upload BAG`, and the upload archive of a bag
/// (converted on the fly into the session tar, one message at a time).
/// Exit codes: 0 ok, 2 bad input.

#include <string>
#include <vector>

#include "client/upload_archive.h"
#include "io/bag/import.h"

namespace CLI {
class App;
}

namespace vlma::cli {

/// The import flags: --image-topic, --cloud-topic, --pose-topic, --trajectory,
/// --camera-info-topic, --calibration, --trajectory-frame, --clouds-in-world, --image-rate,
/// --start, --end. `group` names them in --help.
void AddBagImportOptions(CLI::App& app, bag::ImportOptions& o, const std::string& group);
/// True when any of them was given.
bool BagImportOptionsGiven(const CLI::App& app, const std::string& group);

struct InspectArgs {
  std::vector<std::string> bags;
};
void DefineInspectArgs(CLI::App& app, InspectArgs& a);
int InspectCommand(const InspectArgs& a);

struct ImportBagArgs {
  std::vector<std::string> bags;
  std::string out;
  bool quiet = false;
  bag::ImportOptions options;
};
void DefineImportBagArgs(CLI::App& app, ImportBagArgs& a);
int ImportBagCommand(const ImportBagArgs& a);

/// The upload archive of bags: the session tar ImportBags writes. `summary` (if given) is
/// filled by each pass.
ArchiveSource BagArchiveSource(const std::vector<std::string>& bags, const bag::ImportOptions& options,
                               bag::ImportSummary* summary = nullptr);

}  // namespace vlma::cli
