// The vectorised OBE-stage kernels (fit_kernels.hpp): one body
// (fit_kernels_impl.hpp) on three lane types: scalar float (everywhere),
// AVX2 + FMA (8 lanes) and AVX-512 (16 lanes), the wide ones compiled with
// `#pragma GCC target` so that the build stays baseline x86-64 and the CPU
// decides at run time (as the silhouette classifier does).

#include "fit_kernels.hpp"

#include <cmath>
#include <cstdint>
#include <cstring>

namespace hullcap::fit::kernels {

// ---------------------------------------------------------------- scalar
namespace scalar {
constexpr int kLanes = 1;
struct V {
  float v;
};
using M = bool;
inline V set1(float a) { return {a}; }
inline V load(const float* p) { return {*p}; }
inline void store(float* p, V a) { *p = a.v; }
inline V load_u8(const std::uint8_t* p) { return {static_cast<float>(*p)}; }
inline void store_u8(std::uint8_t* p, V a) { *p = static_cast<std::uint8_t>(a.v); }
inline V operator+(V a, V b) { return {a.v + b.v}; }
inline V operator-(V a, V b) { return {a.v - b.v}; }
inline V operator*(V a, V b) { return {a.v * b.v}; }
inline V operator/(V a, V b) { return {a.v / b.v}; }
inline V fma(V a, V b, V c) { return {a.v * b.v + c.v}; }   // a b + c
inline V fms(V a, V b, V c) { return {a.v * b.v - c.v}; }   // a b - c
inline V fnma(V a, V b, V c) { return {c.v - a.v * b.v}; }  // c - a b
inline V sqrt(V a) { return {std::sqrt(a.v)}; }
inline V vmax(V a, V b) { return {a.v > b.v ? a.v : b.v}; }
inline M lt(V a, V b) { return a.v < b.v; }
inline M eq(V a, V b) { return a.v == b.v; }
inline M mand(M a, M b) { return a && b; }
inline M mnot(M a) { return !a; }
inline V select(M m, V a, V b) { return m ? a : b; }
inline M first(int k) { return k > 0; }
inline V lookup16(const float* table, V index) { return {table[static_cast<int>(index.v)]}; }
inline double hsum(V a) { return a.v; }
struct Sum {
  double total_ = 0;
  void add(V a, M m) {
    if (m) total_ += a.v;
  }
  double total() const { return total_; }
};
#include "fit_kernels_impl.hpp"
}  // namespace scalar

const Kernels kScalar = {"scalar", scalar::assign_voxels, scalar::assign_rays, scalar::accumulate_voxels};

// GCC's `#pragma GCC target` regions (clang does not have them: scalar there).
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(HULLCAP_FIT_NO_WIDE)
#define HULLCAP_FIT_WIDE 1
}  // namespace hullcap::fit::kernels
// GCC 12's AVX-512 headers trip its own uninitialised-value warnings
// (_mm512_undefined_* idioms) once inlined into code like ours.
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>
namespace hullcap::fit::kernels {
// The lane types are passed in registers between inline functions of the
// same target region only: the ABI note does not apply.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"

// ------------------------------------------------------------- AVX2 + FMA
#pragma GCC push_options
#pragma GCC target("avx2,fma")
namespace avx2 {
constexpr int kLanes = 8;
struct V {
  __m256 v;
};
using M = __m256;
inline V set1(float a) { return {_mm256_set1_ps(a)}; }
inline V load(const float* p) { return {_mm256_loadu_ps(p)}; }
inline void store(float* p, V a) { _mm256_storeu_ps(p, a.v); }
inline V load_u8(const std::uint8_t* p) {
  std::int64_t eight;
  std::memcpy(&eight, p, sizeof eight);
  return {_mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_cvtsi64_si128(eight)))};
}
inline void store_u8(std::uint8_t* p, V a) {
  alignas(32) std::int32_t lanes[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(lanes), _mm256_cvttps_epi32(a.v));
  for (int j = 0; j < 8; ++j) p[j] = static_cast<std::uint8_t>(lanes[j]);
}
inline V operator+(V a, V b) { return {_mm256_add_ps(a.v, b.v)}; }
inline V operator-(V a, V b) { return {_mm256_sub_ps(a.v, b.v)}; }
inline V operator*(V a, V b) { return {_mm256_mul_ps(a.v, b.v)}; }
inline V operator/(V a, V b) { return {_mm256_div_ps(a.v, b.v)}; }
inline V fma(V a, V b, V c) { return {_mm256_fmadd_ps(a.v, b.v, c.v)}; }
inline V fms(V a, V b, V c) { return {_mm256_fmsub_ps(a.v, b.v, c.v)}; }
inline V fnma(V a, V b, V c) { return {_mm256_fnmadd_ps(a.v, b.v, c.v)}; }
inline V sqrt(V a) { return {_mm256_sqrt_ps(a.v)}; }
inline V vmax(V a, V b) { return {_mm256_max_ps(a.v, b.v)}; }
inline M lt(V a, V b) { return _mm256_cmp_ps(a.v, b.v, _CMP_LT_OQ); }
inline M eq(V a, V b) { return _mm256_cmp_ps(a.v, b.v, _CMP_EQ_OQ); }
inline M mand(M a, M b) { return _mm256_and_ps(a, b); }
inline M mnot(M a) { return _mm256_xor_ps(a, _mm256_castsi256_ps(_mm256_set1_epi32(-1))); }
inline V select(M m, V a, V b) { return {_mm256_blendv_ps(b.v, a.v, m)}; }
inline M first(int k) {
  return _mm256_cmp_ps(_mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7), _mm256_set1_ps(static_cast<float>(k)), _CMP_LT_OQ);
}
inline V lookup16(const float* table, V index) {
  const __m256i i = _mm256_cvttps_epi32(index.v);
  const __m256 lo = _mm256_permutevar8x32_ps(_mm256_loadu_ps(table), i);
  const __m256 hi = _mm256_permutevar8x32_ps(_mm256_loadu_ps(table + 8), i);
  const __m256 upper = _mm256_castsi256_ps(_mm256_cmpgt_epi32(i, _mm256_set1_epi32(7)));
  return {_mm256_blendv_ps(lo, hi, upper)};
}
inline double hsum(V a) {
  const __m256d s = _mm256_add_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(a.v)), _mm256_cvtps_pd(_mm256_extractf128_ps(a.v, 1)));
  alignas(32) double l[4];
  _mm256_store_pd(l, s);
  return (l[0] + l[1]) + (l[2] + l[3]);
}
struct Sum {
  __m256d lo, hi;
  Sum() : lo(_mm256_setzero_pd()), hi(_mm256_setzero_pd()) {}
  void add(V a, M m) {
    const __m256 x = _mm256_and_ps(a.v, m);
    lo = _mm256_add_pd(lo, _mm256_cvtps_pd(_mm256_castps256_ps128(x)));
    hi = _mm256_add_pd(hi, _mm256_cvtps_pd(_mm256_extractf128_ps(x, 1)));
  }
  double total() const {
    alignas(32) double l[4];
    _mm256_store_pd(l, _mm256_add_pd(lo, hi));
    return (l[0] + l[1]) + (l[2] + l[3]);
  }
};
#include "fit_kernels_impl.hpp"
}  // namespace avx2
#pragma GCC pop_options

