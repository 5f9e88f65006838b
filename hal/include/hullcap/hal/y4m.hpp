#pragma once
// YUV4MPEG2 (.y4m) video files: the box's video-file format for recordings
// and studio renders (docs/recording-and-replay.md). Uncompressed planar YUV
// with a one-line text header; ffmpeg, mpv, ffplay, GStreamer and x264 read
// it directly, so a recording can be looked at or re-encoded with common
// tools ("ffmpeg -i cam0.y4m cam0.mp4", "mpv cam0.y4m").
//
// We write 4:2:2 planar ("C422"): the same samples as the cameras' YUYV,
// so YUYV -> .y4m -> YUYV is lossless (tested). We read C422, the 4:2:0
// variants (C420jpeg, C420paldv, C420mpeg2, C420, the default when no C tag
// is given), C444 and Cmono, converted to YUYV.
//
//   hal::Y4mWriter w;
//   if (auto st = w.open("cam0.y4m", 640, 480, 25, 1); !st.ok()) ...   // writes cam0.y4m.partial
//   w.write_frame(yuyv_view);   // any number of times; no allocation per frame
//   w.finish();                 // fsync + rename: a failed run leaves no half-written .y4m
//
//   hal::Y4mFile f;
//   if (auto st = f.open("cam0.y4m"); !st.ok()) ...   // strict: header + every FRAME checked
//   f.read_frame_yuyv(i, out, out_stride);            // no allocation per frame
//
// Parsing is strict: a truncated or corrupt file is an Error naming the
// file, the frame and byte offset, and the reason ("cam0.y4m:frame 12 at
// byte 7373100: truncated, 1200 of 614400 payload bytes"), never a crash or
// a silently shortened video. The parser also works on bytes in memory
// (index_y4m), which is what the fuzzer and the malformed-file tests drive.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::hal {

enum class Y4mChroma : std::uint8_t { k420, k422, k444, kMono };
const char* y4m_chroma_name(Y4mChroma c);  // "420jpeg", "422", "444", "mono"

struct Y4mFormat {
  int width = 0;
  int height = 0;
  int fps_num = 25;  // F num:den, frames per second as a ratio
  int fps_den = 1;
  Y4mChroma chroma = Y4mChroma::k422;

  int chroma_width() const;
  int chroma_height() const;
  std::size_t frame_bytes() const;  // planar payload of one frame
  double fps() const { return double(fps_num) / double(fps_den); }
  std::int64_t frame_period_ns() const;  // rounded to the nearest ns
};

// The longest stream header we accept (ffmpeg writes about 60 bytes).
constexpr std::size_t kY4mMaxHeaderBytes = 1024;
// The longest FRAME line (FRAME plus optional parameters) we accept.
constexpr std::size_t kY4mMaxFrameHeaderBytes = 128;
// Largest width or height accepted.
constexpr int kY4mMaxDimension = 16384;

// Parses the stream header "YUV4MPEG2 W640 H480 F25:1 Ip A1:1 C422\n" at the
// start of `bytes`. On success *header_bytes is its length including '\n'.
Result<Y4mFormat> parse_y4m_header(std::string_view bytes, const std::string& source, std::size_t* header_bytes);

// Formats the header we write (C422 unless asked otherwise).
std::string format_y4m_header(const Y4mFormat& format);

struct Y4mIndex {
  Y4mFormat format;
  std::vector<std::uint64_t> frame_offsets;  // byte offset of each frame's payload
};

// Indexes a whole .y4m held in memory; strict (see above). A file with no
// frame is an error.
Result<Y4mIndex> index_y4m(std::string_view bytes, const std::string& source);

// Planar frame (Y plane, then U, then V, as stored) -> YUYV 4:2:2 packed.
// 4:2:0 chroma is repeated on both rows, 4:4:4 chroma averaged over the
// pixel pair, mono gets neutral chroma (128).
void y4m_planar_to_yuyv(const Y4mFormat& format, const std::uint8_t* planar, std::uint8_t* yuyv,
                        std::ptrdiff_t yuyv_stride);
// YUYV -> 4:2:2 planar (Y, U, V planes; exactly format.frame_bytes() for C422).
void yuyv_to_y4m_422(const YuyvView& image, std::uint8_t* planar);

// A .y4m file opened for reading frames by index (replay, conversion).
class Y4mFile {
 public:
  Y4mFile() = default;
  ~Y4mFile();
  Y4mFile(const Y4mFile&) = delete;
  Y4mFile& operator=(const Y4mFile&) = delete;

  // Opens, parses the header and indexes every frame (reads the FRAME
  // lines only); allocates the one planar read buffer.
  Status open(const std::string& path);
  void close();
  bool is_open() const { return fd_ >= 0; }

  const std::string& path() const { return path_; }
  const Y4mFormat& format() const { return index_.format; }
  int frame_count() const { return int(index_.frame_offsets.size()); }

  // Reads frame i into the caller's YUYV buffer (width*2 bytes per row at
  // least). An error (the file shrank, a read failed) names the frame and
  // byte offset. No allocation on success.
  Status read_frame_yuyv(int i, std::uint8_t* yuyv, std::ptrdiff_t yuyv_stride);

 private:
  std::string path_;
  int fd_ = -1;
  Y4mIndex index_;
  std::vector<std::uint8_t> planar_;
};

// Writes a .y4m (C422) as PATH.partial and renames it to PATH in finish().
// Destroyed or abandoned without finish(): the partial file is removed.
class Y4mWriter {
 public:
  Y4mWriter() = default;
  ~Y4mWriter();
  Y4mWriter(const Y4mWriter&) = delete;
  Y4mWriter& operator=(const Y4mWriter&) = delete;

  Status open(const std::string& path, int width, int height, int fps_num, int fps_den);
  // The frame must have the size given to open(). No allocation.
  Status write_frame(const YuyvView& frame);
  Status finish();
  void abandon();
  int frames_written() const { return frames_; }

 private:
  std::string path_, partial_;
  int fd_ = -1;
  Y4mFormat format_;
  std::vector<std::uint8_t> planar_;
  int frames_ = 0;
};

}  // namespace hullcap::hal
