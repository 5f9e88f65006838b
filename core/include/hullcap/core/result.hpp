#pragma once
// Errors without exceptions (libcamera style): a function that can fail
// returns Result<T> (a value or an Error) or Status (= Result<void>).
// An Error names the source (file, stream, device), the place in it (line,
// key, byte) and the reason, so that a person can act on the one line.

#include <string>
#include <utility>
#include <variant>

namespace hullcap {

struct Error {
  std::string source;  // "rig.json", "console", "/dev/video0"
  std::string where;   // "line 12", "key cameras[2].fx", "byte 40"; may be empty
  std::string reason;  // "expected a number"

  // "source:where: reason" (the form compilers use; one line).
  std::string text() const {
    std::string s = source;
    if (!where.empty()) s += ":" + where;
    s += ": " + reason;
    return s;
  }
};

template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}  // NOLINT: implicit by design
  Result(Error error) : v_(std::move(error)) {}  // NOLINT
  bool ok() const { return v_.index() == 0; }
  explicit operator bool() const { return ok(); }
  T& value() & { return std::get<0>(v_); }
  const T& value() const& { return std::get<0>(v_); }
  T&& value() && { return std::get<0>(std::move(v_)); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() { return value(); }
  const T& operator*() const { return value(); }
  const Error& error() const { return std::get<1>(v_); }

 private:
  std::variant<T, Error> v_;
};

template <>
class [[nodiscard]] Result<void> {
 public:
  Result() = default;
  Result(Error error) : error_(std::move(error)), ok_(false) {}  // NOLINT
  bool ok() const { return ok_; }
  explicit operator bool() const { return ok_; }
  const Error& error() const { return error_; }

 private:
  Error error_;
  bool ok_ = true;
};

using Status = Result<void>;

inline Error make_error(std::string source, std::string where, std::string reason) {
  return Error{std::move(source), std::move(where), std::move(reason)};
}

}  // namespace hullcap
