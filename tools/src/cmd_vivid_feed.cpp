// hullcap vivid-feed: writes frames into V4L2 video OUTPUT nodes (vivid's
// /dev/video10-14 on the emulated board), which vivid's loop_video hands back
// out of the matching CAPTURE nodes: that is how the studio's rendered frames
// of a moving person reach hullcapd through a real kernel driver.
//
//   hullcap vivid-feed --out /dev/video10,/dev/video11,... [--sequence linear_walk]
//       [--shared DIR] [--rig FILE] [--empty N] [--frames N] [--fps 25]
//       [--dv-timings 1280x720p25] [--width 640 --height 480] [--seconds S]
//       [--log FILE] [--truth FILE] [--pattern] [--capture /dev/video0,...]
//       [--render-to DIR | --from DIR] [--ready-file FILE] [--hold-empty FILE] [--loop-motion]
//       [--repeat K] [--lockstep-can vcan0 [--lockstep-margin-ms 250]]
//   hullcap vivid-feed --check-capture FILE --width 640 --height 480
//       (frames captured from a --pattern feed: each must be some pattern frame)
//   hullcap vivid-feed --posture-error PAIRS
//       (the paper's posture error of decoded vs true poses, for the host check)
//
// Source: the virtual studio (sim::VirtualFeed renders the empty room for
// --empty frames, then the sequence), or --pattern: synthetic frames that
// carry their own number, to check the loop byte for byte.
// Writer: V4L2 OUTPUT mmap streaming, 4 buffers; vivid returns an output
// buffer only once a newer one is queued, so at least 2 stay queued and the
// writer never streams off mid-run (the capture would show noise). Frames go
// out on an absolute CLOCK_MONOTONIC schedule at --fps.
// --log: one line per written frame set: "frame <n> pose <p> t_ns <write time>"
// (p = -1 for an empty-room frame); --truth: the ground-truth pose of every
// motion frame in bus units (degrees, millimetres for the root position),
// one line "pose <p> v0 ... v31" in kDofTable order, for the host's check.
// --lockstep-can IFACE: a slow consumer (hullcapd under software emulation
// processes one frame set every second or so) sees every motion frame in
// order: the feed listens to the box's status frames on IFACE and shows
// motion frame m until a pose group arrives whose capture time (the status
// frame's timestamp, CLOCK_MONOTONIC like the queue times) is at least
// --lockstep-margin-ms after frame m was first queued (longer than vivid's
// loop delay, 45-80 ms seen), i.e. until the box has processed a set that
// surely shows frame m, and tracked it from every camera (or after three
// such sets, whatever the box made of them). Each advance is logged:
// "advance <m> pose <p> group <frame_counter> captured_ns <t> t_ns <now>".
#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <algorithm>
#include <memory>
#include <string>
#include <vector>

#include "cli.hpp"
#include "command.hpp"
#include "hullcap/core/body_model.hpp"
#include "hullcap/core/can_protocol.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/sim/virtual_camera.hpp"

