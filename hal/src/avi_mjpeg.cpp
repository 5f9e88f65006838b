// MJPEG-in-AVI reader (hal/include/hullcap/hal/avi_mjpeg.hpp). One strict
// RIFF walker over a "read bytes at offset" source, shared by the file
// reader (pread) and the in-memory indexer (tests, fuzzer).
#include "hullcap/hal/avi_mjpeg.hpp"

#include "byte_source.hpp"

#include <errno.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>

namespace hullcap::hal {
namespace {

using Source = detail::ByteSource;
using detail::FdSource;
using detail::MemorySource;


std::uint32_t le32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | std::uint32_t(p[1]) << 8 | std::uint32_t(p[2]) << 16 | std::uint32_t(p[3]) << 24;
}

std::string fourcc_text(const std::uint8_t* p) {
  std::string s;
  for (int i = 0; i < 4; ++i) {
    unsigned char c = p[i];
    if (c >= 32 && c < 127) {
      s += char(c);
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      s += hex;
    }
  }
  return s;
}

bool is(const std::uint8_t* p, const char* id) { return std::memcmp(p, id, 4) == 0; }

std::string at(std::uint64_t offset) { return "byte " + std::to_string(offset); }
std::string chunk_at(const std::uint8_t* id, std::uint64_t offset) {
  return "chunk '" + fourcc_text(id) + "' at byte " + std::to_string(offset);
}

class Walker {
 public:
  Walker(const Source& src, const std::string& source) : src_(src), source_(source) {}

  Result<AviMjpegIndex> run() {
    const std::uint64_t size = src_.size();
    std::uint8_t head[12];
    if (!src_.read_exact(0, head, std::min<std::uint64_t>(12, size))) return make_error(source_, at(0), "cannot read");
    if (size < 12) {
      if (size >= 4 && !is(head, "RIFF")) return make_error(source_, at(0), "not a RIFF file (starts with '" + fourcc_text(head) + "')");
      return make_error(source_, at(size), "truncated RIFF header");
    }
    if (!is(head, "RIFF")) return make_error(source_, at(0), "not a RIFF file (starts with '" + fourcc_text(head) + "')");
    if (!is(head + 8, "AVI ")) return make_error(source_, at(8), "RIFF form '" + fourcc_text(head + 8) + "' is not AVI");
    std::uint64_t pos = 0;
    bool first = true;
    while (pos < size) {
      std::uint8_t h[12];
      if (size - pos < 12) return make_error(source_, at(pos), "truncated: " + std::to_string(size - pos) + " bytes after the last RIFF chunk");
      if (!src_.read_exact(pos, h, 12)) return make_error(source_, at(pos), "cannot read");
      if (!is(h, "RIFF"))
        return make_error(source_, at(pos), "unexpected '" + fourcc_text(h) + "' after the RIFF chunk (expected RIFF AVIX or the end)");
      if (!first && !is(h + 8, "AVIX"))
        return make_error(source_, at(pos + 8), "RIFF form '" + fourcc_text(h + 8) + "' where an OpenDML AVIX continuation was expected");
      const std::uint64_t end = pos + 8 + le32(h + 4);
      if (le32(h + 4) < 4 || end > size)
        return make_error(source_, at(pos), "RIFF size " + std::to_string(le32(h + 4)) + " runs past the end of the file (" +
                                                std::to_string(size) + " bytes): truncated");
      if (auto st = walk(pos + 12, end, first ? Context::kTop : Context::kAvix, 0); !st.ok()) return st.error();
      pos = end + (end & 1 && end < size ? 1 : 0);
      first = false;
    }
    if (video_stream_ < 0) return make_error(source_, "header", "no video stream (no strh of type 'vids')");
    if (index_.frames.empty()) return make_error(source_, "movi", "no video frames");
    if (index_.frames.front().size == 0) return make_error(source_, "frame 0", "the first frame is a dropped (empty) frame");
    return index_;
  }

 private:
  enum class Context { kTop, kAvix, kHdrl, kStrl, kMovi, kOther };

