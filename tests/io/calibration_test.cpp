#include "io/calibration.h"

#include <functional>

#include <opencv2/core.hpp>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "test_util.h"

namespace vlma {
namespace {

using test::DataDir;
using test::TempDir;
using test::WriteFile;

Calibration SampleCalibration(CameraModel model) {
  Calibration c;
  c.camera_name = "cam0";
  c.camera.model = model;
  c.camera.width = 640;
  c.camera.height = 480;
  c.camera.fx = 500.25;
  c.camera.fy = 499.75;
  c.camera.cx = 320.5;
  c.camera.cy = 240.125;
  c.camera.distortion = model == CameraModel::kFisheye ? std::array<double, 5>{-0.01, 0.002, -0.0003, 0.00004, 0}
                                                       : std::array<double, 5>{-0.28, 0.07, 1e-4, -2e-4, 0.01};
  c.T_lidar_camera = MakePose(Eigen::Vector3d(0.1, -0.05, 0.2), 0.01, -1.5, 0.02);
  return c;
}

void ExpectSameCalibration(const Calibration& a, const Calibration& b) {
  EXPECT_EQ(a.camera_name, b.camera_name);
  EXPECT_EQ(a.camera.model, b.camera.model);
  EXPECT_EQ(a.camera.width, b.camera.width);
  EXPECT_EQ(a.camera.height, b.camera.height);
  EXPECT_EQ(a.camera.fx, b.camera.fx);
  EXPECT_EQ(a.camera.fy, b.camera.fy);
  EXPECT_EQ(a.camera.cx, b.camera.cx);
  EXPECT_EQ(a.camera.cy, b.camera.cy);
  EXPECT_EQ(a.camera.distortion, b.camera.distortion);
  EXPECT_TRUE(a.T_lidar_camera.isApprox(b.T_lidar_camera, 1e-14));
}

TEST(Calibration, ReadsSampleFile) {
  auto c = ReadCalibration(DataDir() / "calibration.yaml");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->camera_name, "front_left");
  EXPECT_EQ(c->camera.model, CameraModel::kPinhole);
  EXPECT_EQ(c->camera.width, 640);
  EXPECT_EQ(c->camera.fx, 525.5);
  EXPECT_EQ(c->camera.cy, 239.5);
  EXPECT_EQ(c->camera.distortion[4], -0.0091);
  // Camera z (optical axis) is lidar x (forward).
  EXPECT_TRUE((c->T_lidar_camera.linear() * Eigen::Vector3d::UnitZ()).isApprox(Eigen::Vector3d::UnitX()));
  EXPECT_EQ(c->T_lidar_camera.translation(), Eigen::Vector3d(0.12, 0.05, -0.08));
}

TEST(Calibration, RoundTripsEveryModel) {
  TempDir dir;
  for (auto model : {CameraModel::kPinhole, CameraModel::kFisheye}) {
    for (bool distorted : {true, false}) {
      Calibration c = SampleCalibration(model);
      if (!distorted) c.camera.distortion = {};
      ASSERT_TRUE(WriteCalibration(dir / "c.yaml", c).ok());
      auto back = ReadCalibration(dir / "c.yaml");
      ASSERT_TRUE(back.ok()) << back.status().ToString() << "\n" << test::ReadFile(dir / "c.yaml");
      ExpectSameCalibration(*back, c);
    }
  }
}

TEST(Calibration, WritesTheDocumentedLayout) {
  Calibration c;
  c.camera.width = 640;
  c.camera.height = 480;
  c.camera.fx = c.camera.fy = 500;
  c.camera.cx = 320;
  c.camera.cy = 240;
  c.camera.distortion = {0.1, -0.2, 0, 0, 1e-5};
  c.T_lidar_camera.translation() = Eigen::Vector3d(0.1, 0, 0);
  TempDir dir;
  ASSERT_TRUE(WriteCalibration(dir / "c.yaml", c).ok());
  // cv::FileStorage writes it: the header, the documented keys in order, matrices tagged.
  const std::string text = test::ReadFile(dir / "c.yaml");
  EXPECT_EQ(text.rfind("%YAML:1.0\n", 0), 0u) << text;
  std::size_t at = 0;
  for (const char* key : {"camera_name: cam0\n", "camera_model: pinhole\n", "distortion_model: radtan\n",
                          "image_width: 640\n", "image_height: 480\n", "camera_matrix: !!opencv-matrix",
                          "distortion_coefficients: !!opencv-matrix", "T_lidar_camera: !!opencv-matrix"}) {
    const std::size_t next = text.find(key, at);
    EXPECT_NE(next, std::string::npos) << key << " (in order) in\n" << text;
    if (next != std::string::npos) at = next;
  }
  auto back = ReadCalibration(dir / "c.yaml");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->camera.distortion, c.camera.distortion);  // exact: %.17g
  EXPECT_EQ(back->T_lidar_camera.matrix(), c.T_lidar_camera.matrix());
}

