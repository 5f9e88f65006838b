#pragma once
// Counting heap allocations, to prove that a processing loop allocates
// nothing per frame (architecture rule "fixed memory").
//
//   hullcap::alloc::Scope scope;        // counts from here
//   for (...) process_frame();
//   REQUIRE(scope.count() == 0);        // operator new + malloc/calloc/realloc calls
//
// The counting hooks (replacements of the global operator new and, on glibc,
// wrappers of malloc/calloc/realloc) must exist exactly ONCE per program.
// Install them in one translation unit of the executable with
//
//   #define HULLCAP_INSTALL_ALLOCATION_HOOKS
//   #include "hullcap/core/alloc_counter.hpp"
//
// (the `hullcap` tool does it in tools/src/main.cpp; a test file does it
// itself). Never define them in a library: an archive member that defines
// operator new is pulled into every program linking the library.
// Without hooks, hooks_installed() is false and counts stay 0.

#include <atomic>
#include <cstddef>
#include <cstdint>

namespace hullcap::alloc {

inline std::atomic<std::uint64_t> g_allocations{0};
inline std::atomic<bool> g_hooks_installed{false};

inline std::uint64_t total() { return g_allocations.load(std::memory_order_relaxed); }
inline bool hooks_installed() { return g_hooks_installed.load(std::memory_order_relaxed); }

class Scope {
 public:
  Scope() : start_(total()) {}
  std::uint64_t count() const { return total() - start_; }
  void restart() { start_ = total(); }

 private:
  std::uint64_t start_;
};

}  // namespace hullcap::alloc

#ifdef HULLCAP_INSTALL_ALLOCATION_HOOKS
#include <cstdlib>
#include <new>

#if defined(__GLIBC__)
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* malloc(std::size_t n) {
  hullcap::alloc::g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) {
  hullcap::alloc::g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) {
  hullcap::alloc::g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, n);
}
}
#define HULLCAP_ALLOC_RAW(n) __libc_malloc(n)
#else
#define HULLCAP_ALLOC_RAW(n) std::malloc(n)
#endif

namespace hullcap::alloc::detail {
inline void* counted_new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  void* p = HULLCAP_ALLOC_RAW(n ? n : 1);
  if (!p) throw std::bad_alloc();
  return p;
}
inline void* counted_new_aligned(std::size_t n, std::size_t align) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (align < sizeof(void*)) align = sizeof(void*);
  std::size_t size = ((n ? n : 1) + align - 1) / align * align;  // aligned_alloc wants a multiple
  void* p = std::aligned_alloc(align, size);
  if (!p) throw std::bad_alloc();
  return p;
}
struct Installer {
  Installer() { g_hooks_installed.store(true); }
};
static Installer g_installer;
}  // namespace hullcap::alloc::detail

void* operator new(std::size_t n) { return hullcap::alloc::detail::counted_new(n); }
void* operator new[](std::size_t n) { return hullcap::alloc::detail::counted_new(n); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  hullcap::alloc::g_allocations.fetch_add(1, std::memory_order_relaxed);
  return HULLCAP_ALLOC_RAW(n ? n : 1);
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  hullcap::alloc::g_allocations.fetch_add(1, std::memory_order_relaxed);
  return HULLCAP_ALLOC_RAW(n ? n : 1);
}
void* operator new(std::size_t n, std::align_val_t a) {
  return hullcap::alloc::detail::counted_new_aligned(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a) {
  return hullcap::alloc::detail::counted_new_aligned(n, static_cast<std::size_t>(a));
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
#undef HULLCAP_ALLOC_RAW
#endif  // HULLCAP_INSTALL_ALLOCATION_HOOKS