  Status walk(std::uint64_t pos, std::uint64_t end, Context ctx, int depth) {
    if (depth > 8) return make_error(source_, at(pos), "lists nested deeper than 8");
    while (pos < end) {
      if (end - pos < 8)
        return make_error(source_, at(pos), "chunk header cut: " + std::to_string(end - pos) + " bytes left in its list");
      std::uint8_t h[12];
      if (!src_.read_exact(pos, h, 8)) return make_error(source_, at(pos), "cannot read");
      const std::uint32_t size = le32(h + 4);
      const std::uint64_t data = pos + 8, data_end = data + size;
      if (data_end > end)
        return make_error(source_, chunk_at(h, pos),
                          "size " + std::to_string(size) + " runs past the end of its list at byte " + std::to_string(end) +
                              " (truncated file?)");
      if (is(h, "LIST")) {
        if (size < 4) return make_error(source_, chunk_at(h, pos), "LIST shorter than its type");
        if (!src_.read_exact(data, h + 8, 4)) return make_error(source_, at(data), "cannot read");
        Context inner = Context::kOther;
        if (is(h + 8, "hdrl") && ctx == Context::kTop) inner = Context::kHdrl;
        else if (is(h + 8, "strl") && ctx == Context::kHdrl) {
          ++stream_count_;
          in_video_strl_ = false;
          inner = Context::kStrl;
        } else if (is(h + 8, "movi") && (ctx == Context::kTop || ctx == Context::kAvix)) {
          if (video_stream_ < 0) return make_error(source_, chunk_at(h, pos), "movi before a video stream header");
          inner = Context::kMovi;
        } else if (is(h + 8, "rec ") && ctx == Context::kMovi) {
          inner = Context::kMovi;
        }
        if (inner != Context::kOther)
          if (auto st = walk(data + 4, data_end, inner, depth + 1); !st.ok()) return st;
      } else if (ctx == Context::kHdrl && is(h, "avih")) {
        if (auto st = read_avih(h, pos, data, size); !st.ok()) return st;
      } else if (ctx == Context::kStrl && is(h, "strh")) {
        if (auto st = read_strh(h, pos, data, size); !st.ok()) return st;
      } else if (ctx == Context::kStrl && is(h, "strf") && in_video_strl_) {
        if (auto st = read_strf(h, pos, data, size); !st.ok()) return st;
      } else if (ctx == Context::kMovi && h[0] == frame_id_[0] && h[1] == frame_id_[1]) {
        if (h[2] == 'd' && h[3] == 'c') {
          index_.frames.push_back({data, size});
          index_.largest_frame = std::max(index_.largest_frame, size);
        } else if (h[2] == 'd' && h[3] == 'b') {
          return make_error(source_, chunk_at(h, pos), "uncompressed video frames are not supported (MJPEG only)");
        }
      }
      pos = data_end + (size & 1);
      if (pos > end) pos = end;  // a missing pad byte at the very end of a list
    }
    return {};
  }

  Status read_avih(const std::uint8_t* h, std::uint64_t pos, std::uint64_t data, std::uint32_t size) {
    std::uint8_t b[40];
    if (size < 40) return make_error(source_, chunk_at(h, pos), "avih shorter than 40 bytes");
    if (!src_.read_exact(data, b, 40)) return make_error(source_, at(data), "cannot read");
    avih_usec_ = le32(b);
    avih_width_ = le32(b + 32);
    avih_height_ = le32(b + 36);
    return {};
  }

  Status read_strh(const std::uint8_t* h, std::uint64_t pos, std::uint64_t data, std::uint32_t size) {
    std::uint8_t b[28];
    if (size < 28) return make_error(source_, chunk_at(h, pos), "strh shorter than 28 bytes");
    if (!src_.read_exact(data, b, 28)) return make_error(source_, at(data), "cannot read");
    if (!is(b, "vids") || video_stream_ >= 0) return {};
    const int stream = stream_count_ - 1;
    if (stream > 99) return make_error(source_, chunk_at(h, pos), "more than 100 streams");
    video_stream_ = stream;
    in_video_strl_ = true;
    frame_id_[0] = std::uint8_t('0' + stream / 10);
    frame_id_[1] = std::uint8_t('0' + stream % 10);
    std::memcpy(handler_, b + 4, 4);
    const std::uint32_t scale = le32(b + 20), rate = le32(b + 24);
    if (scale > 0 && rate > 0 && scale <= 0x7fffffffu && rate <= 0x7fffffffu) {
      index_.fps_num = int(rate);
      index_.fps_den = int(scale);
    } else if (avih_usec_ > 0 && avih_usec_ <= 0x7fffffffu) {
      index_.fps_num = 1'000'000;
      index_.fps_den = int(avih_usec_);
    } else {
      return make_error(source_, chunk_at(h, pos), "no frame rate (strh dwRate/dwScale and avih are zero)");
    }
    if (index_.fps() > 1000.0 || index_.fps() <= 0.0)
      return make_error(source_, chunk_at(h, pos), "frame rate " + std::to_string(index_.fps()) + " outside (0, 1000] fps");
    return {};
  }