namespace hullcap::tools {
namespace {

volatile sig_atomic_t g_stop = 0;  // SIGTERM / SIGINT: finish the current frame set, then stop
void on_stop_signal(int) { g_stop = 1; }

constexpr int kBuffers = 6;  // vivid keeps the newest queued; spare ones absorb a slow driver thread

int xioctl(int fd, unsigned long request, void* arg) {
  int r;
  do r = ioctl(fd, request, arg);
  while (r < 0 && errno == EINTR);
  return r;
}

std::int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return std::int64_t(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

// "1280x720p25" -> width, height, rate.
bool parse_timings(const std::string& text, int& w, int& h, double& hz) {
  char p = 0;
  return std::sscanf(text.c_str(), "%dx%d%c%lf", &w, &h, &p, &hz) == 4 && p == 'p' && w > 0 && h > 0 && hz > 0;
}

double timings_rate(const v4l2_bt_timings& bt) {
  double total = double(V4L2_DV_BT_FRAME_WIDTH(&bt)) * double(V4L2_DV_BT_FRAME_HEIGHT(&bt));
  return total > 0 ? double(bt.pixelclock) / total : 0;
}

// Sets the DV timings preset of that size and rate ("1280x720p25") on an
// open node; the preset's index differs between kernels, so look it up.
std::string set_dv_timings(int fd, const std::string& node, const std::string& timings) {
  int tw, th;
  double hz;
  if (!parse_timings(timings, tw, th, hz)) return "--dv-timings '" + timings + "': expected WxHpRATE (1280x720p25)";
  v4l2_enum_dv_timings e{};
  bool found = false;
  for (e.index = 0; xioctl(fd, VIDIOC_ENUM_DV_TIMINGS, &e) == 0; ++e.index) {
    const auto& bt = e.timings.bt;
    if (int(bt.width) == tw && int(bt.height) == th && !bt.interlaced && std::fabs(timings_rate(bt) - hz) < 0.05) {
      found = true;
      break;
    }
  }
  if (!found) return node + ": no DV timings " + timings + " offered";
  v4l2_dv_timings t = e.timings;
  if (xioctl(fd, VIDIOC_S_DV_TIMINGS, &t) < 0) return node + ": VIDIOC_S_DV_TIMINGS: " + std::strerror(errno);
  return "";
}

// One OUTPUT node, streaming with a fixed mmap pool.
struct OutputNode {
  std::string path;
  int fd = -1;
  struct Buffer {
    void* data = MAP_FAILED;
    std::size_t length = 0;
    bool queued = false;
  };
  Buffer buffers[kBuffers];
  int count = 0;
  std::uint32_t sizeimage = 0;
  std::uint32_t bytesperline = 0;
  std::uint64_t written = 0;
  std::uint64_t no_free_buffer = 0;  // ticks where every buffer was still queued
  bool gone = false;                 // the device was removed (a fault test): no longer fed

  ~OutputNode() {
    if (fd >= 0) {
      int type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
      xioctl(fd, VIDIOC_STREAMOFF, &type);
    }
    for (auto& b : buffers)
      if (b.data != MAP_FAILED) munmap(b.data, b.length);
    if (fd >= 0) close(fd);
  }

  // Returns "" or the reason it failed.
  std::string open_node(const std::string& node, const std::string& timings, int width, int height) {
    path = node;
    fd = ::open(node.c_str(), O_RDWR | O_NONBLOCK);
    if (fd < 0) return node + ": open: " + std::strerror(errno);
    v4l2_capability cap{};
    if (xioctl(fd, VIDIOC_QUERYCAP, &cap) < 0) return node + ": VIDIOC_QUERYCAP: " + std::strerror(errno);
    std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!(caps & V4L2_CAP_VIDEO_OUTPUT) || !(caps & V4L2_CAP_STREAMING))
      return node + ": not a streaming video output node";
    if (!timings.empty())
      if (auto why = set_dv_timings(fd, node, timings); !why.empty()) return why;
    v4l2_format fmt{};
    fmt.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    fmt.fmt.pix.width = std::uint32_t(width);
    fmt.fmt.pix.height = std::uint32_t(height);
    fmt.fmt.pix.pixelformat = V4L2_PIX_FMT_YUYV;
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    fmt.fmt.pix.bytesperline = 0;  // let the driver compute them (a stale value breaks the size)
    fmt.fmt.pix.sizeimage = 0;
    if (xioctl(fd, VIDIOC_S_FMT, &fmt) < 0) return node + ": VIDIOC_S_FMT: " + std::strerror(errno);
    if (int(fmt.fmt.pix.width) != width || int(fmt.fmt.pix.height) != height ||
        fmt.fmt.pix.pixelformat != V4L2_PIX_FMT_YUYV)
      return node + ": the driver set " + std::to_string(fmt.fmt.pix.width) + "x" +
             std::to_string(fmt.fmt.pix.height) + " instead of YUYV " + std::to_string(width) + "x" +
             std::to_string(height);
    sizeimage = fmt.fmt.pix.sizeimage;
    bytesperline = fmt.fmt.pix.bytesperline;
    v4l2_requestbuffers req{};
    req.count = kBuffers;
    req.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    req.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd, VIDIOC_REQBUFS, &req) < 0) return node + ": VIDIOC_REQBUFS: " + std::strerror(errno);
    if (req.count < 3) return node + ": only " + std::to_string(req.count) + " buffers (need 3)";
    count = int(req.count < kBuffers ? req.count : kBuffers);
    for (int i = 0; i < count; ++i) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
      b.memory = V4L2_MEMORY_MMAP;
      b.index = std::uint32_t(i);
      if (xioctl(fd, VIDIOC_QUERYBUF, &b) < 0) return node + ": VIDIOC_QUERYBUF: " + std::strerror(errno);
      buffers[i].length = b.length;
      buffers[i].data = mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd, b.m.offset);
      if (buffers[i].data == MAP_FAILED) return node + ": mmap: " + std::strerror(errno);
    }
    return "";
  }

  // The device was removed (vivid's disconnect control takes the whole
  // instance, this output node with its capture node). vivid brings it back
  // only once every handle on it is closed: let go of the buffers and the
  // node, and feed the other cameras on.
  void let_go() {
    gone = true;
    for (auto& buf : buffers)
      if (buf.data != MAP_FAILED) {
        munmap(buf.data, buf.length);
        buf.data = MAP_FAILED;
      }
    close(fd);
    fd = -1;
    std::fprintf(stderr, "hullcap vivid-feed: %s: device removed; no longer fed\n", path.c_str());
  }

  // Takes back every buffer the driver has finished with.
  void reclaim() {
    for (;;) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
      b.memory = V4L2_MEMORY_MMAP;
      if (xioctl(fd, VIDIOC_DQBUF, &b) < 0) {
        if (errno == ENODEV) let_go();
        break;
      }
      if (b.index < std::uint32_t(count)) buffers[b.index].queued = false;
    }
  }

  // Copies a tightly packed YUYV frame into a free buffer and queues it.
  // Returns "" or the reason.
  std::string write(const std::uint8_t* yuyv, int width, int height, bool start_streaming) {
    if (gone) return "";
    reclaim();
    if (gone) return "";
    int free_index = -1;
    for (int i = 0; i < count; ++i)
      if (!buffers[i].queued) {
        free_index = i;
        break;
      }
    if (free_index < 0) {
      ++no_free_buffer;  // the driver still holds them all: the frame is not written
      return "";
    }
    auto* dst = static_cast<std::uint8_t*>(buffers[free_index].data);
    const std::size_t row = std::size_t(width) * 2;
    for (int y = 0; y < height; ++y) std::memcpy(dst + std::size_t(y) * bytesperline, yuyv + y * row, row);
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = std::uint32_t(free_index);
    b.bytesused = sizeimage;
    b.field = V4L2_FIELD_NONE;
    if (xioctl(fd, VIDIOC_QBUF, &b) < 0) {
      if (errno == ENODEV) {
        // vivid's disconnect control removes the whole instance, this output
        // node with its capture node: feed the other cameras on.
        let_go();
        return "";
      }
      return path + ": VIDIOC_QBUF: " + std::strerror(errno);
    }
    buffers[free_index].queued = true;
    ++written;
    if (start_streaming) {
      int type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
      if (xioctl(fd, VIDIOC_STREAMON, &type) < 0) return path + ": VIDIOC_STREAMON: " + std::strerror(errno);
    }
    return "";
  }
};