TEST(Calibration, OpenCvFileStorageReadsWhatWeWrite) {
  TempDir dir;
  Calibration c = SampleCalibration(CameraModel::kFisheye);
  c.camera_name = "left cam: \"A\"";
  ASSERT_TRUE(WriteCalibration(dir / "c.yaml", c).ok());
  cv::FileStorage fs((dir / "c.yaml").string(), cv::FileStorage::READ);
  ASSERT_TRUE(fs.isOpened());
  cv::Mat K, D, T;
  fs["camera_matrix"] >> K;
  fs["distortion_coefficients"] >> D;
  fs["T_lidar_camera"] >> T;
  EXPECT_EQ(K.at<double>(0, 0), c.camera.fx);
  EXPECT_EQ(K.at<double>(1, 2), c.camera.cy);
  EXPECT_EQ(D.cols, 4);
  EXPECT_EQ(D.at<double>(0, 3), c.camera.distortion[3]);
  EXPECT_EQ(T.at<double>(2, 3), c.T_lidar_camera.translation().z());
  EXPECT_EQ(static_cast<int>(fs["image_height"]), 480);
  EXPECT_EQ(static_cast<std::string>(fs["camera_model"]), "fisheye");
  EXPECT_EQ(static_cast<std::string>(fs["camera_name"]), c.camera_name);
  auto back = ReadCalibration(dir / "c.yaml");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->camera_name, c.camera_name);
}

TEST(Calibration, ErrorsNameFieldAndLine) {
  TempDir dir;
  const std::string good = test::ReadFile(DataDir() / "calibration.yaml");
  const auto with = [&](const std::string& from, const std::string& to) {
    std::string text = good;
    const size_t at = text.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    if (at != std::string::npos) text.replace(at, from.size(), to);
    WriteFile(dir / "calibration.yaml", text);
    return ReadCalibration(dir / "calibration.yaml").status();
  };
  const auto expect = [&](const std::string& from, const std::string& to, const std::string& needle) {
    const Status s = with(from, to);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument) << to;
    EXPECT_NE(s.message().find(needle), std::string::npos) << s.message();
  };
  expect("camera_model: pinhole", "camera_model: orthographic", "calibration.yaml:3: field 'camera_model': unknown camera model");
  expect("distortion_model: radtan", "distortion_model: equidistant", ":4: field 'distortion_model': 'equidistant' does not go");
  expect("distortion_model: radtan", "distortion_model: kb8", ":4: field 'distortion_model': unknown distortion model");
  expect("image_width: 640", "image_width: -640", ":5: field 'image_width': must be positive");
  expect("image_height: 480", "image_height: tall", ":6: field 'image_height': not an integer 'tall'");
  expect("525.5, 0, 319.75", "525.5, 0, 319.75, 1", ":7: field 'camera_matrix': rows x cols = 3 x 3 but data has 10 values");
  expect("525.5, 0, 319.75", "nan, 0, 319.75", ":7: field 'camera_matrix.data[0]': not a finite number");
  expect("525.5, 0, 319.75", "525.5, 0, 919.75", ":7: field 'camera_matrix': camera principal point");
  expect("525.5, 0, 319.75", "525.5, 2, 319.75", ":7: field 'camera_matrix': non-zero skew");
  expect("0, 0, 1]}\ndist", "0, 1, 1]}\ndist", ":7: field 'camera_matrix': not a camera matrix");
  expect("cols: 5, dt: d, data: [-0.281, 0.0742, 0.00019, -0.00018, -0.0091]", "cols: 3, dt: d, data: [-0.281, 0.0742, 0.00019]",
         ":8: field 'distortion_coefficients': radtan distortion needs 4 or 5");
  expect("-1, 0, 0, 0.05", "-2, 0, 0, 0.05", ":9: field 'T_lidar_camera': rotation block is not a rotation");
  expect("0, 0, 0, 1]}", "0, 0, 1, 1]}", ":9: field 'T_lidar_camera': last row must be [0 0 0 1]");
  expect("dt: d, data: [0, 0, 1", "dt: u, data: [0, 0, 1", ":9: field 'T_lidar_camera.dt': unsupported element type");
  expect("T_lidar_camera", "T_lidar_cam", "missing field 'T_lidar_camera'");
  expect("image_height: 480\n", "image_height: 480\nimage_width: 1\n", ":7: duplicate key 'image_width' (first at line 5)");
  EXPECT_EQ(ReadCalibration(dir / "absent.yaml").status().code(), StatusCode::kNotFound);
}

