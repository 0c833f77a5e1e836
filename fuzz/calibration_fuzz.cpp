// YAML and the calibration / metadata readers built on it (io/yaml.h, io/calibration.h,
// io/session.h): the OpenCV FileStorage path ("%YAML:1.0" first line) and the yaml-cpp path
// are both reached from the text. The first byte picks the reader.
#include <cstdint>
#include <string>

#include "fuzz/fuzz_input.h"
#include "io/calibration.h"
#include "io/session.h"
#include "io/yaml.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma;
  if (size == 0) return 0;
  const std::uint8_t* body = data + 1;
  const std::size_t n = size - 1;
  switch (data[0] % 6) {
    case 0: {
      const auto node = ParseYaml(std::string(reinterpret_cast<const char*>(body), n), "fuzz.yaml");
      if (node.ok()) {
        for (const auto& [key, value] : node->map) {
          (void)value.AsDouble("fuzz.yaml", key);
          (void)value.AsInt("fuzz.yaml", key);
          (void)value.AsDoubles("fuzz.yaml", key);
        }
      }
      break;
    }
    case 1: (void)ReadCalibration(fuzz::WriteInput(body, n, "calibration.yaml")); break;
    case 2: (void)ReadOpenCvIntrinsics(fuzz::WriteInput(body, n, "intrinsics.yaml")); break;
    case 3: (void)ReadRosCameraInfo(fuzz::WriteInput(body, n, "camera_info.yaml")); break;
    case 4: (void)ReadKalibrCamchain(fuzz::WriteInput(body, n, "camchain.yaml")); break;
    default: (void)ReadMetadata(fuzz::WriteInput(body, n, "metadata.yaml")); break;
  }
  return 0;
}