// --pattern frames: bytes 0..7 hold the frame number (little-endian), every
// 4096th byte after them depends on it too, the rest is a fixed pattern per
// camera (cheap to stamp 25 times a second under software emulation).
void make_pattern_base(std::vector<std::uint8_t>& frame, int camera) {
  for (std::size_t i = 0; i < frame.size(); ++i) frame[i] = std::uint8_t(i * 7 + std::uint64_t(camera) * 101);
}
void stamp_pattern(std::vector<std::uint8_t>& frame, std::uint64_t n) {
  for (int i = 0; i < 8; ++i) frame[std::size_t(i)] = std::uint8_t(n >> (8 * i));
  for (std::size_t i = 4096; i < frame.size(); i += 4096) frame[i] = std::uint8_t(i / 4096 + n * 13);
}

std::vector<std::string> split_list(const std::string& list) {
  std::vector<std::string> items;
  for (std::size_t start = 0; start < list.size();) {
    std::size_t comma = list.find(',', start);
    if (comma == std::string::npos) comma = list.size();
    if (comma > start) items.push_back(list.substr(start, comma - start));
    start = comma + 1;
  }
  return items;
}

int check_capture(Args& args) {
  const std::string file = *args.value("check-capture");
  long width = args.integer("width", 16, 8192).value_or(640);
  long height = args.integer("height", 16, 8192).value_or(480);
  long camera = args.integer("camera", 0, 63).value_or(0);
  if (!args.finish()) return usage_error(args, args.error());
  FILE* f = std::fopen(file.c_str(), "rb");
  if (!f) return input_error(file + ": cannot open: " + std::strerror(errno));
  std::vector<std::uint8_t> got(std::size_t(width * height * 2)), want(got.size());
  make_pattern_base(want, int(camera));
  // Frames before the first exact one are the loop's warm-up (the capture
  // shows noise until the writer streams); after it, every frame must be a
  // written frame, byte for byte.
  long frames = 0, warmup = 0, exact = 0, repeats = 0, skips = 0;
  std::string first_bad;
  std::uint64_t last = 0;
  bool have_last = false;
  while (std::fread(got.data(), 1, got.size(), f) == got.size()) {
    std::uint64_t n = 0;
    for (int i = 0; i < 8; ++i) n |= std::uint64_t(got[std::size_t(i)]) << (8 * i);
    stamp_pattern(want, n);
    const bool same = want == got;
    if (!have_last && !same) {
      ++warmup;
      continue;
    }
    ++frames;
    if (!same) {
      if (first_bad.empty()) {
        long differing = 0, first = -1;
        for (std::size_t i = 0; i < got.size(); ++i)
          if (got[i] != want[i]) {
            ++differing;
            if (first < 0) first = long(i);
          }
        first_bad = " (first bad frame: " + std::to_string(frames - 1) + ", number " + std::to_string(n) + ", " +
                    std::to_string(differing) + " bytes differ from byte " + std::to_string(first) + ")";
      }
      continue;
    }
    ++exact;
    if (have_last && n == last) ++repeats;
    if (have_last && n > last + 1) skips += long(n - last - 1);
    last = n;
    have_last = true;
  }
  std::fclose(f);
  std::printf("check-capture %s: warm-up %ld frames %ld exact %ld repeats %ld skipped %ld%s\n", file.c_str(), warmup,
              frames, exact, repeats, skips, first_bad.c_str());
  return frames > 0 && exact == frames ? 0 : 1;
}

