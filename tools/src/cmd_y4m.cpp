// `hullcap y4m`: turns the box's frame-folder recordings and the studio's
// renders into YUV4MPEG2 video files (hal/y4m.hpp) that the box replays
// (replay:DIR?camera=K, replay:FILE.y4m) and that ffmpeg / mpv play; and
// checks a .y4m file strictly (--info). docs/recording-and-replay.md.
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "command.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/mjpeg.hpp"
#include "hullcap/hal/y4m.hpp"
#include "render_util.hpp"

namespace hullcap::tools {
namespace {

constexpr const char* kHelp =
    "usage: hullcap y4m (--recording DIR | --studio DIR) --out DIR [--empty N]\n"
    "       hullcap y4m --info FILE.y4m\n"
    "Writes YUV4MPEG2 4:2:2 video files (C422; ffmpeg, mpv and the box's replay read them).\n"
    "  --recording DIR  a frame-folder recording of the box (`record start`): DIR/recording.txt,\n"
    "                   DIR/camK/NNNNNN.yuyv (or .jpg); read through the replay backend, strictly\n"
    "  --studio DIR     a `hullcap studio` output: DIR/studio.json, DIR/<camera>/frame_NNNN.yuyv,\n"
    "                   DIR/<camera>/empty.yuyv\n"
    "  --empty N        studio: put the first N empty-scene frames before the motion, for the\n"
    "                   box's background learning (default 30, 0 = none)\n"
    "  --out DIR        writes DIR/camK.y4m (K = 0.. in rig order) and DIR/recording.txt; replay\n"
    "                   them with --cameras replay:DIR?camera=0,replay:DIR?camera=1,...\n"
    "  --info FILE      checks a .y4m strictly and prints its size, rate, chroma and frame count\n"
    "  --bench FILE     per-frame cost of replaying FILE (read + convert to YUYV) and of decoding\n"
    "                   its frames as MJPEG (encoded here: OpenCV JPEG quality 90, 4:2:0); medians\n"
    "Exit status: 0 done, 2 bad input (one line naming the file, the frame or byte and the reason).\n";

// fps as the ratio y4m wants: 25 -> 25:1, 29.97 -> 29970:1000.
void fps_ratio(double fps, int& num, int& den) {
  if (std::fabs(fps - std::round(fps)) < 1e-9) {
    num = int(std::lround(fps));
    den = 1;
  } else {
    num = int(std::lround(fps * 1000.0));
    den = 1000;
  }
}

Status write_recording_txt(const std::string& out, int width, int height, double fps, int cameras) {
  char info[160];
  std::snprintf(info, sizeof info, "width %d\nheight %d\nfps %g\ncameras %d\nformat y4m\n", width, height, fps, cameras);
  return hal::write_file_atomic(out + "/recording.txt", info);
}

// The videos written so far; removed again when a later one fails, so that a
// failed conversion leaves no partial set behind.
struct Written {
  std::vector<std::string> paths;
  ~Written() {
    for (const auto& p : paths) ::unlink(p.c_str());
  }
  void keep() { paths.clear(); }
};

int convert_recording(const std::string& dir, const std::string& out) {
  Written written;
  auto info_text = hal::read_file(dir + "/recording.txt");
  if (!info_text.ok()) return input_error(info_text.error().text());
  int cameras = 0;
  if (auto p = info_text->find("cameras "); p != std::string::npos) cameras = std::atoi(info_text->c_str() + p + 8);
  if (cameras < 1 || cameras > 64)
    return input_error(dir + "/recording.txt: key cameras: expected 1..64 (the box writes 'cameras N')");
  if (auto st = hal::make_directories(out); !st.ok()) return input_error(st.error().text());
  hal::register_builtin_camera_backends();
  hal::CameraConfig cfg;
  long total = 0;
  int width = 0, height = 0;
  double fps = 0;
  ProgressBar bar("y4m " + dir, cameras);
  for (int k = 0; k < cameras; ++k) {
    auto cam = hal::open_camera("replay:" + dir + "?camera=" + std::to_string(k) + "&rate=fast");
    if (!cam.ok()) return input_error(cam.error().text());
    if ((*cam)->validate(cfg) == hal::ConfigStatus::kInvalid) return input_error((*cam)->last_error());
    if (auto st = (*cam)->init(cfg); !st.ok()) return input_error(st.error().text());
    if (auto st = (*cam)->start(); !st.ok()) return input_error(st.error().text());
    width = cfg.width;
    height = cfg.height;
    fps = cfg.fps;
    int num = 0, den = 0;
    fps_ratio(fps, num, den);
    hal::Y4mWriter writer;
    const std::string path = out + "/cam" + std::to_string(k) + ".y4m";
    if (auto st = writer.open(path, width, height, num, den); !st.ok()) return input_error(st.error().text());
    hal::CameraFrame f;
    for (;;) {
      int rc = (*cam)->dequeue(f, 0);
      if (rc == -EPIPE) break;
      if (rc != 0) return input_error((*cam)->last_error().empty() ? (*cam)->name() + ": read failed" : (*cam)->last_error());
      Status st = writer.write_frame(f.image);
      (*cam)->requeue(f);
      if (!st.ok()) return input_error(st.error().text());
    }
    total += writer.frames_written();
    if (auto st = writer.finish(); !st.ok()) return input_error(st.error().text());
    written.paths.push_back(path);
    bar.update(k + 1);
  }
  bar.finish();
  if (auto st = write_recording_txt(out, width, height, fps, cameras); !st.ok()) return input_error(st.error().text());
  written.keep();
  std::printf("y4m: %s -> %s/cam0..%d.y4m, %dx%d at %g fps, %ld frames in all (C422)\n", dir.c_str(), out.c_str(),
              cameras - 1, width, height, fps, total);
  return 0;
}

int convert_studio(const std::string& dir, const std::string& out, int empty_wanted) {
  Written written;
  const std::string json_path = dir + "/studio.json";
  auto text = hal::read_file(json_path);
  if (!text.ok()) return input_error(text.error().text() + " (not a hullcap studio output?)");
  auto doc = parse_json(*text, json_path);
  if (!doc.ok()) return input_error(doc.error().text());
  auto fps = json_number(*doc, "fps", json_path, 0.001, 1000);
  auto frames = json_number(*doc, "frames", json_path, 1, 1e7);
  auto empty_frames = json_number(*doc, "empty_frames", json_path, 0, 1e7);
  auto cams = json_member(*doc, "cameras", JsonValue::Type::kArray, json_path);
  if (!fps.ok()) return input_error(fps.error().text());
  if (!frames.ok()) return input_error(frames.error().text());
  if (!empty_frames.ok()) return input_error(empty_frames.error().text());
  if (!cams.ok()) return input_error(cams.error().text());
  const int frame_count = int(*frames);
  const int empty_count = std::min(empty_wanted, int(*empty_frames));
  int num = 0, den = 0;
  fps_ratio(*fps, num, den);
  if (auto st = hal::make_directories(out); !st.ok()) return input_error(st.error().text());
  const auto& cam_list = (*cams)->array();
  ProgressBar bar("y4m " + dir, long(cam_list.size()) * (frame_count + empty_count));
  long done = 0;
  int width = 0, height = 0;
  for (std::size_t k = 0; k < cam_list.size(); ++k) {
    const JsonValue& c = cam_list[k];
    auto name = json_member(c, "name", JsonValue::Type::kString, json_path);
    auto w = json_number(c, "width", json_path, 2, hal::kY4mMaxDimension);
    auto h = json_number(c, "height", json_path, 1, hal::kY4mMaxDimension);
    if (!name.ok()) return input_error(name.error().text());
    if (!w.ok()) return input_error(w.error().text());
    if (!h.ok()) return input_error(h.error().text());
    width = int(*w);
    height = int(*h);
    const std::size_t frame_bytes = std::size_t(width) * 2 * std::size_t(height);
    const std::string cam_dir = dir + "/" + (*name)->string();
    hal::Y4mWriter writer;
    const std::string path = out + "/cam" + std::to_string(k) + ".y4m";
    if (auto st = writer.open(path, width, height, num, den); !st.ok()) return input_error(st.error().text());
    auto write = [&](const std::uint8_t* data) { return writer.write_frame(YuyvView{data, width, height, width * 2}); };
    if (empty_count > 0) {
      auto empty = hal::read_file(cam_dir + "/empty.yuyv");
      if (!empty.ok()) return input_error(empty.error().text());
      if (empty->size() < frame_bytes * std::size_t(empty_count))
        return input_error(cam_dir + "/empty.yuyv: " + std::to_string(empty->size()) + " bytes, fewer than " +
                           std::to_string(empty_count) + " frames of " + std::to_string(frame_bytes));
      for (int i = 0; i < empty_count; ++i) {
        if (auto st = write(reinterpret_cast<const std::uint8_t*>(empty->data()) + frame_bytes * std::size_t(i)); !st.ok())
          return input_error(st.error().text());
        bar.update(++done);
      }
    }
    for (int f = 0; f < frame_count; ++f) {
      char file[32];
      std::snprintf(file, sizeof file, "/frame_%04d.yuyv", f);
      auto bytes = hal::read_file(cam_dir + file);
      if (!bytes.ok()) return input_error(bytes.error().text());
      if (bytes->size() != frame_bytes)
        return input_error(cam_dir + file + ": " + std::to_string(bytes->size()) + " bytes, expected " +
                           std::to_string(frame_bytes) + " (" + std::to_string(width) + "x" + std::to_string(height) +
                           " YUYV)");
      if (auto st = write(reinterpret_cast<const std::uint8_t*>(bytes->data())); !st.ok())
        return input_error(st.error().text());
      bar.update(++done);
    }
    if (auto st = writer.finish(); !st.ok()) return input_error(st.error().text());
    written.paths.push_back(path);
  }
  bar.finish();
  if (auto st = write_recording_txt(out, width, height, *fps, int(cam_list.size())); !st.ok())
    return input_error(st.error().text());
  written.keep();
  std::printf("y4m: %s -> %s/cam0..%zu.y4m, %dx%d at %g fps, %d empty + %d frames per camera (C422)\n", dir.c_str(),
              out.c_str(), cam_list.size() - 1, width, height, *fps, empty_count, frame_count);
  return 0;
}

double median_of(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

int bench(const std::string& path) {
  hal::Y4mFile file;
  if (auto st = file.open(path); !st.ok()) return input_error(st.error().text());
  const auto& f = file.format();
  std::vector<std::uint8_t> yuyv(std::size_t(f.width) * 2 * f.height);
  std::vector<double> read_ms, decode_ms;
  std::vector<std::vector<std::uint8_t>> jpegs;
  double jpeg_bytes = 0;
  for (int i = 0; i < file.frame_count(); ++i) {
    const std::int64_t t0 = hal::monotonic_ns();
    if (auto st = file.read_frame_yuyv(i, yuyv.data(), f.width * 2); !st.ok()) return input_error(st.error().text());
    read_ms.push_back(double(hal::monotonic_ns() - t0) / 1e6);
    std::vector<std::uint8_t> jpeg;
    cv::imencode(".jpg", yuyv_to_bgr(yuyv.data(), f.width, f.height), jpeg, {cv::IMWRITE_JPEG_QUALITY, 90});
    jpeg_bytes += double(jpeg.size());
    jpegs.push_back(std::move(jpeg));
  }
  hal::MjpegDecoder dec;
  if (auto st = dec.init(f.width, f.height); !st.ok()) return input_error(st.error().text());
  for (const auto& j : jpegs) {
    const std::int64_t t0 = hal::monotonic_ns();
    if (dec.decode(j.data(), j.size(), yuyv.data(), f.width * 2) != 0) return input_error(path + ": " + dec.last_error());
    decode_ms.push_back(double(hal::monotonic_ns() - t0) / 1e6);
  }
  std::printf("y4m bench %s: %d frames %dx%d C%s\n", path.c_str(), file.frame_count(), f.width, f.height,
              hal::y4m_chroma_name(f.chroma));
  std::printf("  replay read + convert to YUYV: median %.3f ms per frame (max %.3f)\n", median_of(read_ms),
              *std::max_element(read_ms.begin(), read_ms.end()));
  std::printf("  MJPEG decode to YUYV (q90 4:2:0, mean %.0f bytes): median %.3f ms per frame (max %.3f)\n",
              jpeg_bytes / double(jpegs.size()), median_of(decode_ms),
              *std::max_element(decode_ms.begin(), decode_ms.end()));
  return 0;
}

int run_y4m(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto recording = args.value("recording");
  const auto studio = args.value("studio");
  const auto info = args.value("info");
  const auto out = args.value("out");
  const auto empty = args.integer("empty", 0, 1000000);
  const auto bench_file = args.value("bench");
  if (!args.finish()) return usage_error(args, args.error());
  if (bench_file) return bench(*bench_file);
  if (info) {
    hal::Y4mFile file;
    if (auto st = file.open(*info); !st.ok()) return input_error(st.error().text());
    const auto& f = file.format();
    std::printf("%s: %dx%d, %d:%d fps (%.3f), C%s, %d frames, %.2f s\n", info->c_str(), f.width, f.height, f.fps_num,
                f.fps_den, f.fps(), hal::y4m_chroma_name(f.chroma), file.frame_count(), file.frame_count() / f.fps());
    return 0;
  }
  if (bool(recording) == bool(studio)) return usage_error(args, "give --recording DIR or --studio DIR (or --info FILE)");
  if (!out || out->empty()) return usage_error(args, "needs --out DIR");
  if (recording) return convert_recording(*recording, *out);
  return convert_studio(*studio, *out, empty ? int(*empty) : 30);
}

}  // namespace

HULLCAP_COMMAND("y4m", "recordings and studio renders to YUV4MPEG2 video files; check a .y4m", run_y4m);

}  // namespace hullcap::tools
