#include "io/calibration.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <optional>

#include <Eigen/SVD>
#include <opencv2/core.hpp>

#include "core/se3.h"
#include "io/yaml.h"

namespace vlma {
namespace {

constexpr double kRotationTolerance = 1e-3;

/// A parsed calibration file: the root mapping and the name used in messages.
struct Doc {
  YamlNode root;
  std::string source;

  std::string At(const YamlNode& node, const std::string& field) const {
    return source + ":" + std::to_string(node.line) + ": field '" + field + "': ";
  }
  Status Missing(const std::string& field) const {
    return InvalidArgument(source + ": missing field '" + field + "'");
  }
  Result<const YamlNode*> Require(const YamlNode& map, const std::string& key) const {
    const YamlNode* node = map.Find(key);
    if (node == nullptr || node->kind == YamlNode::Kind::kNull) return Missing(key);
    return node;
  }
  /// First of several accepted spellings of a key.
  const YamlNode* FindAny(const YamlNode& map, std::initializer_list<const char*> keys, std::string* used) const {
    for (const char* key : keys) {
      if (const YamlNode* node = map.Find(key)) {
        *used = key;
        return node;
      }
    }
    return nullptr;
  }
  Result<std::string> String(const YamlNode& node, const std::string& field) const {
    if (!node.IsScalar()) return InvalidArgument(At(node, field) + "expected a string");
    return node.scalar;
  }
};

Result<Doc> LoadDoc(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(YamlNode root, ReadYamlFile(path.string()));
  if (!root.IsMap()) return InvalidArgument(path.string() + ": expected a YAML mapping at the top level");
  return Doc{std::move(root), path.string()};
}

/// An OpenCV matrix ({rows, cols, [dt,] data}), a ROS one ({rows, cols, data}) or a plain
/// (possibly nested) sequence of numbers.
struct Matrix {
  int rows = 0;
  int cols = 0;
  std::vector<double> data;  ///< row-major
  int line = 0;
};

Result<Matrix> ReadMatrix(const Doc& doc, const YamlNode& node, const std::string& field) {
  Matrix m;
  m.line = node.line;
  if (node.IsSequence()) {
    VLMA_ASSIGN_OR_RETURN(m.data, node.AsDoubles(doc.source, field));
    const bool nested = !node.items.empty() && node.items.front().IsSequence();
    m.rows = nested ? static_cast<int>(node.items.size()) : 1;
    m.cols = m.rows > 0 ? static_cast<int>(m.data.size()) / m.rows : 0;
    if (static_cast<size_t>(m.rows) * m.cols != m.data.size()) {
      return InvalidArgument(doc.At(node, field) + "rows of different lengths");
    }
    return m;
  }
  if (!node.IsMap()) return InvalidArgument(doc.At(node, field) + "expected a matrix (mapping with data, or a sequence)");
  const YamlNode* data = node.Find("data");
  if (data == nullptr) return InvalidArgument(doc.At(node, field) + "matrix has no 'data'");
  VLMA_ASSIGN_OR_RETURN(m.data, data->AsDoubles(doc.source, field + ".data"));
  const YamlNode* rows = node.Find("rows");
  const YamlNode* cols = node.Find("cols");
  if ((rows == nullptr) != (cols == nullptr)) {
    return InvalidArgument(doc.At(node, field) + "matrix needs both 'rows' and 'cols'");
  }
  if (rows != nullptr) {
    VLMA_ASSIGN_OR_RETURN(m.rows, rows->AsInt(doc.source, field + ".rows"));
    VLMA_ASSIGN_OR_RETURN(m.cols, cols->AsInt(doc.source, field + ".cols"));
    if (m.rows < 0 || m.cols < 0 || static_cast<size_t>(m.rows) * static_cast<size_t>(m.cols) != m.data.size()) {
      return InvalidArgument(doc.At(*data, field) + "rows x cols = " + std::to_string(m.rows) + " x " +
                             std::to_string(m.cols) + " but data has " + std::to_string(m.data.size()) + " values");
    }
  } else {
    m.rows = 1;
    m.cols = static_cast<int>(m.data.size());
  }
  if (const YamlNode* dt = node.Find("dt"); dt != nullptr && dt->IsScalar() && dt->scalar != "d" && dt->scalar != "f") {
    return InvalidArgument(doc.At(*dt, field + ".dt") + "unsupported element type '" + dt->scalar + "' (expected d or f)");
  }
  return m;
}

Status ApplyCameraMatrix(const Doc& doc, const Matrix& K, const std::string& field, CameraIntrinsics& cam) {
  const std::string at = doc.source + ":" + std::to_string(K.line) + ": field '" + field + "': ";
  if (K.data.size() != 9) {
    return InvalidArgument(at + "expected 3x3 = 9 values, got " + std::to_string(K.data.size()));
  }
  const auto& k = K.data;
  if (k[3] != 0 || k[6] != 0 || k[7] != 0 || k[8] != 1) {
    return InvalidArgument(at + "not a camera matrix [fx 0 cx; 0 fy cy; 0 0 1]");
  }
  if (std::abs(k[1]) > 1e-9 * std::abs(k[0])) return InvalidArgument(at + "non-zero skew is not supported");
  cam.fx = k[0];
  cam.cx = k[2];
  cam.fy = k[4];
  cam.cy = k[5];
  return Status::Ok();
}

/// Maps a distortion model name onto vlma's camera models.
/// radtan/plumb_bob/rational_polynomial -> pinhole; equidistant/fisheye -> fisheye; none.
enum class Distortion { kRadtan, kEquidistant, kNone };
std::optional<Distortion> DistortionFromName(const std::string& name) {
  if (name == "radtan" || name == "plumb_bob" || name == "rational_polynomial" || name == "pinhole") {
    return Distortion::kRadtan;
  }
  if (name == "equidistant" || name == "fisheye" || name == "equi" || name == "kannala_brandt") {
    return Distortion::kEquidistant;
  }
  if (name == "none") return Distortion::kNone;
  return std::nullopt;
}

/// radtan: k1 k2 p1 p2 [k3 [k4 k5 k6 ...]] (higher terms must be zero);
/// equidistant: k1 k2 k3 k4; none: all zero.
Status ApplyDistortion(const Doc& doc, int line, const std::string& field, Distortion model,
                       const std::vector<double>& d, CameraIntrinsics& cam) {
  const std::string at = doc.source + ":" + std::to_string(line) + ": field '" + field + "': ";
  cam.distortion = {};
  switch (model) {
    case Distortion::kNone:
      for (double v : d) {
        if (v != 0) return InvalidArgument(at + "distortion model is 'none' but coefficients are non-zero");
      }
      return Status::Ok();
    case Distortion::kEquidistant:
      if (d.size() != 4) {
        return InvalidArgument(at + "equidistant distortion needs 4 coefficients (k1 k2 k3 k4), got " +
                               std::to_string(d.size()));
      }
      std::copy(d.begin(), d.end(), cam.distortion.begin());
      return Status::Ok();
    case Distortion::kRadtan:
      if (!d.empty() && d.size() < 4) {
        return InvalidArgument(at + "radtan distortion needs 4 or 5 coefficients (k1 k2 p1 p2 [k3]), got " +
                               std::to_string(d.size()));
      }
      for (size_t i = 5; i < d.size(); ++i) {
        if (d[i] != 0) {
          return InvalidArgument(at + "coefficient " + std::to_string(i) +
                                 " is non-zero: rational / thin-prism terms beyond k3 are not supported");
        }
      }
      std::copy(d.begin(), d.begin() + std::min<size_t>(d.size(), 5), cam.distortion.begin());
      return Status::Ok();
  }
  return Status::Ok();
}

Result<int> ReadSize(const Doc& doc, const YamlNode& node, const std::string& field) {
  VLMA_ASSIGN_OR_RETURN(const int v, node.AsInt(doc.source, field));
  if (v <= 0) return InvalidArgument(doc.At(node, field) + "must be positive, got " + std::to_string(v));
  return v;
}

/// Final check of the assembled intrinsics, naming the camera matrix's line.
Status ValidateCamera(const Doc& doc, const CameraIntrinsics& cam, int line, const std::string& field) {
  const Status s = cam.Validate();
  if (s.ok()) return s;
  return InvalidArgument(doc.source + ":" + std::to_string(line) + ": field '" + field + "': " + s.message());
}

Result<Pose> ReadPose(const Doc& doc, const YamlNode& node, const std::string& field) {
  VLMA_ASSIGN_OR_RETURN(const Matrix m, ReadMatrix(doc, node, field));
  const std::string at = doc.source + ":" + std::to_string(m.line) + ": field '" + field + "': ";
  if (m.data.size() != 16) return InvalidArgument(at + "expected a 4x4 matrix (16 values), got " + std::to_string(m.data.size()));
  Eigen::Matrix4d M;
  for (int i = 0; i < 16; ++i) M(i / 4, i % 4) = m.data[i];
  if (std::abs(M(3, 0)) > 1e-9 || std::abs(M(3, 1)) > 1e-9 || std::abs(M(3, 2)) > 1e-9 || std::abs(M(3, 3) - 1) > 1e-9) {
    return InvalidArgument(at + "last row must be [0 0 0 1]");
  }
  const Eigen::Matrix3d R = M.topLeftCorner<3, 3>();
  const double error = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (error > kRotationTolerance || R.determinant() <= 0) {
    return InvalidArgument(at + "rotation block is not a rotation matrix (orthonormality error " +
                           std::to_string(error) + ")");
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Pose T = Pose::Identity();
  T.linear() = svd.matrixU() * svd.matrixV().transpose();
  T.translation() = M.topRightCorner<3, 1>();
  return T;
}

}  // namespace

Status Calibration::Validate() const {
  if (camera_name.empty()) return InvalidArgument("calibration: camera_name is empty");
  VLMA_RETURN_IF_ERROR(camera.Validate().WithContext("calibration"));
  if (!IsValidPose(T_lidar_camera)) {
    return InvalidArgument("calibration: T_lidar_camera is not a finite rigid transform");
  }
  return Status::Ok();
}

Result<Calibration> ReadCalibration(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const Doc doc, LoadDoc(path));
  const YamlNode& root = doc.root;
  Calibration calib;
  if (const YamlNode* name = root.Find("camera_name")) {
    VLMA_ASSIGN_OR_RETURN(calib.camera_name, doc.String(*name, "camera_name"));
  }
  VLMA_ASSIGN_OR_RETURN(const YamlNode* model_node, doc.Require(root, "camera_model"));
  VLMA_ASSIGN_OR_RETURN(const std::string model, doc.String(*model_node, "camera_model"));
  if (model == "pinhole") {
    calib.camera.model = CameraModel::kPinhole;
  } else if (model == "fisheye") {
    calib.camera.model = CameraModel::kFisheye;
  } else {
    return InvalidArgument(doc.At(*model_node, "camera_model") + "unknown camera model '" + model +
                           "' (expected pinhole or fisheye)");
  }
  VLMA_ASSIGN_OR_RETURN(const YamlNode* dist_model_node, doc.Require(root, "distortion_model"));
  VLMA_ASSIGN_OR_RETURN(const std::string dist_model_name, doc.String(*dist_model_node, "distortion_model"));
  const auto dist_model = dist_model_name == "radtan"        ? std::optional(Distortion::kRadtan)
                          : dist_model_name == "equidistant" ? std::optional(Distortion::kEquidistant)
                          : dist_model_name == "none"        ? std::optional(Distortion::kNone)
                                                             : std::nullopt;
  if (!dist_model) {
    return InvalidArgument(doc.At(*dist_model_node, "distortion_model") + "unknown distortion model '" +
                           dist_model_name + "' (expected radtan, equidistant or none)");
  }
  if ((*dist_model == Distortion::kRadtan && calib.camera.model != CameraModel::kPinhole) ||
      (*dist_model == Distortion::kEquidistant && calib.camera.model != CameraModel::kFisheye)) {
    return InvalidArgument(doc.At(*dist_model_node, "distortion_model") + "'" + dist_model_name +
                           "' does not go with camera_model '" + model + "'");
  }
  VLMA_ASSIGN_OR_RETURN(const YamlNode* w, doc.Require(root, "image_width"));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* h, doc.Require(root, "image_height"));
  VLMA_ASSIGN_OR_RETURN(calib.camera.width, ReadSize(doc, *w, "image_width"));
  VLMA_ASSIGN_OR_RETURN(calib.camera.height, ReadSize(doc, *h, "image_height"));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* k_node, doc.Require(root, "camera_matrix"));
  VLMA_ASSIGN_OR_RETURN(const Matrix K, ReadMatrix(doc, *k_node, "camera_matrix"));
  VLMA_RETURN_IF_ERROR(ApplyCameraMatrix(doc, K, "camera_matrix", calib.camera));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* d_node, doc.Require(root, "distortion_coefficients"));
  VLMA_ASSIGN_OR_RETURN(const Matrix D, ReadMatrix(doc, *d_node, "distortion_coefficients"));
  VLMA_RETURN_IF_ERROR(ApplyDistortion(doc, D.line, "distortion_coefficients", *dist_model, D.data, calib.camera));
  VLMA_RETURN_IF_ERROR(ValidateCamera(doc, calib.camera, K.line, "camera_matrix"));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* t_node, doc.Require(root, "T_lidar_camera"));
  VLMA_ASSIGN_OR_RETURN(calib.T_lidar_camera, ReadPose(doc, *t_node, "T_lidar_camera"));
  VLMA_RETURN_IF_ERROR(calib.Validate().WithContext(doc.source));
  return calib;
}