// ---------------------------------------------------------------- AVX-512
#pragma GCC push_options
#pragma GCC target("avx512f,avx512dq,avx512vl,avx512bw,avx2,fma")
namespace avx512 {
constexpr int kLanes = 16;
struct V {
  __m512 v;
};
using M = __mmask16;
inline V set1(float a) { return {_mm512_set1_ps(a)}; }
inline V load(const float* p) { return {_mm512_loadu_ps(p)}; }
inline void store(float* p, V a) { _mm512_storeu_ps(p, a.v); }
inline V load_u8(const std::uint8_t* p) {
  return {_mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p))))};
}
inline void store_u8(std::uint8_t* p, V a) {
  _mm_storeu_si128(reinterpret_cast<__m128i*>(p), _mm512_cvtepi32_epi8(_mm512_cvttps_epi32(a.v)));
}
inline V operator+(V a, V b) { return {_mm512_add_ps(a.v, b.v)}; }
inline V operator-(V a, V b) { return {_mm512_sub_ps(a.v, b.v)}; }
inline V operator*(V a, V b) { return {_mm512_mul_ps(a.v, b.v)}; }
inline V operator/(V a, V b) { return {_mm512_div_ps(a.v, b.v)}; }
inline V fma(V a, V b, V c) { return {_mm512_fmadd_ps(a.v, b.v, c.v)}; }
inline V fms(V a, V b, V c) { return {_mm512_fmsub_ps(a.v, b.v, c.v)}; }
inline V fnma(V a, V b, V c) { return {_mm512_fnmadd_ps(a.v, b.v, c.v)}; }
inline V sqrt(V a) { return {_mm512_sqrt_ps(a.v)}; }
inline V vmax(V a, V b) { return {_mm512_max_ps(a.v, b.v)}; }
inline M lt(V a, V b) { return _mm512_cmp_ps_mask(a.v, b.v, _CMP_LT_OQ); }
inline M eq(V a, V b) { return _mm512_cmp_ps_mask(a.v, b.v, _CMP_EQ_OQ); }
inline M mand(M a, M b) { return static_cast<M>(a & b); }
inline M mnot(M a) { return static_cast<M>(~a); }
inline V select(M m, V a, V b) { return {_mm512_mask_blend_ps(m, b.v, a.v)}; }
inline M first(int k) { return k >= 16 ? static_cast<M>(0xffff) : static_cast<M>((1u << (k > 0 ? k : 0)) - 1u); }
inline V lookup16(const float* table, V index) {
  return {_mm512_permutexvar_ps(_mm512_cvttps_epi32(index.v), _mm512_loadu_ps(table))};
}
inline double hsum(V a) {
  const __m512d lo = _mm512_cvtps_pd(_mm512_castps512_ps256(a.v));
  const __m512d hi = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a.v), 1)));
  return _mm512_reduce_add_pd(_mm512_add_pd(lo, hi));
}
struct Sum {
  __m512d lo, hi;
  Sum() : lo(_mm512_setzero_pd()), hi(_mm512_setzero_pd()) {}
  void add(V a, M m) {
    const __m512 x = _mm512_maskz_mov_ps(m, a.v);
    lo = _mm512_add_pd(lo, _mm512_cvtps_pd(_mm512_castps512_ps256(x)));
    hi = _mm512_add_pd(hi, _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(x), 1))));
  }
  double total() const { return _mm512_reduce_add_pd(_mm512_add_pd(lo, hi)); }
};
#include "fit_kernels_impl.hpp"
}  // namespace avx512
#pragma GCC pop_options

#pragma GCC diagnostic pop

const Kernels kAvx2 = {"avx2", avx2::assign_voxels, avx2::assign_rays, avx2::accumulate_voxels};
const Kernels kAvx512 = {"avx512", avx512::assign_voxels, avx512::assign_rays, avx512::accumulate_voxels};

bool cpu_has_avx2_fma() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}
bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
         __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512bw") && cpu_has_avx2_fma();
}
#endif

const Kernels* kernels_at(int level) {
  if (level == 0) return &kScalar;
#ifdef HULLCAP_FIT_WIDE
  if (level == 1 && cpu_has_avx2_fma()) return &kAvx2;
  if (level == 2 && cpu_has_avx512()) return &kAvx512;
#endif
  return nullptr;
}

const Kernels& best_kernels() {
  static const Kernels* const chosen = [] {
    for (int level = 2; level > 0; --level)
      if (const Kernels* k = kernels_at(level)) return k;
    return &kScalar;
  }();
  return *chosen;
}

}  // namespace hullcap::fit::kernels