TEST(Calibration, SurvivesTruncationAndGarbage) {
  TempDir dir;
  const std::string good = test::ReadFile(DataDir() / "calibration.yaml");
  for (size_t cut = 0; cut + 1 < good.size(); cut += 7) {
    WriteFile(dir / "t.yaml", good.substr(0, cut));
    EXPECT_FALSE(ReadCalibration(dir / "t.yaml").ok()) << cut;
  }
  for (unsigned seed = 0; seed < 40; ++seed) {
    WriteFile(dir / "g.yaml", test::RandomBytes(300, seed));
    EXPECT_FALSE(ReadCalibration(dir / "g.yaml").ok());
    WriteFile(dir / "m.yaml", test::Mutate(good, 4, seed));
    (void)ReadCalibration(dir / "m.yaml").ok();
    (void)ReadOpenCvIntrinsics(dir / "m.yaml").ok();
    (void)ReadRosCameraInfo(dir / "m.yaml").ok();
    (void)ReadKalibrCamchain(dir / "m.yaml").ok();
  }
}

TEST(Calibration, EveryReaderSurvivesDamagedSamples) {
  TempDir dir;
  using Reader = std::function<Status(const std::filesystem::path&)>;
  const std::pair<const char*, Reader> cases[] = {
      {"calibration.yaml", [](const auto& p) { return ReadCalibration(p).status(); }},
      {"opencv_calibration.yaml", [](const auto& p) { return ReadOpenCvIntrinsics(p).status(); }},
      {"opencv_fisheye.yaml", [](const auto& p) { return ReadOpenCvIntrinsics(p).status(); }},
      {"ros_camera_info.yaml", [](const auto& p) { return ReadRosCameraInfo(p).status(); }},
      {"ros_camera_info_equidistant.yaml", [](const auto& p) { return ReadRosCameraInfo(p).status(); }},
      {"kalibr_camchain.yaml", [](const auto& p) { return ReadKalibrCamchain(p, "cam1").status(); }},
  };
  for (const auto& [name, read] : cases) {
    ASSERT_TRUE(read(DataDir() / name).ok()) << name;
    const std::string good = test::ReadFile(DataDir() / name);
    for (size_t cut = 0; cut < good.size(); cut += 11) {
      WriteFile(dir / "t.yaml", good.substr(0, cut));
      const Status s = read(dir / "t.yaml");
      if (cut < 30) {
        EXPECT_FALSE(s.ok()) << name << " cut at " << cut;
      }
      if (!s.ok()) {
        EXPECT_NE(s.message().find("t.yaml"), std::string::npos) << s.message();
      }
    }
    for (unsigned seed = 0; seed < 20; ++seed) {
      WriteFile(dir / "g.yaml", test::RandomBytes(200 + seed, seed));
      EXPECT_FALSE(read(dir / "g.yaml").ok()) << name;
      WriteFile(dir / "m.yaml", test::Mutate(good, 3, seed));
      (void)read(dir / "m.yaml");  // any result, never a crash
    }
  }
}

TEST(Calibration, WriteRejectsInvalid) {
  Calibration c = SampleCalibration(CameraModel::kPinhole);
  c.camera.fx = -1;
  TempDir dir;
  EXPECT_FALSE(WriteCalibration(dir / "c.yaml", c).ok());
  c = SampleCalibration(CameraModel::kPinhole);
  c.T_lidar_camera.matrix()(0, 0) = 3;
  EXPECT_FALSE(c.Validate().ok());
  c = SampleCalibration(CameraModel::kPinhole);
  c.camera_name.clear();
  EXPECT_FALSE(c.Validate().ok());
}

// ---------------------------------------------------------------- OpenCV