  Status read_strf(const std::uint8_t* h, std::uint64_t pos, std::uint64_t data, std::uint32_t size) {
    std::uint8_t b[20];
    if (size < 20) return make_error(source_, chunk_at(h, pos), "video strf shorter than a BITMAPINFOHEADER");
    if (!src_.read_exact(data, b, 20)) return make_error(source_, at(data), "cannot read");
    const auto w = std::int32_t(le32(b + 4));
    auto hgt = std::int32_t(le32(b + 8));
    if (hgt < 0 && hgt > -(1 << 30)) hgt = -hgt;  // top-down DIB
    const std::uint8_t* codec = b + 16;
    const bool mjpeg = is(codec, "MJPG") || is(codec, "mjpg") || is(codec, "AVRn") || is(codec, "JPEG") || is(codec, "jpeg") ||
                       is(codec, "dmb1");
    if (!mjpeg) return make_error(source_, chunk_at(h, pos), "video codec '" + fourcc_text(codec) + "' is not MJPEG");
    if (w <= 0 || hgt <= 0 || w > 16384 || hgt > 16384)
      return make_error(source_, chunk_at(h, pos), "bad frame size " + std::to_string(w) + "x" + std::to_string(hgt));
    if (w % 2) return make_error(source_, chunk_at(h, pos), "odd width " + std::to_string(w) + " (YUYV needs an even width)");
    index_.width = w;
    index_.height = hgt;
    return {};
  }

  const Source& src_;
  const std::string& source_;
  AviMjpegIndex index_;
  int stream_count_ = 0;
  int video_stream_ = -1;
  bool in_video_strl_ = false;
  std::uint8_t frame_id_[2] = {0, 0};
  std::uint8_t handler_[4] = {};
  std::uint32_t avih_usec_ = 0, avih_width_ = 0, avih_height_ = 0;
};

Result<AviMjpegIndex> index_source(const Source& src, const std::string& source) {
  Walker w(src, source);
  auto r = w.run();
  if (r.ok() && r->width == 0) return make_error(source, "header", "no video format (strf) for the video stream");
  return r;
}

}  // namespace

std::int64_t AviMjpegIndex::frame_period_ns() const {
  if (fps_num <= 0 || fps_den <= 0) return 40'000'000;
  return (std::int64_t(1'000'000'000) * fps_den + fps_num / 2) / fps_num;
}

Result<AviMjpegIndex> index_avi_mjpeg(std::string_view bytes, const std::string& source) {
  MemorySource src(bytes);
  return index_source(src, source);
}

AviMjpegFile::~AviMjpegFile() { close(); }

void AviMjpegFile::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

Status AviMjpegFile::open(const std::string& path) {
  close();
  path_ = path;
  std::uint64_t size = 0;
  if (auto st = detail::open_regular_file(path, fd_, size); !st.ok()) return st;
  FdSource src(fd_, size);
  auto index = index_source(src, path);
  if (!index.ok()) {
    close();
    return index.error();
  }
  index_ = std::move(index.value());
  jpeg_.assign(index_.largest_frame, 0);
  if (auto s = decoder_.init(index_.width, index_.height); !s.ok()) {
    close();
    return make_error(path, "", s.error().reason);
  }
  return {};
}

Status AviMjpegFile::read_frame_yuyv(int i, std::uint8_t* yuyv, std::ptrdiff_t stride) {
  if (fd_ < 0) return make_error(path_, "", "not open");
  if (i < 0 || i >= frame_count()) return make_error(path_, "frame " + std::to_string(i), "no such frame");
  int k = i;
  while (k > 0 && index_.frames[std::size_t(k)].size == 0) --k;  // a dropped frame repeats the previous one
  const auto& f = index_.frames[std::size_t(k)];
  auto where = [&] { return "frame " + std::to_string(k) + " at byte " + std::to_string(f.offset); };  // errors only
  FdSource src(fd_, 0);
  if (!src.read_exact(f.offset, jpeg_.data(), f.size)) return make_error(path_, where(), "file shrank or cannot be read");
  if (decoder_.decode(jpeg_.data(), f.size, yuyv, stride) != 0) return make_error(path_, where(), decoder_.last_error());
  return {};
}

}  // namespace hullcap::hal