Status WriteCalibration(const std::filesystem::path& path, const Calibration& calibration) {
  VLMA_RETURN_IF_ERROR(calibration.Validate().WithContext("cannot write '" + path.string() + "'"));
  const CameraIntrinsics& c = calibration.camera;
  const bool fisheye = c.model == CameraModel::kFisheye;
  const char* dist_model = !c.HasDistortion() ? "none" : fisheye ? "equidistant" : "radtan";
  const std::vector<double> D(c.distortion.begin(), c.distortion.begin() + (fisheye ? 4 : 5));
  std::vector<double> T(16);
  for (int i = 0; i < 16; ++i) T[i] = calibration.T_lidar_camera.matrix()(i / 4, i % 4);

  try {
    cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
    fs << "camera_name" << calibration.camera_name;
    fs << "camera_model" << CameraModelName(c.model);
    fs << "distortion_model" << dist_model;
    fs << "image_width" << c.width;
    fs << "image_height" << c.height;
    fs << "camera_matrix" << cv::Mat(cv::Matx33d(c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1));
    fs << "distortion_coefficients" << cv::Mat(1, static_cast<int>(D.size()), CV_64F, const_cast<double*>(D.data()));
    fs << "T_lidar_camera" << cv::Mat(4, 4, CV_64F, T.data());
    const std::string out = fs.releaseAndGetString();
    std::ofstream file(path, std::ios::binary | std::ios::trunc);
    if (!file) return FailedPrecondition("cannot open '" + path.string() + "' for writing");
    file << out;
    file.close();
    if (!file) return DataLoss("error while writing '" + path.string() + "'");
  } catch (const cv::Exception& e) {
    return InvalidArgument("cannot write '" + path.string() + "': " + e.what());
  }
  return Status::Ok();
}