// Every frame of every camera in memory, with the pose index of each frame
// (-1: empty room). The folder form (--render-to / --from):
//   frames.txt   "hullcap-vivid-frames 1 cameras C width W height H frames N",
//                then "frame n pose p" per frame
//   frames.yuyv  frame 0 of cameras 0..C-1, frame 1 of cameras 0..C-1, ...
struct RenderedFrames {
  int cameras = 0, width = 0, height = 0, count = 0;
  std::vector<int> pose;
  std::vector<std::uint8_t> pixels_;

  int empty_count() const {  // the empty-room frames come first
    int k = 0;
    while (k < count && pose[std::size_t(k)] < 0) ++k;
    return k;
  }
  std::size_t frame_bytes() const { return std::size_t(width) * std::size_t(height) * 2; }
  const std::uint8_t* pixels(int camera, std::uint64_t n) const {
    return pixels_.data() + (std::size_t(n) * std::size_t(cameras) + std::size_t(camera)) * frame_bytes();
  }
  void take(const sim::VirtualFeed& feed, int frames) {
    cameras = feed.camera_count();
    width = feed.width(0);
    height = feed.height(0);
    count = frames;
    pose.resize(std::size_t(frames));
    pixels_.resize(std::size_t(frames) * std::size_t(cameras) * frame_bytes());
    for (int n = 0; n < frames; ++n) {
      pose[std::size_t(n)] = feed.pose_index(std::uint64_t(n));
      for (int c = 0; c < cameras; ++c)
        std::memcpy(pixels_.data() + (std::size_t(n) * std::size_t(cameras) + std::size_t(c)) * frame_bytes(),
                    feed.pixels(c, std::uint64_t(n)), frame_bytes());
    }
  }
  std::string save(const std::string& dir, const std::string& sequence) const {
    std::string index = dir + "/frames.txt", data = dir + "/frames.yuyv";
    FILE* f = std::fopen(data.c_str(), "wb");
    if (!f) return data + ": cannot write: " + std::strerror(errno);
    bool ok = std::fwrite(pixels_.data(), 1, pixels_.size(), f) == pixels_.size();
    ok = std::fclose(f) == 0 && ok;
    if (!ok) return data + ": write failed";
    f = std::fopen(index.c_str(), "w");
    if (!f) return index + ": cannot write: " + std::strerror(errno);
    std::fprintf(f, "hullcap-vivid-frames 1 cameras %d width %d height %d frames %d sequence %s\n", cameras, width,
                 height, count, sequence.c_str());
    for (int n = 0; n < count; ++n) std::fprintf(f, "frame %d pose %d\n", n, pose[std::size_t(n)]);
    if (std::fclose(f) != 0) return index + ": write failed";
    return "";
  }
  std::string load(const std::string& dir) {
    std::string index = dir + "/frames.txt", data = dir + "/frames.yuyv";
    FILE* f = std::fopen(index.c_str(), "r");
    if (!f) return index + ": cannot open: " + std::strerror(errno);
    int version = 0;
    if (std::fscanf(f, "hullcap-vivid-frames %d cameras %d width %d height %d frames %d", &version, &cameras, &width,
                    &height, &count) != 5 || version != 1 || cameras < 1 || width < 16 || height < 16 || count < 1) {
      std::fclose(f);
      return index + ":1: expected 'hullcap-vivid-frames 1 cameras C width W height H frames N'";
    }
    std::fscanf(f, "%*[^\n]");
    pose.assign(std::size_t(count), -1);
    for (int n = 0; n < count; ++n) {
      int k = 0, p = 0;
      if (std::fscanf(f, " frame %d pose %d", &k, &p) != 2 || k != n) {
        std::fclose(f);
        return index + ":" + std::to_string(n + 2) + ": expected 'frame " + std::to_string(n) + " pose P'";
      }
      pose[std::size_t(n)] = p;
    }
    std::fclose(f);
    pixels_.resize(std::size_t(count) * std::size_t(cameras) * frame_bytes());
    f = std::fopen(data.c_str(), "rb");
    if (!f) return data + ": cannot open: " + std::strerror(errno);
    std::size_t got = std::fread(pixels_.data(), 1, pixels_.size(), f);
    std::fclose(f);
    if (got != pixels_.size())
      return data + ": " + std::to_string(got) + " bytes, expected " + std::to_string(pixels_.size());
    return "";
  }
};

