#include "calib_studio.hpp"

#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "calib_render.hpp"
#include "calib_solve.hpp"
#include "cli.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::tools {

namespace {

constexpr double kPi = 3.14159265358979323846;

Eigen::Isometry3d pose(const Eigen::Vector3d& x, const Eigen::Vector3d& y, const Eigen::Vector3d& origin) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear().col(0) = x;
  t.linear().col(1) = y;
  t.linear().col(2) = x.cross(y);
  t.translation() = origin;
  return t;
}

}  // namespace

StudioTargets studio_targets() {
  StudioTargets st;
  {
    BoardSpec b{9, 7, 0.07, 0.0525, "DICT_4X4_250", 200};
    st.intrinsics_board.name = "board-9x7-70mm";
    st.intrinsics_board.world_placed = false;
    st.intrinsics_board.faces.push_back(make_face("board", b, Eigen::Isometry3d::Identity()));
  }
  {
    // The floor mat: boards lying on the floor at known places, seen from
    // above the right way round (board x = world x, board y = world -y,
    // board z into the floor): one in the centre and one near each corner of
    // the active area, so that the overhead camera sees targets across its
    // whole image (a small central board leaves its tilt and its sideways
    // position entangled).
    st.floor_board.name = "floor-mat-5-boards";
    st.floor_board.world_placed = true;
    BoardSpec centre{8, 8, 0.2, 0.15, "DICT_4X4_250", 100};
    st.floor_board.faces.push_back(make_face("centre", centre, pose({1, 0, 0}, {0, -1, 0}, {-0.8, 0.8, 0.0})));
    int first_id = centre.first_marker_id + centre.marker_count();
    const double cx[] = {1.6, -1.6, -1.6, 1.6}, cy[] = {1.6, 1.6, -1.6, -1.6};
    const char* names[] = {"ne", "nw", "sw", "se"};
    for (int i = 0; i < 4; ++i) {
      BoardSpec b{5, 5, 0.3, 0.225, "DICT_4X4_250", first_id};
      first_id += b.marker_count();
      st.floor_board.faces.push_back(make_face(names[i], b, pose({1, 0, 0}, {0, -1, 0}, {cx[i] - 0.75, cy[i] + 0.75, 0.0})));
    }
  }
  {
    st.tower.name = "box-1.6x1.6x2.0m";
    st.tower.world_placed = false;
    st.tower.on_floor = true;
    const double half = 0.8, height = 2.0;
    const BoardSpec side{4, 5, 0.4, 0.3, "DICT_4X4_250", 0};
    const struct {
      const char* name;
      Eigen::Vector3d normal;
    } sides[] = {{"east", {1, 0, 0}}, {"north", {0, 1, 0}}, {"west", {-1, 0, 0}}, {"south", {0, -1, 0}}};
    int first_id = 0;
    for (const auto& s : sides) {
      // Board z into the box, y down, so that from outside it reads upright.
      const Eigen::Vector3d y(0, 0, -1);
      const Eigen::Vector3d z = -s.normal;
      const Eigen::Vector3d x = y.cross(z);
      const Eigen::Vector3d origin = s.normal * half - x * half + Eigen::Vector3d(0, 0, height);
      BoardSpec b = side;
      b.first_marker_id = first_id;
      first_id += b.marker_count();
      st.tower.faces.push_back(make_face(s.name, b, pose(x, y, origin)));
    }
    BoardSpec top{8, 8, 0.2, 0.15, "DICT_4X4_250", first_id};
    st.tower.faces.push_back(make_face("top", top, pose({1, 0, 0}, {0, -1, 0}, {-half, half, height})));
    // Walked around the active area: near the centre, then near each corner,
    // turned a little each time. The solver is told none of these poses;
    // seeing the object at several places across each image is what keeps a
    // camera's tilt and its sideways position apart.
    const double places[][3] = {{0.15, -0.1, 12}, {1.2, 1.1, -20}, {-1.1, 1.2, 35}, {-1.2, -1.1, 5}, {1.1, -1.2, 50}};
    for (const auto& p : places) {
      Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
      t.linear() = Eigen::AngleAxisd(p[2] * kPi / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      t.translation() = Eigen::Vector3d(p[0], p[1], 0.0);
      st.world_T_tower.push_back(t);
    }
  }
  return st;
}

Status write_studio_set(const Rig& truth, const std::string& set_dir, const StudioRenderOptions& options) {
  const StudioTargets st = studio_targets();
  const long total = static_cast<long>(truth.cameras.size() * (options.views + 1 + st.world_T_tower.size()));
  ProgressBar bar("render targets", options.progress ? total : 0);
  long done = 0;
  auto save_png = [](const std::string& path, const cv::Mat& img) -> Status {
    std::vector<unsigned char> buf;
    if (!cv::imencode(".png", img, buf)) return make_error(path, "", "PNG encoding failed");
    return hal::write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(buf.data()), buf.size()));
  };
  const std::string idir = set_dir + "/intrinsics";
  if (auto s = hal::make_directories(idir); !s) return s;
  if (auto s = hal::write_file_atomic(idir + "/board.target", format_target(st.intrinsics_board)); !s) return s;

  auto floor_faces = render_faces(st.floor_board, Eigen::Isometry3d::Identity());
  if (!floor_faces) return floor_faces.error();
  std::vector<std::vector<RenderFace>> tower_faces;
  for (const auto& world_T_tower : st.world_T_tower) {
    auto faces = render_faces(st.tower, world_T_tower);
    if (!faces) return faces.error();
    // Simple shading: sides a little darker than the top.
    for (auto& f : *faces) f.gain = f.world_T_board.linear().col(2).z() < -0.5 ? 1.0 : 0.85;
    tower_faces.push_back(std::move(*faces));
  }
  const BoardSpec& ib = st.intrinsics_board.faces[0].board;
  const Eigen::Vector3d board_centre(ib.squares_x * ib.square_m / 2, ib.squares_y * ib.square_m / 2, 0);
  // Where the board centre goes in the image, as fractions of width/height:
  // the centre, the four corners, the four edges, then random places.
  const double spots[][2] = {{0.5, 0.5}, {0.2, 0.2}, {0.8, 0.2}, {0.2, 0.8}, {0.8, 0.8},
                             {0.5, 0.2}, {0.5, 0.8}, {0.2, 0.5}, {0.8, 0.5}};
  std::mt19937_64 rng(options.seed);
  std::uniform_real_distribution<double> uni(0.0, 1.0);

  for (size_t ci = 0; ci < truth.cameras.size(); ++ci) {
    const Camera& cam = truth.cameras[ci];
    const RayTable rays = make_ray_table(cam, options.supersample);
    // Intrinsics views, rendered in the camera frame.
    Camera cam_local = cam;
    cam_local.world_T_camera = Eigen::Isometry3d::Identity();
    const std::string cdir = idir + "/" + cam.name;
    if (auto s = hal::make_directories(cdir); !s) return s;
    for (int v = 0; v < options.views; ++v) {
      double fu, fv;
      if (v < 9) {
        fu = spots[v][0];
        fv = spots[v][1];
      } else {
        fu = 0.15 + 0.7 * uni(rng);
        fv = 0.15 + 0.7 * uni(rng);
      }
      // Board about 45-70 % of the image width, tilted 20-40 degrees about
      // alternating axes (tilt is what pins the focal length down).
      const double frac = 0.45 + 0.25 * uni(rng);
      const double depth = cam.intrinsics.fx * ib.squares_x * ib.square_m / (frac * cam.intrinsics.width);
      const double tilt_a = (20 + 20 * uni(rng)) * kPi / 180 * ((v & 1) ? 1 : -1);
      const double tilt_b = (10 + 25 * uni(rng)) * kPi / 180 * ((v & 2) ? 1 : -1);
      const double roll = (uni(rng) - 0.5) * 30 * kPi / 180;
      Eigen::Matrix3d r = (Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()) *
                           Eigen::AngleAxisd(v % 3 == 0 ? tilt_b : tilt_a, Eigen::Vector3d::UnitX()) *
                           Eigen::AngleAxisd(v % 3 == 0 ? tilt_a : tilt_b, Eigen::Vector3d::UnitY()))
                              .toRotationMatrix();
      const Eigen::Vector3d ray = cam.unproject({fu * cam.intrinsics.width, fv * cam.intrinsics.height});
      const Eigen::Vector3d centre_cam = ray * depth;
      Eigen::Isometry3d camera_T_board = Eigen::Isometry3d::Identity();
      camera_T_board.linear() = r;
      camera_T_board.translation() = centre_cam - r * board_centre;
      auto faces = render_faces(st.intrinsics_board, camera_T_board, 80);
      if (!faces) return faces.error();
      RenderOptions ro;
      ro.noise_sigma = options.noise_sigma;
      ro.floor = false;
      ro.seed = options.seed * 1000003u + ci * 1000u + static_cast<unsigned>(v);
      const cv::Mat img = render_view(cam_local, rays, *faces, ro);
      char name[64];
      std::snprintf(name, sizeof name, "/view_%02d.png", v);
      if (auto s = save_png(cdir + name, img); !s) return s;
      bar.update(++done);
    }
    // Extrinsics shots: the floor mat, then the object at each place.
    struct ShotSpec {
      std::string name;
      const Target* target;
      const std::vector<RenderFace>* faces;
    };
    std::vector<ShotSpec> shots = {{"floor", &st.floor_board, &*floor_faces}};
    for (size_t t = 0; t < tower_faces.size(); ++t)
      shots.push_back({"object_" + std::to_string(t + 1), &st.tower, &tower_faces[t]});
    for (size_t si = 0; si < shots.size(); ++si) {
      const ShotSpec& s = shots[si];
      const std::string sdir = set_dir + "/extrinsics/" + s.name;
      if (auto st2 = hal::make_directories(sdir); !st2) return st2;
      if (ci == 0)
        if (auto st2 = hal::write_file_atomic(sdir + "/target", format_target(*s.target)); !st2) return st2;
      RenderOptions ro;
      ro.noise_sigma = options.noise_sigma;
      ro.seed = options.seed * 7919u + ci * 31u + si;
      const cv::Mat img = render_view(cam, rays, *s.faces, ro);
      if (auto st2 = save_png(sdir + "/" + cam.name + ".png", img); !st2) return st2;
      bar.update(++done);
    }
  }
  bar.finish();
  return {};
}

std::vector<CameraError> compare_rigs(const Rig& truth, const Rig& estimate) {
  std::vector<CameraError> out;
  for (const auto& t : truth.cameras) {
    for (const auto& e : estimate.cameras) {
      if (e.name != t.name) continue;
      CameraError ce;
      ce.name = t.name;
      const Intrinsics& a = t.intrinsics;
      const Intrinsics& b = e.intrinsics;
      ce.focal_err_pct = 100.0 * std::max(std::abs(b.fx - a.fx) / a.fx, std::abs(b.fy - a.fy) / a.fy);
      ce.principal_err_px = std::hypot(b.cx - a.cx, b.cy - a.cy);
      ce.position_err_mm = 1000.0 * (e.center_world() - t.center_world()).norm();
      ce.rotation_err_deg = rotation_angle_deg(t.world_T_camera.linear(), e.world_T_camera.linear());
      out.push_back(ce);
    }
  }
  return out;
}

}  // namespace hullcap::tools