Result<CameraIntrinsics> ReadOpenCvIntrinsics(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const Doc doc, LoadDoc(path));
  const YamlNode& root = doc.root;
  CameraIntrinsics cam;
  Distortion model = Distortion::kRadtan;
  for (const char* key : {"distortion_model", "camera_model"}) {
    const YamlNode* node = root.Find(key);
    if (node == nullptr) continue;
    VLMA_ASSIGN_OR_RETURN(const std::string name, doc.String(*node, key));
    const auto m = DistortionFromName(name);
    if (!m) return InvalidArgument(doc.At(*node, key) + "unknown model '" + name + "'");
    if (*m == Distortion::kEquidistant) model = Distortion::kEquidistant;
  }
  if (const YamlNode* flag = root.Find("fisheye_model"); flag != nullptr) {  // OpenCV's calibration sample
    VLMA_ASSIGN_OR_RETURN(const int fisheye, flag->AsInt(doc.source, "fisheye_model"));
    if (fisheye != 0) model = Distortion::kEquidistant;
  }
  cam.model = model == Distortion::kEquidistant ? CameraModel::kFisheye : CameraModel::kPinhole;
  VLMA_ASSIGN_OR_RETURN(const YamlNode* w, doc.Require(root, "image_width"));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* h, doc.Require(root, "image_height"));
  VLMA_ASSIGN_OR_RETURN(cam.width, ReadSize(doc, *w, "image_width"));
  VLMA_ASSIGN_OR_RETURN(cam.height, ReadSize(doc, *h, "image_height"));
  VLMA_ASSIGN_OR_RETURN(const YamlNode* k_node, doc.Require(root, "camera_matrix"));
  VLMA_ASSIGN_OR_RETURN(const Matrix K, ReadMatrix(doc, *k_node, "camera_matrix"));
  VLMA_RETURN_IF_ERROR(ApplyCameraMatrix(doc, K, "camera_matrix", cam));
  if (const YamlNode* d_node = root.Find("distortion_coefficients")) {
    VLMA_ASSIGN_OR_RETURN(const Matrix D, ReadMatrix(doc, *d_node, "distortion_coefficients"));
    VLMA_RETURN_IF_ERROR(ApplyDistortion(doc, D.line, "distortion_coefficients", model, D.data, cam));
  }
  VLMA_RETURN_IF_ERROR(ValidateCamera(doc, cam, K.line, "camera_matrix"));
  return cam;
}