std::string write_truth(const std::string& path, const std::string& sequence, const sim::GroundTruthMotion& motion) {
  FILE* t = std::fopen(path.c_str(), "w");
  if (!t) return path + ": cannot write: " + std::strerror(errno);
  std::fprintf(t, "# ground truth of %s: pose index, then the 32 DOF (deg; root position mm)\n", sequence.c_str());
  for (std::size_t p = 0; p < motion.poses.size(); ++p) {
    std::fprintf(t, "pose %zu", p);
    for (int d = 0; d < body::kDofs; ++d) {
      const bool linear = body::kDofTable[std::size_t(d)].unit == body::DofUnit::kMetre;
      std::fprintf(t, " %.4f", linear ? motion.poses[p][d] * 1000.0 : motion.poses[p][d] * 180.0 / M_PI);
    }
    std::fprintf(t, "\n");
  }
  return std::fclose(t) == 0 ? "" : path + ": write failed";
}

// --posture-error PAIRS: the paper's posture error (mean distance between
// corresponding mesh vertices of the true and the recovered model, default
// 1.80 m performer) of each "decoded(32) truth(32)" line (bus units: deg,
// root mm), for the host's end-to-end check.
int posture_error(Args& args) {
  const std::string path = *args.value("posture-error");
  const bool per_pair = args.flag("per-pair");  // one "pair N error_mm E" line each, then the summary
  if (!args.finish()) return usage_error(args, args.error());
  FILE* f = std::fopen(path.c_str(), "r");
  if (!f) return input_error(path + ": cannot open: " + std::strerror(errno));
  const body::BodyShape shape = body::default_body_shape(1.80);
  static body::BodyMesh mesh;
  body::build_mesh(shape, mesh);
  std::vector<Eigen::Vector3d> va(std::size_t(mesh.vertex_count)), vb(va.size());
  std::vector<double> errors;
  char line[4096];
  int line_no = 0;
  while (std::fgets(line, sizeof line, f)) {
    ++line_no;
    if (line[0] == '#' || line[0] == '\n') continue;
    body::Pose pose[2];
    char* cursor = line;
    for (int k = 0; k < 2 * body::kDofs; ++k) {
      char* end = nullptr;
      const double v = std::strtod(cursor, &end);
      if (end == cursor) {
        std::fclose(f);
        return input_error(path + ":" + std::to_string(line_no) + ": expected 64 numbers, found " + std::to_string(k));
      }
      cursor = end;
      const int d = k % body::kDofs;
      const bool metre = body::kDofTable[std::size_t(d)].unit == body::DofUnit::kMetre;
      pose[k / body::kDofs][d] = metre ? v / 1000.0 : v * M_PI / 180.0;
    }
    body::Skeleton sa, sb;
    body::forward_kinematics(shape, pose[0], sa);
    body::forward_kinematics(shape, pose[1], sb);
    body::pose_mesh(mesh, sa, va);
    body::pose_mesh(mesh, sb, vb);
    double sum = 0;
    for (std::size_t i = 0; i < va.size(); ++i) sum += (va[i] - vb[i]).norm();
    errors.push_back(1000.0 * sum / double(va.size()));
    if (per_pair) std::printf("pair %zu error_mm %.2f\n", errors.size() - 1, errors.back());
  }
  std::fclose(f);
  if (errors.empty()) return input_error(path + ": no pairs");
  std::vector<double> sorted = errors;
  std::sort(sorted.begin(), sorted.end());
  double mean = 0;
  for (double e : errors) mean += e;
  mean /= double(errors.size());
  std::printf("posture-error: pairs %zu mean %.2f median %.2f min %.2f max %.2f mm\n", errors.size(), mean,
              sorted[sorted.size() / 2], sorted.front(), sorted.back());
  return 0;
}

