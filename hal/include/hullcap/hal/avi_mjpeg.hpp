#pragma once
// MJPEG-in-AVI (RIFF) video files, read for replay (replay:FILE.avi,
// DIR/camK.avi): what webcams' recording tools, OpenCV's VideoWriter
// (fourcc MJPG) and ffmpeg (-c:v mjpeg out.avi) write. Frames are decoded
// with hal/mjpeg.hpp to YUYV. docs/recording-and-replay.md.
//
//   hal::AviMjpegFile f;
//   if (auto st = f.open("cam0.avi"); !st.ok()) ...  // strict: every chunk checked
//   f.read_frame_yuyv(i, out, out_stride);            // decode; no allocation of ours
//
// Strict like the .y4m reader: the RIFF and LIST sizes must fit their
// parents and the file, so a truncated or corrupt file is refused at open()
// with one line naming the file, the chunk and byte offset and the reason
// ("cam0.avi:chunk '00dc' at byte 9012: size 4000 runs past the end of its
// list at byte 10240 (truncated file?)"). A corrupt JPEG inside a well-formed
// file is found when that frame is decoded (an error naming the frame).
// Accepted: AVI 1.0 and OpenDML (RIFF AVIX continuation chunks), the first
// video stream, MJPG/AVRn/jpeg codecs (baseline JPEG frames), `LIST rec `
// groups, JUNK padding, other streams' chunks skipped, zero-size frame
// chunks (a dropped frame: the previous frame is repeated, as players do).
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/result.hpp"
#include "hullcap/hal/mjpeg.hpp"

namespace hullcap::hal {

struct AviMjpegIndex {
  int width = 0, height = 0;
  int fps_num = 25, fps_den = 1;  // strh dwRate / dwScale
  struct Frame {
    std::uint64_t offset = 0;  // of the JPEG data in the file
    std::uint32_t size = 0;    // 0: a dropped frame (repeat the previous one)
  };
  std::vector<Frame> frames;
  std::uint32_t largest_frame = 0;
  std::int64_t frame_period_ns() const;
  double fps() const { return double(fps_num) / double(fps_den); }
};

// Indexes an AVI held in memory (tests, fuzzer); strict (see above).
Result<AviMjpegIndex> index_avi_mjpeg(std::string_view bytes, const std::string& source);

class AviMjpegFile {
 public:
  AviMjpegFile() = default;
  ~AviMjpegFile();
  AviMjpegFile(const AviMjpegFile&) = delete;
  AviMjpegFile& operator=(const AviMjpegFile&) = delete;

  // Opens and indexes the file; sizes the JPEG read buffer and the decoder.
  Status open(const std::string& path);
  void close();
  bool is_open() const { return fd_ >= 0; }

  const std::string& path() const { return path_; }
  const AviMjpegIndex& index() const { return index_; }
  int frame_count() const { return int(index_.frames.size()); }

  // Reads and decodes frame i into the caller's YUYV buffer. A dropped
  // (zero-size) frame decodes the nearest earlier frame. Errors name the
  // frame and byte offset (a corrupt JPEG, the file shrank).
  Status read_frame_yuyv(int i, std::uint8_t* yuyv, std::ptrdiff_t yuyv_stride);

 private:
  std::string path_;
  int fd_ = -1;
  AviMjpegIndex index_;
  std::vector<std::uint8_t> jpeg_;
  MjpegDecoder decoder_;
};

}  // namespace hullcap::hal