Result<CameraIntrinsics> ReadRosCameraInfo(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const Doc doc, LoadDoc(path));
  const YamlNode& root = doc.root;
  CameraIntrinsics cam;
  std::string key;
  const YamlNode* w = doc.FindAny(root, {"image_width", "width"}, &key);
  if (w == nullptr) return doc.Missing("image_width");
  VLMA_ASSIGN_OR_RETURN(cam.width, ReadSize(doc, *w, key));
  const YamlNode* h = doc.FindAny(root, {"image_height", "height"}, &key);
  if (h == nullptr) return doc.Missing("image_height");
  VLMA_ASSIGN_OR_RETURN(cam.height, ReadSize(doc, *h, key));

  Distortion model = Distortion::kRadtan;
  if (const YamlNode* m = root.Find("distortion_model")) {
    VLMA_ASSIGN_OR_RETURN(const std::string name, doc.String(*m, "distortion_model"));
    if (name != "plumb_bob" && name != "rational_polynomial" && name != "equidistant") {
      return InvalidArgument(doc.At(*m, "distortion_model") + "unsupported '" + name +
                             "' (expected plumb_bob, rational_polynomial or equidistant)");
    }
    model = *DistortionFromName(name);
  }
  cam.model = model == Distortion::kEquidistant ? CameraModel::kFisheye : CameraModel::kPinhole;

  const YamlNode* k_node = doc.FindAny(root, {"camera_matrix", "K", "k"}, &key);
  if (k_node == nullptr) return doc.Missing("camera_matrix");
  VLMA_ASSIGN_OR_RETURN(const Matrix K, ReadMatrix(doc, *k_node, key));
  VLMA_RETURN_IF_ERROR(ApplyCameraMatrix(doc, K, key, cam));
  if (const YamlNode* d_node = doc.FindAny(root, {"distortion_coefficients", "D", "d"}, &key)) {
    VLMA_ASSIGN_OR_RETURN(const Matrix D, ReadMatrix(doc, *d_node, key));
    VLMA_RETURN_IF_ERROR(ApplyDistortion(doc, D.line, key, model, D.data, cam));
  }
  VLMA_RETURN_IF_ERROR(ValidateCamera(doc, cam, K.line, "camera_matrix"));
  return cam;
}