int run_vivid_feed(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap vivid-feed --out /dev/video10,... [--sequence NAME] [--shared DIR] [--rig FILE]\n"
        "           [--empty N] [--frames N] [--fps 25] [--dv-timings 1280x720p25] [--width 640 --height 480]\n"
        "           [--seconds S] [--log FILE] [--truth FILE] [--pattern] [--capture /dev/video0,...]\n"
        "           [--render-to DIR | --from DIR] [--ready-file FILE] [--hold-empty FILE] [--loop-motion]\n"
        "           [--repeat K] [--lockstep-can IFACE [--lockstep-margin-ms 250]]\n"
        "       hullcap vivid-feed --check-capture FILE [--width W --height H --camera K]\n"
        "       hullcap vivid-feed --posture-error PAIRS [--per-pair]  (lines of 32 decoded + 32 true DOF, deg / mm)\n"
        "Writes the virtual studio's frames (or --pattern frames) into V4L2 output nodes at --fps\n"
        "(vivid's loop_video shows them on the capture nodes). Runs until --seconds have passed\n"
        "(default: one pass of the empty room and the sequence; SIGTERM stops it cleanly),\n"
        "keeping >= 2 buffers queued; after the last frame it repeats it until --seconds.\n"
        "--render-to DIR: render with the studio and save the frames (no device needed);\n"
        "--from DIR: write frames saved by --render-to.\n"
        "--ready-file FILE: created once every node streams.\n"
        "--hold-empty FILE: loop the empty room until FILE exists, then the motion.\n"
        "--loop-motion: play the motion forth and back until --seconds.\n"
        "--repeat K: show each motion frame for K ticks (slow motion).\n"
        "--lockstep-can IFACE: show each motion frame until the box's status frames on IFACE say it\n"
        "  processed a set captured --lockstep-margin-ms (250) after the frame was first queued.\n"
        "--capture: set the same DV timings on these capture nodes first (the loop needs them equal).\n");
    return 0;
  }
  if (args.value("check-capture")) return check_capture(args);
  if (args.value("posture-error")) return posture_error(args);
  auto out_list = args.value("out");
  const std::string sequence = args.value_or("sequence", "linear_walk");
  const std::string shared = args.value_or("shared", "");
  const std::string rig = args.value_or("rig", "");
  long empty = args.integer("empty", 0, 100000).value_or(30);
  long max_frames = args.integer("frames", 0, 100000).value_or(0);
  double fps = args.number("fps", 1, 240).value_or(25.0);
  const std::string timings = args.value_or("dv-timings", "1280x720p25");
  long width = args.integer("width", 16, 8192).value_or(640);
  long height = args.integer("height", 16, 8192).value_or(480);
  double seconds = args.number("seconds", 0, 1e6).value_or(0);
  const std::string log_path = args.value_or("log", "");
  const std::string truth_path = args.value_or("truth", "");
  const bool pattern = args.flag("pattern");
  const std::string capture_list = args.value_or("capture", "");
  const std::string render_to = args.value_or("render-to", "");
  const std::string from_dir = args.value_or("from", "");
  const std::string ready_file = args.value_or("ready-file", "");
  const std::string hold_file = args.value_or("hold-empty", "");
  const bool loop_motion = args.flag("loop-motion");
  const long repeat = args.integer("repeat", 1, 1000).value_or(1);
  const std::string lockstep_iface = args.value_or("lockstep-can", "");
  const double lockstep_margin_ms = args.number("lockstep-margin-ms", 0, 10000).value_or(250);
  if (!args.finish()) return usage_error(args, args.error());
  if (!out_list && render_to.empty()) return usage_error(args, "--out /dev/videoN[,...] (or --render-to DIR) is required");
  if (pattern && (!render_to.empty() || !from_dir.empty()))
    return usage_error(args, "--pattern goes with neither --render-to nor --from");
  if (!lockstep_iface.empty() && (pattern || repeat != 1))
    return usage_error(args, "--lockstep-can goes with neither --pattern nor --repeat");

  std::vector<std::string> nodes = out_list ? split_list(*out_list) : std::vector<std::string>{};
  if (nodes.empty() && render_to.empty()) return usage_error(args, "--out lists no node");

  // The source: frames in memory, rendered here by the studio (once, up
  // front), or loaded from a folder the studio wrote with --render-to (the
  // emulated board renders on the host, natively, and loads them in the VM).
  RenderedFrames frames;
  std::uint64_t total_frames = 0;
  if (!pattern) {
    if (!from_dir.empty()) {
      if (auto why = frames.load(from_dir); !why.empty()) return input_error("hullcap vivid-feed: " + why);
      std::fprintf(stderr, "vivid-feed: loaded %d frames x %d cameras from %s\n", frames.count, frames.cameras,
                   from_dir.c_str());
    } else {
      sim::VirtualFeedOptions o;
      o.sequence = sequence;
      o.shared_dir = shared;
      o.rig_path = rig;
      o.empty_frames = int(empty);
      o.max_motion_frames = int(max_frames);
      o.ping_pong = false;
      auto feed = std::make_shared<sim::VirtualFeed>();
      if (auto st = feed->init(o); !st) return input_error("hullcap vivid-feed: " + st.error().text());
      frames.take(*feed, int(empty) + int(feed->motion().poses.size()));
      std::fprintf(stderr, "vivid-feed: rendered %d frames x %d cameras of %s in %.1f s\n", frames.count,
                   frames.cameras, sequence.c_str(), feed->render_seconds());
      if (!truth_path.empty())
        if (auto why = write_truth(truth_path, sequence, feed->motion()); !why.empty()) return input_error(why);
    }
    if (frames.width != width || frames.height != height)
      return input_error("hullcap vivid-feed: the frames are " + std::to_string(frames.width) + "x" +
                         std::to_string(frames.height) + ", not " + std::to_string(width) + "x" + std::to_string(height));
    if (!render_to.empty()) {
      if (auto why = frames.save(render_to, sequence); !why.empty()) return input_error("hullcap vivid-feed: " + why);
      std::fprintf(stderr, "vivid-feed: wrote %d frames x %d cameras to %s\n", frames.count, frames.cameras,
                   render_to.c_str());
      return 0;
    }
    if (frames.cameras < int(nodes.size()))
      return input_error("hullcap vivid-feed: the frames have " + std::to_string(frames.cameras) +
                         " cameras, --out lists " + std::to_string(nodes.size()));
    total_frames = std::uint64_t(frames.count);
  } else {
    total_frames = std::uint64_t(std::max(1.0, (seconds > 0 ? seconds : 10.0) * fps));
  }
  const std::uint64_t frames_to_write =
      seconds > 0 ? std::uint64_t(std::llround(seconds * fps)) : total_frames;

  // The capture side of each loop needs the same timings (else noise).
  for (const auto& node : split_list(capture_list)) {
    int fd = ::open(node.c_str(), O_RDWR | O_NONBLOCK);
    if (fd < 0) {
      std::fprintf(stderr, "hullcap vivid-feed: %s: open: %s\n", node.c_str(), std::strerror(errno));
      return 1;
    }
    std::string why = set_dv_timings(fd, node, timings);
    close(fd);
    if (!why.empty()) {
      std::fprintf(stderr, "hullcap vivid-feed: %s\n", why.c_str());
      return 1;
    }
  }

  std::vector<std::unique_ptr<OutputNode>> outs;
  for (const auto& n : nodes) {
    auto node = std::make_unique<OutputNode>();
    if (auto why = node->open_node(n, timings, int(width), int(height)); !why.empty()) {
      std::fprintf(stderr, "hullcap vivid-feed: %s\n", why.c_str());  // a device error: status 1
      return 1;
    }
    outs.push_back(std::move(node));
  }

  // Lockstep: the box's status frames tell which frame sets it processed.
  std::unique_ptr<hal::CanBus> lockstep_bus;
  if (!lockstep_iface.empty()) {
    auto bus = hal::open_socketcan(lockstep_iface, {});
    if (!bus.ok()) {
      std::fprintf(stderr, "hullcap vivid-feed: %s\n", bus.error().text().c_str());
      return 1;
    }
    lockstep_bus = std::move(bus.value());
  }
  const can::ProtocolConfig can_config{};
  const std::int64_t lockstep_margin_ns = std::int64_t(lockstep_margin_ms * 1e6);
  std::uint64_t lockstep_index = 0;        // motion frames shown so far - 1 (the one shown now)
  std::int64_t lockstep_shown_ns = -1;     // when the frame shown now was first queued
  std::uint64_t lockstep_advances = 0;
  int lockstep_sets_on_frame = 0;  // processed sets that surely showed the frame shown now
  const std::uint8_t all_cameras = std::uint8_t((1u << std::min<std::size_t>(outs.size(), 8)) - 1);
  std::uint64_t last_frame = ~std::uint64_t(0), same_frame_ticks = 0;

  FILE* log = nullptr;
  if (!log_path.empty()) {
    log = std::fopen(log_path.c_str(), "w");
    if (!log) return input_error(log_path + ": cannot write: " + std::strerror(errno));
  }
  std::vector<std::vector<std::uint8_t>> patterns;
  if (pattern)
    for (std::size_t c = 0; c < outs.size(); ++c) {
      patterns.emplace_back(std::size_t(width * height * 2));
      make_pattern_base(patterns.back(), int(c));
    }
  const std::int64_t period_ns = std::int64_t(1e9 / fps);
  const std::int64_t start_ns = monotonic_ns();
  std::int64_t late = 0;
  struct sigaction sa {};
  sa.sa_handler = on_stop_signal;
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
  std::uint64_t written_sets = 0;
  bool holding = !hold_file.empty();
  std::uint64_t motion_start = 0;
  for (std::uint64_t n = 0; n < frames_to_write && !g_stop; ++n, ++written_sets) {
    const std::int64_t due = start_ns + std::int64_t(n) * period_ns;
    timespec ts{time_t(due / 1000000000LL), long(due % 1000000000LL)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    // Which frame: the empty room (looped while --hold-empty FILE does not
    // exist yet: the box learns its background at its own pace), then the
    // motion once (the last frame repeats: the person stands still) or forth
    // and back (--loop-motion) until --seconds.
    std::uint64_t frame = n;
    if (!pattern) {
      const std::uint64_t empties = std::uint64_t(std::max(0, frames.empty_count()));
      const std::uint64_t motion = total_frames - empties;
      if (holding && empties > 0) {
        if (access(hold_file.c_str(), F_OK) == 0) {
          holding = false;
          motion_start = n;
        }
      }
      if (holding && empties > 0) {
        frame = n % empties;
      } else {
        // Ticks since the empty part ended (or started); with --repeat K each
        // motion frame stays K ticks (slow motion for a slow consumer); in
        // lockstep, the motion frames the box has processed.
        if (lockstep_bus) {
          can::CanFrame rx;
          bool advance = false;
          std::uint32_t fc = 0;
          std::int64_t captured_ns = 0;
          while (lockstep_bus->receive(rx, 0) > 0) {
            if (can::classify(can_config, rx) != can::MessageKind::kStatus) continue;
            auto st = can::decode_status(rx);
            if (!st.ok()) continue;
            const std::int64_t t = std::int64_t(st->timestamp_ticks) * 100000;  // 100 us ticks
            if (lockstep_shown_ns < 0 || t < lockstep_shown_ns + lockstep_margin_ns || advance) continue;
            // A set that surely showed the frame. Move on once the box tracked
            // it from every camera (what the host's eval gets), or after
            // three such sets whatever the box made of them (lost, searching,
            // a camera missing: a fault must not stall the walk).
            ++lockstep_sets_on_frame;
            const bool tracked = st->state == can::TrackingState::kTracking ||
                                 st->state == can::TrackingState::kDegraded;
            if ((tracked && st->cameras_ok == all_cameras) || lockstep_sets_on_frame >= 3) {
              advance = true;
              fc = st->frame_counter;
              captured_ns = t;
            }
          }
          lockstep_bus->poll_events();  // the interface may go down and come back (fault test)
          if (advance) {
            lockstep_sets_on_frame = 0;
            ++lockstep_index;
            ++lockstep_advances;
            lockstep_shown_ns = -1;
            if (log)
              std::fprintf(log, "advance %llu group %u captured_ns %lld t_ns %lld\n",
                           (unsigned long long)lockstep_index, fc, (long long)captured_ns,
                           (long long)monotonic_ns());
          }
        }
        const std::uint64_t k = lockstep_bus ? lockstep_index : (n - motion_start) / std::uint64_t(repeat);
        if (hold_file.empty() && k < empties) frame = k;
        else {
          const std::uint64_t m = hold_file.empty() ? k - empties : k;
          if (motion <= 1) frame = total_frames - 1;
          else if (loop_motion) {
            const std::uint64_t period = 2 * (motion - 1), phase = m % period;
            frame = empties + (phase < motion ? phase : period - phase);
          } else {
            frame = empties + std::min<std::uint64_t>(m, motion - 1);
          }
        }
      }
    }
    const int pose = pattern ? -1 : frames.pose[frame];
    // In lockstep a frame is shown for a second or more: queue it twice
    // (vivid hands a buffer back once a newer one is queued, and repeats the
    // last one when none comes), then only once a second, instead of five
    // 600 KB copies every tick (CPU the emulated box needs).
    const bool same_frame = frame == last_frame;
    same_frame_ticks = same_frame ? same_frame_ticks + 1 : 0;
    last_frame = frame;
    const bool skip_write = lockstep_bus && !holding && same_frame_ticks >= 2 && same_frame_ticks % 25 != 0;
    for (std::size_t c = 0; c < outs.size() && !skip_write; ++c) {
      const std::uint8_t* pixels;
      if (pattern) {
        stamp_pattern(patterns[c], n);
        pixels = patterns[c].data();
      } else {
        pixels = frames.pixels(int(c), frame);
      }
      if (auto why = outs[c]->write(pixels, int(width), int(height), n == 0); !why.empty()) {
        std::fprintf(stderr, "hullcap vivid-feed: %s\n", why.c_str());
        if (log) std::fclose(log);
        return 1;
      }
    }
    const std::int64_t now = monotonic_ns();
    if (lockstep_bus && !holding && lockstep_shown_ns < 0) lockstep_shown_ns = now;
    if (now - due > period_ns) ++late;
    if (n == 1 && !ready_file.empty()) {
      // Every node streams: tell whoever waits to start capturing.
      if (FILE* r = std::fopen(ready_file.c_str(), "w")) std::fclose(r);
    }
    if (log) std::fprintf(log, "frame %llu pose %d t_ns %lld\n", (unsigned long long)frame, pose, (long long)now);
  }
  if (log) std::fclose(log);
  std::fprintf(stderr, "vivid-feed: wrote %llu frame sets to %zu nodes at %.1f fps%s, %lld late ticks",
               (unsigned long long)written_sets,
               outs.size(), fps, g_stop ? " (stopped by a signal)" : "", (long long)late);
  if (lockstep_bus) std::fprintf(stderr, ", lockstep: %llu advances", (unsigned long long)lockstep_advances);
  for (auto& o : outs) std::fprintf(stderr, ", %s: %llu written, %llu no free buffer", o->path.c_str(),
                                    (unsigned long long)o->written, (unsigned long long)o->no_free_buffer);
  std::fprintf(stderr, "\n");
  return 0;
}

}  // namespace

HULLCAP_COMMAND("vivid-feed", "write studio frames into V4L2 output nodes (vivid loop, emulated board)", run_vivid_feed);

}  // namespace hullcap::tools
