// YUV4MPEG2 reader and writer (hal/include/hullcap/hal/y4m.hpp).
//
// The parser is written once against a "read bytes at offset" source so that
// the file reader (pread) and the in-memory indexer (tests, fuzzer) run the
// very same checks.
#include "hullcap/hal/y4m.hpp"

#include "byte_source.hpp"
#include "planar_yuv.hpp"

#include <errno.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>

namespace hullcap::hal {
namespace {

using detail::ByteSource;
using detail::FdSource;
using detail::MemorySource;


std::string at_byte(std::uint64_t offset) { return "byte " + std::to_string(offset); }
std::string at_frame(std::size_t frame, std::uint64_t offset) {
  return "frame " + std::to_string(frame) + " at byte " + std::to_string(offset);
}
std::string at_frame_data(std::size_t frame, std::uint64_t offset) {
  return "frame " + std::to_string(frame) + " data at byte " + std::to_string(offset);
}

// A short, printable excerpt of bytes for error messages.
std::string excerpt(const char* p, std::size_t n) {
  std::string s = "'";
  for (std::size_t i = 0; i < n && i < 12; ++i) {
    unsigned char c = static_cast<unsigned char>(p[i]);
    if (c >= 32 && c < 127) {
      s += char(c);
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      s += hex;
    }
  }
  return s + "'";
}

// Positive decimal integer in [1, max]; the whole token must be digits.
bool parse_positive(std::string_view t, long max, long& out) {
  if (t.empty() || t.size() > 10) return false;
  long v = 0;
  for (char c : t) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  if (v < 1 || v > max) return false;
  out = v;
  return true;
}

bool parse_ratio(std::string_view t, long& num, long& den) {
  auto colon = t.find(':');
  if (colon == std::string_view::npos) return false;
  return parse_positive(t.substr(0, colon), 0x7fffffffL, num) && parse_positive(t.substr(colon + 1), 0x7fffffffL, den);
}

Result<Y4mIndex> index_source(const ByteSource& src, const std::string& source) {
  char head[kY4mMaxHeaderBytes];
  long got = src.read_at(0, head, sizeof head);
  if (got < 0) return make_error(source, at_byte(0), std::string("read failed: ") + std::strerror(int(-got)));
  std::size_t header_bytes = 0;
  auto format = parse_y4m_header(std::string_view(head, std::size_t(got)), source, &header_bytes);
  if (!format.ok()) return format.error();
  Y4mIndex index;
  index.format = *format;
  const std::uint64_t payload = index.format.frame_bytes();
  const std::uint64_t size = src.size();
  std::uint64_t offset = header_bytes;
  char line[kY4mMaxFrameHeaderBytes];
  while (offset < size) {
    const std::size_t frame = index.frame_offsets.size();
    long n = src.read_at(offset, line, sizeof line);
    if (n < 0) return make_error(source, at_frame(frame, offset), std::string("read failed: ") + std::strerror(int(-n)));
    const std::size_t have = std::size_t(n);
    if (have < 5 || std::memcmp(line, "FRAME", 5) != 0) {
      if (have < 5 && std::memcmp(line, "FRAME", have) == 0)
        return make_error(source, at_frame(frame, offset), "truncated FRAME header");
      return make_error(source, at_frame(frame, offset),
                        "expected 'FRAME', found " + excerpt(line, have) + " (corrupt file or wrong frame size)");
    }
    const char* nl = static_cast<const char*>(std::memchr(line, '\n', have));
    if (!nl) {
      if (have < sizeof line) return make_error(source, at_frame(frame, offset), "truncated FRAME header (no newline)");
      return make_error(source, at_frame(frame, offset),
                        "FRAME header longer than " + std::to_string(kY4mMaxFrameHeaderBytes) + " bytes");
    }
    if (nl != line + 5 && line[5] != ' ')
      return make_error(source, at_frame(frame, offset), "expected 'FRAME' followed by a newline or a space");
    const std::uint64_t data = offset + std::uint64_t(nl - line) + 1;
    if (data + payload > size)
      return make_error(source, at_frame(frame, offset),
                        "truncated, " + std::to_string(size - data) + " of " + std::to_string(payload) +
                            " payload bytes (" + std::to_string(index.format.width) + "x" +
                            std::to_string(index.format.height) + " C" + y4m_chroma_name(index.format.chroma) + ")");
    index.frame_offsets.push_back(data);
    offset = data + payload;
  }
  if (index.frame_offsets.empty()) return make_error(source, at_byte(header_bytes), "no frame after the header");
  return index;
}

bool write_all(int fd, const void* data, std::size_t n) {
  const auto* p = static_cast<const std::uint8_t*>(data);
  std::size_t done = 0;
  while (done < n) {
    ssize_t w = ::write(fd, p + done, n - done);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    done += std::size_t(w);
  }
  return true;
}

}  // namespace

const char* y4m_chroma_name(Y4mChroma c) {
  switch (c) {
    case Y4mChroma::k420: return "420jpeg";
    case Y4mChroma::k422: return "422";
    case Y4mChroma::k444: return "444";
    case Y4mChroma::kMono: return "mono";
  }
  return "?";
}

int Y4mFormat::chroma_width() const {
  switch (chroma) {
    case Y4mChroma::k420:
    case Y4mChroma::k422: return (width + 1) / 2;
    case Y4mChroma::k444: return width;
    case Y4mChroma::kMono: return 0;
  }
  return 0;
}

int Y4mFormat::chroma_height() const {
  switch (chroma) {
    case Y4mChroma::k420: return (height + 1) / 2;
    case Y4mChroma::k422:
    case Y4mChroma::k444: return height;
    case Y4mChroma::kMono: return 0;
  }
  return 0;
}

std::size_t Y4mFormat::frame_bytes() const {
  return std::size_t(width) * std::size_t(height) + 2 * std::size_t(chroma_width()) * std::size_t(chroma_height());
}

std::int64_t Y4mFormat::frame_period_ns() const {
  if (fps_num <= 0 || fps_den <= 0) return 40'000'000;
  return (std::int64_t(1'000'000'000) * fps_den + fps_num / 2) / fps_num;
}

Result<Y4mFormat> parse_y4m_header(std::string_view bytes, const std::string& source, std::size_t* header_bytes) {
  static constexpr std::string_view kMagic = "YUV4MPEG2";
  if (bytes.size() < kMagic.size() || bytes.substr(0, kMagic.size()) != kMagic) {
    if (bytes.size() < kMagic.size() && kMagic.substr(0, bytes.size()) == bytes)
      return make_error(source, at_byte(bytes.size()), "truncated header");
    return make_error(source, at_byte(0),
                      "not a YUV4MPEG2 file (starts with " + excerpt(bytes.data(), bytes.size()) + ")");
  }
  const std::size_t limit = std::min(bytes.size(), kY4mMaxHeaderBytes);
  const std::size_t nl = bytes.substr(0, limit).find('\n');
  if (nl == std::string_view::npos) {
    if (bytes.size() < kY4mMaxHeaderBytes) return make_error(source, at_byte(bytes.size()), "truncated header (no newline)");
    return make_error(source, at_byte(0), "header longer than " + std::to_string(kY4mMaxHeaderBytes) + " bytes");
  }
  if (nl > kMagic.size() && bytes[kMagic.size()] != ' ')
    return make_error(source, at_byte(kMagic.size()), "expected a space after YUV4MPEG2");
  Y4mFormat f;
  f.chroma = Y4mChroma::k420;  // the format's default when C is absent
  bool have_w = false, have_h = false, have_f = false;
  std::size_t pos = kMagic.size();
  while (pos < nl) {
    if (bytes[pos] == ' ') {
      ++pos;
      continue;
    }
    std::size_t end = bytes.find(' ', pos);
    if (end == std::string_view::npos || end > nl) end = nl;
    const std::string_view tok = bytes.substr(pos, end - pos);
    const std::string_view val = tok.substr(1);
    const std::string where = at_byte(pos);
    long a = 0, b = 0;
    switch (tok[0]) {
      case 'W':
        if (!parse_positive(val, kY4mMaxDimension, a))
          return make_error(source, where, "bad width " + excerpt(tok.data(), tok.size()) + " (1.." + std::to_string(kY4mMaxDimension) + ")");
        f.width = int(a);
        have_w = true;
        break;
      case 'H':
        if (!parse_positive(val, kY4mMaxDimension, a))
          return make_error(source, where, "bad height " + excerpt(tok.data(), tok.size()) + " (1.." + std::to_string(kY4mMaxDimension) + ")");
        f.height = int(a);
        have_h = true;
        break;
      case 'F':
        if (!parse_ratio(val, a, b)) return make_error(source, where, "bad frame rate " + excerpt(tok.data(), tok.size()) + " (F<num>:<den>)");
        if (double(a) / double(b) > 1000.0) return make_error(source, where, "frame rate above 1000 fps");
        f.fps_num = int(a);
        f.fps_den = int(b);
        have_f = true;
        break;
      case 'I':
        if (val != "p" && val != "?")
          return make_error(source, where, "interlaced video (I" + std::string(val) + ") is not supported, only Ip");
        break;
      case 'C':
        if (val == "422") f.chroma = Y4mChroma::k422;
        else if (val == "420jpeg" || val == "420paldv" || val == "420mpeg2" || val == "420") f.chroma = Y4mChroma::k420;
        else if (val == "444") f.chroma = Y4mChroma::k444;
        else if (val == "mono") f.chroma = Y4mChroma::kMono;
        else
          return make_error(source, where,
                            "colour space C" + std::string(val) + " is not supported (8-bit 422, 420*, 444, mono)");
        break;
      case 'A':  // pixel aspect: not needed
      case 'X':  // application comments (ffmpeg's XYSCSS=422)
        break;
      default:
        return make_error(source, where, "unknown header field " + excerpt(tok.data(), tok.size()));
    }
    pos = end;
  }
  if (!have_w) return make_error(source, "header", "missing W (width)");
  if (!have_h) return make_error(source, "header", "missing H (height)");
  if (!have_f) return make_error(source, "header", "missing F (frame rate)");
  if (f.width % 2) return make_error(source, "header", "odd width " + std::to_string(f.width) + " (YUYV needs an even width)");
  if (header_bytes) *header_bytes = nl + 1;
  return f;
}

std::string format_y4m_header(const Y4mFormat& f) {
  char buf[128];
  std::snprintf(buf, sizeof buf, "YUV4MPEG2 W%d H%d F%d:%d Ip A1:1 C%s\n", f.width, f.height, f.fps_num, f.fps_den,
                y4m_chroma_name(f.chroma));
  return buf;
}

Result<Y4mIndex> index_y4m(std::string_view bytes, const std::string& source) {
  MemorySource src(bytes);
  return index_source(src, source);
}

void y4m_planar_to_yuyv(const Y4mFormat& f, const std::uint8_t* planar, std::uint8_t* yuyv, std::ptrdiff_t stride) {
  const int w = f.width, h = f.height, cw = f.chroma_width(), ch = f.chroma_height();
  const std::uint8_t* u_plane = planar + std::size_t(w) * h;
  const std::uint8_t* v_plane = u_plane + std::size_t(cw) * ch;
  detail::PlanarChroma chroma = detail::PlanarChroma::k422;
  switch (f.chroma) {
    case Y4mChroma::kMono: chroma = detail::PlanarChroma::kMono; break;
    case Y4mChroma::k420: chroma = detail::PlanarChroma::k420; break;
    case Y4mChroma::k422: chroma = detail::PlanarChroma::k422; break;
    case Y4mChroma::k444: chroma = detail::PlanarChroma::k444; break;
  }
  detail::planar_to_yuyv(chroma, planar, u_plane, v_plane, w, h, cw, yuyv, stride);
}

void yuyv_to_y4m_422(const YuyvView& image, std::uint8_t* planar) {
  const int w = image.width, h = image.height, cw = (w + 1) / 2;
  std::uint8_t* yp = planar;
  std::uint8_t* up = planar + std::size_t(w) * h;
  std::uint8_t* vp = up + std::size_t(cw) * h;
  for (int y = 0; y < h; ++y) {
    const std::uint8_t* r = image.row(y);
    std::uint8_t* yr = yp + std::size_t(y) * w;
    std::uint8_t* ur = up + std::size_t(y) * cw;
    std::uint8_t* vr = vp + std::size_t(y) * cw;
    for (int x = 0; x + 1 < w; x += 2) {
      yr[x] = r[2 * x];
      ur[x / 2] = r[2 * x + 1];
      yr[x + 1] = r[2 * x + 2];
      vr[x / 2] = r[2 * x + 3];
    }
  }
}

// ---------------------------------------------------------------- reader

Y4mFile::~Y4mFile() { close(); }

void Y4mFile::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

Status Y4mFile::open(const std::string& path) {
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
  planar_.assign(index_.format.frame_bytes(), 0);
  return {};
}

Status Y4mFile::read_frame_yuyv(int i, std::uint8_t* yuyv, std::ptrdiff_t stride) {
  if (fd_ < 0) return make_error(path_, "", "not open");
  if (i < 0 || i >= frame_count()) return make_error(path_, "frame " + std::to_string(i), "no such frame");
  const std::uint64_t offset = index_.frame_offsets[std::size_t(i)];
  FdSource src(fd_, 0);
  long n = src.read_at(offset, planar_.data(), planar_.size());
  if (n < 0) return make_error(path_, at_frame_data(std::size_t(i), offset), std::string("read failed: ") + std::strerror(int(-n)));
  if (std::size_t(n) != planar_.size())
    return make_error(path_, at_frame_data(std::size_t(i), offset),
                      "file shrank: " + std::to_string(n) + " of " + std::to_string(planar_.size()) + " payload bytes");
  y4m_planar_to_yuyv(index_.format, planar_.data(), yuyv, stride);
  return {};
}

// ---------------------------------------------------------------- writer

Y4mWriter::~Y4mWriter() { abandon(); }

void Y4mWriter::abandon() {
  if (fd_ >= 0) {
    ::close(fd_);
    ::unlink(partial_.c_str());
  }
  fd_ = -1;
}

Status Y4mWriter::open(const std::string& path, int width, int height, int fps_num, int fps_den) {
  abandon();
  if (width <= 0 || height <= 0 || width % 2 || width > kY4mMaxDimension || height > kY4mMaxDimension)
    return make_error(path, "", "bad frame size " + std::to_string(width) + "x" + std::to_string(height) + " (even width)");
  if (fps_num <= 0 || fps_den <= 0) return make_error(path, "", "bad frame rate");
  path_ = path;
  partial_ = path + ".partial";
  format_ = Y4mFormat{width, height, fps_num, fps_den, Y4mChroma::k422};
  fd_ = ::open(partial_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd_ < 0) return make_error(partial_, "", std::string("cannot create: ") + std::strerror(errno));
  planar_.assign(format_.frame_bytes(), 0);
  frames_ = 0;
  const std::string header = format_y4m_header(format_);
  if (!write_all(fd_, header.data(), header.size())) {
    int err = errno;
    abandon();
    return make_error(partial_, "", std::string("write failed: ") + std::strerror(err));
  }
  return {};
}

Status Y4mWriter::write_frame(const YuyvView& frame) {
  if (fd_ < 0) return make_error(path_, "", "not open");
  if (frame.width != format_.width || frame.height != format_.height)
    return make_error(path_, "frame " + std::to_string(frames_),
                      "frame is " + std::to_string(frame.width) + "x" + std::to_string(frame.height) + ", the file " +
                          std::to_string(format_.width) + "x" + std::to_string(format_.height));
  yuyv_to_y4m_422(frame, planar_.data());
  if (!write_all(fd_, "FRAME\n", 6) || !write_all(fd_, planar_.data(), planar_.size())) {
    int err = errno;
    abandon();
    return make_error(partial_, "frame " + std::to_string(frames_), std::string("write failed: ") + std::strerror(err));
  }
  ++frames_;
  return {};
}

Status Y4mWriter::finish() {
  if (fd_ < 0) return make_error(path_, "", "not open");
  if (::fsync(fd_) != 0 || ::close(fd_) != 0) {
    int err = errno;
    fd_ = -1;
    ::unlink(partial_.c_str());
    return make_error(partial_, "", std::string("write failed: ") + std::strerror(err));
  }
  fd_ = -1;
  if (::rename(partial_.c_str(), path_.c_str()) != 0) {
    int err = errno;
    ::unlink(partial_.c_str());
    return make_error(path_, "", std::string("rename failed: ") + std::strerror(err));
  }
  return {};
}

}  // namespace hullcap::hal
