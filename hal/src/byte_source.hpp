#pragma once
// Random-access bytes for the strict file parsers (y4m, AVI): the same
// parser runs over a file (pread, no buffering of the whole file) and over
// memory (tests and fuzzers). Internal to hal.
#include <errno.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>

#include "hullcap/core/result.hpp"

namespace hullcap::hal::detail {

class ByteSource {
 public:
  virtual ~ByteSource() = default;
  // Reads up to n bytes at offset; returns the count (short at the end) or -errno.
  virtual long read_at(std::uint64_t offset, void* buffer, std::size_t n) const = 0;
  virtual std::uint64_t size() const = 0;
  // Exactly n bytes at offset, or false.
  bool read_exact(std::uint64_t offset, void* buffer, std::size_t n) const {
    return read_at(offset, buffer, n) == long(n);
  }
};

class MemorySource final : public ByteSource {
 public:
  explicit MemorySource(std::string_view bytes) : bytes_(bytes) {}
  long read_at(std::uint64_t offset, void* buffer, std::size_t n) const override {
    if (offset >= bytes_.size()) return 0;
    std::size_t k = std::min<std::size_t>(n, bytes_.size() - std::size_t(offset));
    std::memcpy(buffer, bytes_.data() + offset, k);
    return long(k);
  }
  std::uint64_t size() const override { return bytes_.size(); }

 private:
  std::string_view bytes_;
};

class FdSource final : public ByteSource {
 public:
  FdSource(int fd, std::uint64_t size) : fd_(fd), size_(size) {}
  long read_at(std::uint64_t offset, void* buffer, std::size_t n) const override {
    std::size_t got = 0;
    auto* p = static_cast<std::uint8_t*>(buffer);
    while (got < n) {
      ssize_t r = ::pread(fd_, p + got, n - got, off_t(offset + got));
      if (r < 0 && errno == EINTR) continue;
      if (r < 0) return -errno;
      if (r == 0) break;
      got += std::size_t(r);
    }
    return long(got);
  }
  std::uint64_t size() const override { return size_; }

 private:
  int fd_;
  std::uint64_t size_;
};

// Opens a regular file read-only: fd and size, or an error naming the path
// (fd is -1 then).
inline Status open_regular_file(const std::string& path, int& fd, std::uint64_t& size) {
  fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return make_error(path, "", std::string("cannot open: ") + std::strerror(errno));
  struct stat st{};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    fd = -1;
    return make_error(path, "", "not a regular file");
  }
  size = std::uint64_t(st.st_size);
  return {};
}

}  // namespace hullcap::hal::detail