TEST(OpenCvIntrinsics, ReadsCalibrationSampleOutput) {
  auto cam = ReadOpenCvIntrinsics(DataDir() / "opencv_calibration.yaml");
  ASSERT_TRUE(cam.ok()) << cam.status().ToString();
  EXPECT_EQ(cam->model, CameraModel::kPinhole);
  EXPECT_EQ(cam->width, 1280);
  EXPECT_EQ(cam->height, 720);
  EXPECT_DOUBLE_EQ(cam->fx, 912.37731903567153);
  EXPECT_DOUBLE_EQ(cam->cy, 359.5);
  EXPECT_DOUBLE_EQ(cam->distortion[0], 0.10823174531519340);
  EXPECT_DOUBLE_EQ(cam->distortion[4], 0.11734502284812212);
}

TEST(OpenCvIntrinsics, ReadsFisheyeAndOwnFormat) {
  auto fisheye = ReadOpenCvIntrinsics(DataDir() / "opencv_fisheye.yaml");
  ASSERT_TRUE(fisheye.ok()) << fisheye.status().ToString();
  EXPECT_EQ(fisheye->model, CameraModel::kFisheye);
  EXPECT_DOUBLE_EQ(fisheye->distortion[3], 6.0e-4);
  auto own = ReadOpenCvIntrinsics(DataDir() / "calibration.yaml");
  ASSERT_TRUE(own.ok()) << own.status().ToString();
  EXPECT_EQ(own->fx, 525.5);
}

TEST(OpenCvIntrinsics, Errors) {
  TempDir dir;
  WriteFile(dir / "a.yaml", "%YAML:1.0\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n"
                           "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0. ]\n");
  Status s = ReadOpenCvIntrinsics(dir / "a.yaml").status();
  EXPECT_NE(s.message().find("a.yaml:8: field 'camera_matrix': rows x cols = 3 x 3 but data has 8 values"),
            std::string::npos)
      << s.message();
  WriteFile(dir / "b.yaml", "image_width: 640\ncamera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n");
  EXPECT_NE(ReadOpenCvIntrinsics(dir / "b.yaml").status().message().find("missing field 'image_height'"),
            std::string::npos);
  WriteFile(dir / "c.yaml", "image_width: 640\nimage_height: 480\ndistortion_model: fisheye\n"
                           "camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_coefficients: [0.1, 0.2]\n");
  s = ReadOpenCvIntrinsics(dir / "c.yaml").status();
  EXPECT_NE(s.message().find("c.yaml:5: field 'distortion_coefficients': equidistant distortion needs 4"),
            std::string::npos)
      << s.message();
}

// ---------------------------------------------------------------- ROS

TEST(RosCameraInfo, ReadsPlumbBob) {
  auto cam = ReadRosCameraInfo(DataDir() / "ros_camera_info.yaml");
  ASSERT_TRUE(cam.ok()) << cam.status().ToString();
  EXPECT_EQ(cam->model, CameraModel::kPinhole);
  EXPECT_EQ(cam->width, 640);
  EXPECT_EQ(cam->fx, 431.2);
  EXPECT_EQ(cam->cy, 236.7);
  EXPECT_EQ(cam->distortion, (std::array<double, 5>{-0.3312, 0.1094, -0.00041, 0.00022, 0.0}));
}

TEST(RosCameraInfo, ReadsEquidistantAndRational) {
  auto fisheye = ReadRosCameraInfo(DataDir() / "ros_camera_info_equidistant.yaml");
  ASSERT_TRUE(fisheye.ok()) << fisheye.status().ToString();
  EXPECT_EQ(fisheye->model, CameraModel::kFisheye);
  EXPECT_EQ(fisheye->distortion[1], 0.04563);
  TempDir dir;
  const std::string head = "image_width: 640\nimage_height: 480\ncamera_name: c\n"
                           "camera_matrix: {rows: 3, cols: 3, data: [400, 0, 320, 0, 400, 240, 0, 0, 1]}\n"
                           "distortion_model: rational_polynomial\n";
  WriteFile(dir / "r.yaml", head + "distortion_coefficients: {rows: 1, cols: 8, data: [0.1, 0.01, 0, 0, 0.001, 0, 0, 0]}\n");
  auto r = ReadRosCameraInfo(dir / "r.yaml");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->distortion[4], 0.001);
  WriteFile(dir / "r8.yaml", head + "distortion_coefficients: {rows: 1, cols: 8, data: [0.1, 0.01, 0, 0, 0.001, 0.5, 0, 0]}\n");
  const Status s = ReadRosCameraInfo(dir / "r8.yaml").status();
  EXPECT_NE(s.message().find("r8.yaml:6: field 'distortion_coefficients': coefficient 5 is non-zero"), std::string::npos)
      << s.message();
  WriteFile(dir / "u.yaml", "image_width: 640\nimage_height: 480\ndistortion_model: fov\nK: [1, 0, 1, 0, 1, 1, 0, 0, 1]\n");
  EXPECT_NE(ReadRosCameraInfo(dir / "u.yaml").status().message().find("u.yaml:3: field 'distortion_model'"),
            std::string::npos);
  WriteFile(dir / "k.yaml", "width: 64\nheight: 48\nK: [40, 0, 32, 0, 40, 24, 0, 0, 1]\nD: []\n");
  auto k = ReadRosCameraInfo(dir / "k.yaml");
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  EXPECT_EQ(k->width, 64);
  EXPECT_FALSE(k->HasDistortion());
}