Result<Calibration> ReadKalibrCamchain(const std::filesystem::path& path, const std::string& camera) {
  VLMA_ASSIGN_OR_RETURN(const Doc doc, LoadDoc(path));
  const YamlNode* cam_node = doc.root.Find(camera);
  if (cam_node == nullptr || !cam_node->IsMap()) {
    std::string have;
    for (const auto& [k, v] : doc.root.map) have += (have.empty() ? "" : ", ") + k;
    return NotFound(doc.source + ": no camera '" + camera + "' (file has: " + have + ")");
  }
  const YamlNode& c = *cam_node;
  const std::string p = camera + ".";
  Calibration calib;
  calib.camera_name = camera;

  VLMA_ASSIGN_OR_RETURN(const YamlNode* model_node, doc.Require(c, "camera_model"));
  VLMA_ASSIGN_OR_RETURN(const std::string model, doc.String(*model_node, p + "camera_model"));
  if (model != "pinhole") {
    return InvalidArgument(doc.At(*model_node, p + "camera_model") + "unsupported camera model '" + model +
                           "' (only pinhole)");
  }
  VLMA_ASSIGN_OR_RETURN(const YamlNode* dm_node, doc.Require(c, "distortion_model"));
  VLMA_ASSIGN_OR_RETURN(const std::string dist_name, doc.String(*dm_node, p + "distortion_model"));
  Distortion dist;
  if (dist_name == "radtan") {
    dist = Distortion::kRadtan;
  } else if (dist_name == "equidistant") {
    dist = Distortion::kEquidistant;
  } else {
    return InvalidArgument(doc.At(*dm_node, p + "distortion_model") + "unsupported distortion model '" +
                           dist_name + "' (expected radtan or equidistant)");
  }
  calib.camera.model = dist == Distortion::kEquidistant ? CameraModel::kFisheye : CameraModel::kPinhole;

  VLMA_ASSIGN_OR_RETURN(const YamlNode* in_node, doc.Require(c, "intrinsics"));
  VLMA_ASSIGN_OR_RETURN(const std::vector<double> in, in_node->AsDoubles(doc.source, p + "intrinsics"));
  if (in.size() != 4) {
    return InvalidArgument(doc.At(*in_node, p + "intrinsics") + "expected [fu, fv, pu, pv], got " +
                           std::to_string(in.size()) + " values");
  }
  calib.camera.fx = in[0];
  calib.camera.fy = in[1];
  calib.camera.cx = in[2];
  calib.camera.cy = in[3];

  VLMA_ASSIGN_OR_RETURN(const YamlNode* res_node, doc.Require(c, "resolution"));
  if (!res_node->IsSequence() || res_node->items.size() != 2) {
    return InvalidArgument(doc.At(*res_node, p + "resolution") + "expected [width, height]");
  }
  VLMA_ASSIGN_OR_RETURN(calib.camera.width, ReadSize(doc, res_node->items[0], p + "resolution[0]"));
  VLMA_ASSIGN_OR_RETURN(calib.camera.height, ReadSize(doc, res_node->items[1], p + "resolution[1]"));

  if (const YamlNode* d_node = c.Find("distortion_coeffs")) {
    VLMA_ASSIGN_OR_RETURN(const std::vector<double> d, d_node->AsDoubles(doc.source, p + "distortion_coeffs"));
    VLMA_RETURN_IF_ERROR(ApplyDistortion(doc, d_node->line, p + "distortion_coeffs", dist, d, calib.camera));
  }
  VLMA_RETURN_IF_ERROR(ValidateCamera(doc, calib.camera, in_node->line, p + "intrinsics"));
  if (const YamlNode* t_node = c.Find("T_cam_imu")) {
    VLMA_ASSIGN_OR_RETURN(const Pose T_cam_imu, ReadPose(doc, *t_node, p + "T_cam_imu"));
    calib.T_lidar_camera = T_cam_imu.inverse();
  }
  VLMA_RETURN_IF_ERROR(calib.Validate().WithContext(doc.source));
  return calib;
}

}  // namespace vlma