// ---------------------------------------------------------------- Kalibr

TEST(Kalibr, ReadsRadtanCameraAndInvertsTCamImu) {
  auto c = ReadKalibrCamchain(DataDir() / "kalibr_camchain.yaml");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->camera_name, "cam0");
  EXPECT_EQ(c->camera.model, CameraModel::kPinhole);
  EXPECT_EQ(c->camera.width, 752);
  EXPECT_EQ(c->camera.height, 480);
  EXPECT_EQ(c->camera.fx, 458.654);
  EXPECT_EQ(c->camera.cy, 248.375);
  EXPECT_EQ(c->camera.distortion, (std::array<double, 5>{-0.2834081, 0.07395907, 0.00019359, 1.76187114e-05, 0}));
  // T_lidar_camera = inv(T_cam_imu): its translation is -R^T t.
  EXPECT_TRUE(c->T_lidar_camera.translation().isApprox(Eigen::Vector3d(-0.009497610455740223, -0.02183609731051578,
                                                                       -0.06466583526002506),
                                                       1e-9));
  EXPECT_TRUE(IsValidPose(c->T_lidar_camera));
}

TEST(Kalibr, ReadsEquidistantCameraAndReportsMissingOnes) {
  auto c = ReadKalibrCamchain(DataDir() / "kalibr_camchain.yaml", "cam1");
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->camera.model, CameraModel::kFisheye);
  EXPECT_EQ(c->camera.distortion[3], 0.0102);
  const Status s = ReadKalibrCamchain(DataDir() / "kalibr_camchain.yaml", "cam2").status();
  EXPECT_EQ(s.code(), StatusCode::kNotFound);
  EXPECT_NE(s.message().find("no camera 'cam2' (file has: cam0, cam1)"), std::string::npos) << s.message();
}

TEST(Kalibr, Errors) {
  TempDir dir;
  const std::string good = test::ReadFile(DataDir() / "kalibr_camchain.yaml");
  const auto with = [&](const std::string& from, const std::string& to) {
    std::string text = good;
    text.replace(text.find(from), from.size(), to);
    WriteFile(dir / "k.yaml", text);
    return ReadKalibrCamchain(dir / "k.yaml").status();
  };
  EXPECT_NE(with("camera_model: pinhole", "camera_model: omni").message().find("k.yaml:8: field 'cam0.camera_model': unsupported"),
            std::string::npos);
  EXPECT_NE(with("distortion_model: radtan", "distortion_model: fov").message().find("field 'cam0.distortion_model'"),
            std::string::npos);
  EXPECT_NE(with("intrinsics: [458.654, 457.296, 367.215, 248.375]", "intrinsics: [458.654, 457.296, 367.215]")
                .message()
                .find("field 'cam0.intrinsics': expected [fu, fv, pu, pv]"),
            std::string::npos);
  EXPECT_NE(with("resolution: [752, 480]", "resolution: [752]").message().find("field 'cam0.resolution'"),
            std::string::npos);
  EXPECT_NE(with("- [0.0, 0.0, 0.0, 1.0]", "- [0.0, 0.0, 0.5, 1.0]").message().find("field 'cam0.T_cam_imu': last row"),
            std::string::npos);
  EXPECT_NE(with("458.654, 457.296", "458.654, -457.296").message().find("field 'cam0.intrinsics'"), std::string::npos);
}

}  // namespace
}  // namespace vlma
