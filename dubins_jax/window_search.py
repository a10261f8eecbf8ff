"""The trackers' windowed searches over a reference, and a compiled CPU kernel for them.

Notation: a reference's positions xs, ys (M,); a vehicle position (px, py); a window of n
consecutive reference indices.  The searches, each a function of one sample (vmap them):

  * `nearest`: the nearest point among the 2W + 1 indices [c − W, c + W] (shifted to stay
    inside [0, M − 1]; ties to the lower index); (index, distance).
  * `first_beyond`: the first index of j, j + 1, ..., j + n − 1 (clamped to [0, M − 1])
    whose point is at least √r2 from the vehicle, the last of them if none is; (index).
  * `nearest_then_beyond`: pure pursuit's two, `nearest` then `first_beyond` from its index,
    in one call (the kernel reads each sample's position once); (index, aim index).

Each has two implementations that give the same bits.  The pure-JAX one reads the window
with per-sample gathers, which XLA's CPU backend emits one element at a time, and that is
most of a tracker's time per step.  On a CPU, a C++ kernel called through XLA's FFI
(`jax.ffi`) reads each sample's window with contiguous vector loads.  It is built with the
C++ compiler at the first search of a process (`g++ -O3 -march=native -ffp-contract=off`,
against `jax.ffi.include_dir()`; about 5 CPU s), kept in a cache folder for the next process
(`DUBINS_JAX_CACHE_DIR/kernels`, else the per-user cache folder, else a temporary one), and
checked bit for bit against the pure-JAX search before it is used.  Without a compiler, when
the build or the check fails, with `DUBINS_JAX_SEARCH_KERNEL=0`, or on another backend (a
GPU), the pure-JAX search runs: `kernel_status()` says which, and why.

Bits: d2 = dx·dx + dy·dy is what XLA computes, except that XLA's CPU backend may contract
it to fma(dx, dx, dy·dy) (it does in its default pipeline and not at
`--xla_backend_optimization_level=0`), so the kernel is compiled without contraction and
has both forms; the check picks the one that matches XLA in this process, or disables the
kernel.  NaN is the one exception: XLA's minimum propagates it in some programs and not in
others (its vmapped search over 4,096 samples returns +inf where 64 samples return NaN), so
no kernel can follow it; the kernel's minimum propagates NaN.  With a NaN position (a rollout
that has gone non-finite) both give the window's last index and a distance that is not
below any threshold (NaN, or XLA's +inf); with NaN inside the reference's window XLA's own
index depends on the batch size.

Derivatives: the index is an integer; the kernel's distance gets its derivative from the
nearest point, d‖p − q‖ = ((q − p)·(dq − dp)) / ‖p − q‖, computed in JAX.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .compile_cache import _OFF, chosen_dir

ENV_SWITCH = "DUBINS_JAX_SEARCH_KERNEL"  # "0" (or off/false/no): always the pure-JAX search
_VERSION = 2  # in the targets' names and the cache key: bump when the source's meaning changes
_NEAREST = f"dubins_jax_nearest_v{_VERSION}"
_BEYOND = f"dubins_jax_first_beyond_v{_VERSION}"
_PURSUIT = f"dubins_jax_pursuit_v{_VERSION}"
FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-std=c++17", "-shared", "-fPIC")

_SOURCE = r"""
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#define DUBINS_JAX_INLINE inline __attribute__((always_inline))

// A finite d2 >= 0 or +inf orders like its bits as an integer; |bits| puts every NaN above +inf.
template <typename T> struct Key;
template <> struct Key<float> {
  using I = int32_t;
  static constexpr I kAbs = 0x7fffffff, kInf = 0x7f800000;
};
template <> struct Key<double> {
  using I = int64_t;
  static constexpr I kAbs = 0x7fffffffffffffffLL, kInf = 0x7ff0000000000000LL;
};

template <typename T, bool Fma>
static inline T dist2(T x, T y, T px, T py) {
  T dx = x - px, dy = y - py;
  if constexpr (Fma) return std::fma(dx, dx, dy * dy);
  else return dx * dx + dy * dy;
}

template <typename T>
static inline typename Key<T>::I key(T d2) {
  typename Key<T>::I b;
  std::memcpy(&b, &d2, sizeof b);
  return b & Key<T>::kAbs;
}

// The portable loops (the compiler vectorises them as it can).
template <typename T, bool Fma>
static void nearest_loop(const T* x, const T* y, int64_t n, T px, T py, typename Key<T>::I* lo_out,
                         typename Key<T>::I* hi_out, typename Key<T>::I* first_out) {
  using I = typename Key<T>::I;
  I lo = std::numeric_limits<I>::max(), hi = 0, first = static_cast<I>(n);
  for (int64_t k = 0; k < n; ++k) {
    I b = key(dist2<T, Fma>(x[k], y[k], px, py));
    lo = b < lo ? b : lo;
    hi = b > hi ? b : hi;
  }
  for (int64_t k = 0; k < n; ++k) {  // the first index that attains the minimum
    I b = key(dist2<T, Fma>(x[k], y[k], px, py));
    I cand = b == lo ? static_cast<I>(k) : static_cast<I>(n);
    first = cand < first ? cand : first;
  }
  *lo_out = lo, *hi_out = hi, *first_out = first;
}

template <typename T, bool Fma>
static int64_t beyond_loop(const T* xs, const T* ys, int64_t m, T px, T py, int64_t j, T r2, int64_t n) {
  int64_t first = n - 1;
  for (int64_t k = 0; k < n; ++k) {
    int64_t i = std::clamp<int64_t>(j + k, 0, m - 1);
    int64_t cand = dist2<T, Fma>(xs[i], ys[i], px, py) >= r2 ? k : n - 1;
    first = cand < first ? cand : first;
  }
  return first;
}

#if defined(__AVX512F__) && !defined(DUBINS_JAX_PORTABLE)
#include <immintrin.h>
// AVX-512: the window in chunks of one vector (16 floats or 8 doubles), the last chunk ending at
// the window's end (it overlaps the one before, which changes neither a minimum nor a first index).
template <typename T> struct Simd;
template <> struct Simd<float> {
  using V = __m512;
  using VI = __m512i;
  static constexpr int N = 16;
  static V load(const float* p) { return _mm512_loadu_ps(p); }
  static V set1(float a) { return _mm512_set1_ps(a); }
  static V sub(V a, V b) { return _mm512_sub_ps(a, b); }
  static V mul(V a, V b) { return _mm512_mul_ps(a, b); }
  static V add(V a, V b) { return _mm512_add_ps(a, b); }
  static V fmadd(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
  static VI keys(V d2) { return _mm512_and_si512(_mm512_castps_si512(d2), _mm512_set1_epi32(Key<float>::kAbs)); }
  static VI min(VI a, VI b) { return _mm512_min_epi32(a, b); }
  static VI max(VI a, VI b) { return _mm512_max_epi32(a, b); }
  static VI iset1(int64_t a) { return _mm512_set1_epi32(static_cast<int32_t>(a)); }
  static int64_t rmin(VI a) { return _mm512_reduce_min_epi32(a); }
  static uint64_t eq(VI a, VI b) { return _mm512_cmpeq_epi32_mask(a, b); }
  static uint64_t ge(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_GE_OQ); }
  static uint64_t lt(VI a, VI b) { return _mm512_cmplt_epi32_mask(a, b); }
  static uint64_t gt(VI a, VI b) { return _mm512_cmpgt_epi32_mask(a, b); }
  static VI lanes() { return _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0); }
  static VI mask_add(VI src, uint64_t k, VI a, VI b) {
    return _mm512_mask_add_epi32(src, static_cast<__mmask16>(k), a, b);
  }
  static VI mask_mov(VI src, uint64_t k, VI a) { return _mm512_mask_mov_epi32(src, static_cast<__mmask16>(k), a); }
};
template <> struct Simd<double> {
  using V = __m512d;
  using VI = __m512i;
  static constexpr int N = 8;
  static V load(const double* p) { return _mm512_loadu_pd(p); }
  static V set1(double a) { return _mm512_set1_pd(a); }
  static V sub(V a, V b) { return _mm512_sub_pd(a, b); }
  static V mul(V a, V b) { return _mm512_mul_pd(a, b); }
  static V add(V a, V b) { return _mm512_add_pd(a, b); }
  static V fmadd(V a, V b, V c) { return _mm512_fmadd_pd(a, b, c); }
  static VI keys(V d2) { return _mm512_and_si512(_mm512_castpd_si512(d2), _mm512_set1_epi64(Key<double>::kAbs)); }
  static VI min(VI a, VI b) { return _mm512_min_epi64(a, b); }
  static VI max(VI a, VI b) { return _mm512_max_epi64(a, b); }
  static VI iset1(int64_t a) { return _mm512_set1_epi64(a); }
  static int64_t rmin(VI a) { return _mm512_reduce_min_epi64(a); }
  static uint64_t eq(VI a, VI b) { return _mm512_cmpeq_epi64_mask(a, b); }
  static uint64_t ge(V a, V b) { return _mm512_cmp_pd_mask(a, b, _CMP_GE_OQ); }
  static uint64_t lt(VI a, VI b) { return _mm512_cmplt_epi64_mask(a, b); }
  static uint64_t gt(VI a, VI b) { return _mm512_cmpgt_epi64_mask(a, b); }
  static VI lanes() { return _mm512_set_epi64(7, 6, 5, 4, 3, 2, 1, 0); }
  static VI mask_add(VI src, uint64_t k, VI a, VI b) {
    return _mm512_mask_add_epi64(src, static_cast<__mmask8>(k), a, b);
  }
  static VI mask_mov(VI src, uint64_t k, VI a) { return _mm512_mask_mov_epi64(src, static_cast<__mmask8>(k), a); }
};

template <typename T, bool Fma>
static inline typename Simd<T>::V dist2v(const T* x, const T* y, typename Simd<T>::V px, typename Simd<T>::V py) {
  using S = Simd<T>;
  auto dx = S::sub(S::load(x), px), dy = S::sub(S::load(y), py);
  if constexpr (Fma) return S::fmadd(dx, dx, S::mul(dy, dy));
  else return S::add(S::mul(dx, dx), S::mul(dy, dy));
}
#endif

#if defined(__AVX512F__) && !defined(DUBINS_JAX_PORTABLE)
// A window of N <= n <= 4N points as NC chunks, NC known when compiled, so that every chunk's keys
// stay in a register: the smallest key (lo), the largest (hi: above +inf's when a d2 is NaN), and
// the first index that holds the smallest, from a 64-bit mask with one bit per index (a chunk
// at offset c sets bits c..c + N - 1; the overlapping last chunk sets bits already set or not,
// as the keys they stand for are the same).  No branch on the data.
template <typename T, bool Fma, int NC>
static DUBINS_JAX_INLINE void nearest_chunks(const T* x, const T* y, int64_t n, T px, T py, typename Key<T>::I* lo,
                                  typename Key<T>::I* hi, typename Key<T>::I* first) {
  using I = typename Key<T>::I;
  using S = Simd<T>;
  const auto vx = S::set1(px), vy = S::set1(py);
  typename S::VI k[NC];
  int64_t off[NC];
  for (int i = 0; i < NC; ++i) {
    off[i] = i + 1 == NC ? n - S::N : i * S::N;
    k[i] = S::keys(dist2v<T, Fma>(x + off[i], y + off[i], vx, vy));
  }
  auto vlo = k[0], vhi = k[0];
  for (int i = 1; i < NC; ++i) vlo = S::min(vlo, k[i]), vhi = S::max(vhi, k[i]);
  *lo = static_cast<I>(S::rmin(vlo));
  *hi = S::gt(vhi, S::iset1(Key<T>::kInf)) ? Key<T>::kInf + 1 : 0;
  const auto target = S::iset1(*lo);
  uint64_t at = 0;
  for (int i = 0; i < NC; ++i) at |= S::eq(k[i], target) << off[i];
  *first = static_cast<I>(__builtin_ctzll(at | (1ULL << 63)));  // a bit is set unless lo is a NaN's
}

// A longer window in one pass: per lane, the smallest key seen and the first index that attains
// it (a later chunk replaces them only with a smaller key); then the smallest key over the lanes
// and the lowest index among the lanes that hold it.
template <typename T, bool Fma>
static void nearest_pass(const T* x, const T* y, int64_t n, T px, T py, typename Key<T>::I* lo,
                         typename Key<T>::I* hi, typename Key<T>::I* first) {
  using I = typename Key<T>::I;
  using S = Simd<T>;
  const auto vx = S::set1(px), vy = S::set1(py);
  auto vlo = S::iset1(std::numeric_limits<I>::max()), vhi = S::iset1(0), vidx = S::iset1(n);
  const auto lane = S::lanes();
  for (int64_t base = 0;; base += S::N) {  // no branch on the data: the trip count depends on n alone
    const int64_t c = std::min<int64_t>(base, n - S::N);
    const auto k = S::keys(dist2v<T, Fma>(x + c, y + c, vx, vy));
    vidx = S::mask_add(vidx, S::lt(k, vlo), lane, S::iset1(c));
    vlo = S::min(vlo, k);
    vhi = S::max(vhi, k);
    if (c == n - S::N) break;
  }
  *lo = static_cast<I>(S::rmin(vlo));
  *hi = S::gt(vhi, S::iset1(Key<T>::kInf)) ? Key<T>::kInf + 1 : 0;
  *first = static_cast<I>(S::rmin(S::mask_mov(S::iset1(n), S::eq(vlo, S::iset1(*lo)), vidx)));
}
#endif

// How many chunks a window of n points takes in `nearest_chunks` (0: another loop reads it).  Up
// to four: with six (41 doubles) the one-pass loop was faster (10 against 12 ns per sample).
template <typename T>
static int chunks_of(int64_t n) {
#if defined(__AVX512F__) && !defined(DUBINS_JAX_PORTABLE)
  constexpr int64_t N = Simd<T>::N;
  return n >= N && n <= 4 * N ? static_cast<int>((n + N - 1) / N) : 0;
#else
  return 0;
#endif
}

// One sample's nearest point; NC = chunks_of<T>(n), the same for every sample of a call (the batch
// loop is compiled once per NC, so that each sample's search is inlined into it).
template <typename T, bool Fma, int NC>
static DUBINS_JAX_INLINE void nearest_one(const T* xs, const T* ys, int64_t m, T px, T py, int64_t center,
                                          int64_t window, int32_t* out_index, T* out_dist) {
  using I = typename Key<T>::I;
  const int64_t n = std::min<int64_t>(2 * window + 1, m);
  const int64_t start = std::clamp<int64_t>(center - window, 0, m - n);
  const T* x = xs + start;
  const T* y = ys + start;
  I lo, hi, first;
#if defined(__AVX512F__) && !defined(DUBINS_JAX_PORTABLE)
  if constexpr (NC > 0) nearest_chunks<T, Fma, NC>(x, y, n, px, py, &lo, &hi, &first);
  else if (n >= Simd<T>::N) nearest_pass<T, Fma>(x, y, n, px, py, &lo, &hi, &first);
  else nearest_loop<T, Fma>(x, y, n, px, py, &lo, &hi, &first);
#else
  nearest_loop<T, Fma>(x, y, n, px, py, &lo, &hi, &first);
#endif
  if (hi > Key<T>::kInf) {  // a NaN: the minimum is NaN and no entry equals it
    *out_index = static_cast<int32_t>(start + n - 1);
    *out_dist = std::numeric_limits<T>::quiet_NaN();
    return;
  }
  T best;
  std::memcpy(&best, &lo, sizeof best);
  *out_index = static_cast<int32_t>(start + first);
  *out_dist = std::sqrt(best);
}

// f(Fma, NC) with both as compile-time constants (std::integral_constant).
template <typename T, typename F>
static void dispatch(int64_t fma, int64_t n, F&& f) {
  auto go = [&](auto Fma) {
    switch (chunks_of<T>(n)) {
      case 1: return f(Fma, std::integral_constant<int, 1>{});
      case 2: return f(Fma, std::integral_constant<int, 2>{});
      case 3: return f(Fma, std::integral_constant<int, 3>{});
      case 4: return f(Fma, std::integral_constant<int, 4>{});
      default: return f(Fma, std::integral_constant<int, 0>{});
    }
  };
  if (fma) go(std::true_type{});
  else go(std::false_type{});
}

constexpr int64_t kHead = 48;  // indices the aim search reads before its first branch (at most 64 - 16)

template <typename T, bool Fma>
static DUBINS_JAX_INLINE int32_t beyond_one(const T* xs, const T* ys, int64_t m, T px, T py, int64_t j, T r2,
                                            int64_t n) {
  int64_t first = n - 1;
#if defined(__AVX512F__) && !defined(DUBINS_JAX_PORTABLE)
  using S = Simd<T>;
  if (j >= 0 && j + n <= m && n >= S::N) {  // the whole window inside the reference: contiguous
    const auto vx = S::set1(px), vy = S::set1(py), vr = S::set1(r2);
    // The first kHead indices without a branch on the data: one bit per index of a 64-bit mask
    // (a chunk at offset c sets bits c..c + N - 1; the overlapping last chunk sets bits already
    // known).  Which chunk holds the aim point changes from sample to sample (the lookahead
    // distance is not a whole number of reference steps), so a branch per chunk was
    // mispredicted often; the one branch left, whether the head holds it, is predicted.
    uint64_t hit = 0;
    int64_t base = 0;
    if (n >= kHead) {  // the usual case: a loop of a known count, unrolled
      for (int i = 0; i < kHead / S::N; ++i, base += S::N)
        hit |= S::ge(dist2v<T, Fma>(xs + j + base, ys + j + base, vx, vy), vr) << base;
    } else {
      for (; base < n; base += S::N) {
        const int64_t c = std::min<int64_t>(base, n - S::N);
        hit |= S::ge(dist2v<T, Fma>(xs + j + c, ys + j + c, vx, vy), vr) << c;
      }
    }
    if (hit) {
      first = __builtin_ctzll(hit);
    } else {
      for (; base < n; base += S::N) {  // beyond the head: the first chunk with a point that far
        const int64_t c = std::min<int64_t>(base, n - S::N);
        uint64_t far = S::ge(dist2v<T, Fma>(xs + j + c, ys + j + c, vx, vy), vr);
        if (far) {
          first = std::min<int64_t>(c + __builtin_ctzll(far), first);
          break;
        }
      }
    }
  } else {
    first = beyond_loop<T, Fma>(xs, ys, m, px, py, j, r2, n);
  }
#else
  first = beyond_loop<T, Fma>(xs, ys, m, px, py, j, r2, n);
#endif
  return static_cast<int32_t>(std::clamp<int64_t>(j + first, 0, m - 1));
}

// The batch: every operand has the output's leading (vmapped) dimensions, each of them either
// the output's or 1 (an operand that is not batched along it); the last axis of xs and ys is M.
struct Lead {
  int rank = 0;
  int64_t size = 1;
  int64_t dims[16];
  bool ok = true;
};

static Lead lead_of(ffi::Span<const int64_t> out) {
  Lead l;
  l.rank = static_cast<int>(out.size());
  if (l.rank > 16) l.ok = false;
  for (int d = 0; d < l.rank && d < 16; ++d) { l.dims[d] = out[d]; l.size *= out[d]; }
  return l;
}

struct Operand {  // the offset of output element o in an operand broadcast along some axes
  int kind = 0;   // 0: same shape, 1: one element for all, 2: broadcast along some axes
  int rank = 0;
  int64_t dims[16], strides[16];
  int64_t offset(int64_t o) const {
    if (kind == 0) return o;
    if (kind == 1) return 0;
    int64_t off = 0;
    for (int d = rank - 1; d >= 0; --d) {
      int64_t q = o % dims[d];
      o /= dims[d];
      off += q * strides[d];
    }
    return off;
  }
};

static bool operand_of(const Lead& l, ffi::Span<const int64_t> dims, Operand* op) {
  if (static_cast<int>(dims.size()) != l.rank) return false;
  op->rank = l.rank;
  int64_t size = 1, stride = 1;
  bool same = true;
  for (int d = l.rank - 1; d >= 0; --d) {
    if (dims[d] != l.dims[d] && dims[d] != 1) return false;
    same = same && dims[d] == l.dims[d];
    op->dims[d] = l.dims[d];
    op->strides[d] = dims[d] == 1 ? 0 : stride;
    stride *= dims[d];
    size *= dims[d];
  }
  op->kind = same ? 0 : (size == 1 ? 1 : 2);
  return true;
}

static ffi::Span<const int64_t> head(ffi::Span<const int64_t> dims) {
  return ffi::Span<const int64_t>(dims.begin(), dims.size() - 1);
}

// The reference's columns (..., M) and the position, checked and laid out against the output.
static ffi::Error reference_of(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                               const Lead& l, int64_t* m, Operand* ox, Operand* oy, Operand* opx, Operand* opy) {
  auto xd = xs.dimensions();
  if (xd.size() < 1 || ys.dimensions().size() != xd.size()) return ffi::Error::InvalidArgument("xs, ys: rank");
  *m = xd[xd.size() - 1];
  if (*m < 1 || ys.dimensions()[xd.size() - 1] != *m) return ffi::Error::InvalidArgument("xs, ys: M");
  if (!l.ok || !operand_of(l, head(xd), ox) || !operand_of(l, head(ys.dimensions()), oy) ||
      !operand_of(l, px.dimensions(), opx) || !operand_of(l, py.dimensions(), opy))
    return ffi::Error::InvalidArgument("operands do not broadcast to the output");
  return ffi::Error::Success();
}

// The reference and the position of a call, checked (`reference_of`), with each sample's rows.
template <typename T>
struct View {
  int64_t m;
  Operand ox, oy, opx, opy;
  const T *X, *Y, *PX, *PY;
  const T* x(int64_t o) const { return X + ox.offset(o) * m; }
  const T* y(int64_t o) const { return Y + oy.offset(o) * m; }
  T px(int64_t o) const { return PX[opx.offset(o)]; }
  T py(int64_t o) const { return PY[opy.offset(o)]; }
};

template <typename T>
static ffi::Error view_of(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py, const Lead& l,
                          View<T>* v) {
  if (ffi::Error e = reference_of(xs, ys, px, py, l, &v->m, &v->ox, &v->oy, &v->opx, &v->opy); e.failure()) return e;
  v->X = xs.typed_data<T>();
  v->Y = ys.typed_data<T>();
  v->PX = px.typed_data<T>();
  v->PY = py.typed_data<T>();
  return ffi::Error::Success();
}

template <typename T>
static ffi::Error nearest_typed(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                                ffi::AnyBuffer center, ffi::AnyBuffer skip, int64_t window, int64_t fma,
                                ffi::AnyBuffer index, ffi::AnyBuffer dist) {
  Lead l = lead_of(index.dimensions());
  View<T> r;
  Operand oc, os;
  if (ffi::Error e = view_of(xs, ys, px, py, l, &r); e.failure()) return e;
  if (!operand_of(l, center.dimensions(), &oc) || !operand_of(l, skip.dimensions(), &os))
    return ffi::Error::InvalidArgument("operands do not broadcast to the output");
  const int32_t* C = center.typed_data<int32_t>();
  const bool* K = static_cast<const bool*>(skip.untyped_data());
  int32_t* I = index.typed_data<int32_t>();
  T* D = dist.typed_data<T>();
  dispatch<T>(fma, std::min<int64_t>(2 * window + 1, r.m), [&](auto Fma, auto NC) {
    for (int64_t o = 0; o < l.size; ++o) {
      if (K[os.offset(o)]) {  // a sample whose search is not needed: (center, +inf), as nearest_jax
        I[o] = C[oc.offset(o)];
        D[o] = std::numeric_limits<T>::infinity();
        continue;
      }
      nearest_one<T, Fma, NC>(r.x(o), r.y(o), r.m, r.px(o), r.py(o), C[oc.offset(o)], window, I + o, D + o);
    }
  });
  return ffi::Error::Success();
}

static ffi::Error nearest(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                          ffi::AnyBuffer center, ffi::AnyBuffer skip, int64_t window, int64_t fma,
                          ffi::Result<ffi::AnyBuffer> index, ffi::Result<ffi::AnyBuffer> dist) {
  if (window < 0) return ffi::Error::InvalidArgument("window < 0");
  if (center.element_type() != ffi::DataType::S32 || index->element_type() != ffi::DataType::S32)
    return ffi::Error::InvalidArgument("center and index must be int32");
  if (skip.element_type() != ffi::DataType::PRED) return ffi::Error::InvalidArgument("skip must be bool");
  switch (xs.element_type()) {
    case ffi::DataType::F32: return nearest_typed<float>(xs, ys, px, py, center, skip, window, fma, *index, *dist);
    case ffi::DataType::F64: return nearest_typed<double>(xs, ys, px, py, center, skip, window, fma, *index, *dist);
    default: return ffi::Error::InvalidArgument("xs: float32 or float64 only");
  }
}

template <typename T>
static ffi::Error beyond_typed(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                               ffi::AnyBuffer j, ffi::AnyBuffer r2, int64_t n, int64_t fma, ffi::AnyBuffer index) {
  Lead l = lead_of(index.dimensions());
  View<T> v;
  Operand oj, orr;
  if (ffi::Error e = view_of(xs, ys, px, py, l, &v); e.failure()) return e;
  if (!operand_of(l, j.dimensions(), &oj) || !operand_of(l, r2.dimensions(), &orr))
    return ffi::Error::InvalidArgument("operands do not broadcast to the output");
  const int32_t* J = j.typed_data<int32_t>();
  const T* R = r2.typed_data<T>();
  int32_t* I = index.typed_data<int32_t>();
  for (int64_t o = 0; o < l.size; ++o) {
    const T* x = v.x(o);
    const T* y = v.y(o);
    T a = v.px(o), b = v.py(o), r = R[orr.offset(o)];
    int64_t jj = J[oj.offset(o)];
    I[o] = fma ? beyond_one<T, true>(x, y, v.m, a, b, jj, r, n) : beyond_one<T, false>(x, y, v.m, a, b, jj, r, n);
  }
  return ffi::Error::Success();
}

static ffi::Error beyond(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                         ffi::AnyBuffer j, ffi::AnyBuffer r2, int64_t n, int64_t fma,
                         ffi::Result<ffi::AnyBuffer> index) {
  if (n < 1) return ffi::Error::InvalidArgument("n < 1");
  if (j.element_type() != ffi::DataType::S32 || index->element_type() != ffi::DataType::S32)
    return ffi::Error::InvalidArgument("j and index must be int32");
  switch (xs.element_type()) {
    case ffi::DataType::F32: return beyond_typed<float>(xs, ys, px, py, j, r2, n, fma, *index);
    case ffi::DataType::F64: return beyond_typed<double>(xs, ys, px, py, j, r2, n, fma, *index);
    default: return ffi::Error::InvalidArgument("xs: float32 or float64 only");
  }
}

// Both searches of pure pursuit in one pass over the batch: the nearest index j in the window
// around `center` (as `nearest`), then the first index from j on at least sqrt(r2) away (as
// `beyond`), the same bits as the two calls.
template <typename T>
static ffi::Error pursuit_typed(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                                ffi::AnyBuffer center, ffi::AnyBuffer r2, int64_t window, int64_t n, int64_t fma,
                                ffi::AnyBuffer index, ffi::AnyBuffer aim) {
  Lead l = lead_of(index.dimensions());
  View<T> v;
  Operand oc, orr;
  if (ffi::Error e = view_of(xs, ys, px, py, l, &v); e.failure()) return e;
  if (!operand_of(l, center.dimensions(), &oc) || !operand_of(l, r2.dimensions(), &orr))
    return ffi::Error::InvalidArgument("operands do not broadcast to the output");
  const int32_t* C = center.typed_data<int32_t>();
  const T* R = r2.typed_data<T>();
  int32_t* J = index.typed_data<int32_t>();
  int32_t* A = aim.typed_data<int32_t>();
  dispatch<T>(fma, std::min<int64_t>(2 * window + 1, v.m), [&](auto Fma, auto NC) {
    // In blocks: the nearest indices of a block, then its aim indices, so that no sample's aim
    // search waits for its own nearest search to finish (the block's data stays in cache).
    constexpr int64_t kBlock = 256;
    for (int64_t o0 = 0; o0 < l.size; o0 += kBlock) {
      const int64_t o1 = std::min<int64_t>(o0 + kBlock, l.size);
      for (int64_t o = o0; o < o1; ++o) {
        T d;
        nearest_one<T, Fma, NC>(v.x(o), v.y(o), v.m, v.px(o), v.py(o), C[oc.offset(o)], window, J + o, &d);
      }
      for (int64_t o = o0; o < o1; ++o)
        A[o] = beyond_one<T, Fma>(v.x(o), v.y(o), v.m, v.px(o), v.py(o), J[o], R[orr.offset(o)], n);
    }
  });
  return ffi::Error::Success();
}

static ffi::Error pursuit(ffi::AnyBuffer xs, ffi::AnyBuffer ys, ffi::AnyBuffer px, ffi::AnyBuffer py,
                          ffi::AnyBuffer center, ffi::AnyBuffer r2, int64_t window, int64_t n, int64_t fma,
                          ffi::Result<ffi::AnyBuffer> index, ffi::Result<ffi::AnyBuffer> aim) {
  if (window < 0) return ffi::Error::InvalidArgument("window < 0");
  if (n < 1) return ffi::Error::InvalidArgument("n < 1");
  if (center.element_type() != ffi::DataType::S32 || index->element_type() != ffi::DataType::S32 ||
      aim->element_type() != ffi::DataType::S32)
    return ffi::Error::InvalidArgument("center, index and aim must be int32");
  switch (xs.element_type()) {
    case ffi::DataType::F32: return pursuit_typed<float>(xs, ys, px, py, center, r2, window, n, fma, *index, *aim);
    case ffi::DataType::F64: return pursuit_typed<double>(xs, ys, px, py, center, r2, window, n, fma, *index, *aim);
    default: return ffi::Error::InvalidArgument("xs: float32 or float64 only");
  }
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(DubinsJaxNearest, nearest,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Attr<int64_t>("window")
                                  .Attr<int64_t>("fma")
                                  .Ret<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(DubinsJaxFirstBeyond, beyond,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Attr<int64_t>("n")
                                  .Attr<int64_t>("fma")
                                  .Ret<ffi::AnyBuffer>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(DubinsJaxPursuit, pursuit,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Attr<int64_t>("window")
                                  .Attr<int64_t>("n")
                                  .Attr<int64_t>("fma")
                                  .Ret<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>());
"""


# ---------------------------------------------------------------------------------------------
# The pure-JAX searches (the definition; every backend)


def nearest_jax(xs, ys, px, py, center, window: int, skip=None):
    """`nearest` in jax.numpy: the smallest d2, then the first index that attains it.

    Two plain reductions rather than `argmin`, whose variadic reduction XLA's CPU backend runs
    2.5x slower, and the window looked up as 1-D columns rather than a `dynamic_slice` of rows
    (vmapped, a gather of slices, 4x slower).
    """
    m = xs.shape[0]
    n = min(2 * window + 1, m)
    start = jnp.clip(center - window, 0, m - n).astype(jnp.int32)
    offsets = jnp.arange(n, dtype=jnp.int32)
    idx = start + offsets
    dx, dy = xs[idx] - px, ys[idx] - py
    d2 = dx * dx + dy * dy
    best = jnp.min(d2)
    k = jnp.min(jnp.where(d2 == best, offsets, n))
    index, dist = start + jnp.minimum(k, n - 1), jnp.sqrt(best)
    if skip is None:
        return index, dist
    return jnp.where(skip, center, index), jnp.where(skip, jnp.asarray(jnp.inf, dist.dtype), dist)


def first_beyond_jax(xs, ys, px, py, j, r2, n: int):
    """`first_beyond` in jax.numpy."""
    m = xs.shape[0]
    offsets = jnp.arange(n, dtype=jnp.int32)
    idx = jnp.clip(j + offsets, 0, m - 1)
    dx, dy = xs[idx] - px, ys[idx] - py
    far = dx * dx + dy * dy >= r2
    k = jnp.min(jnp.where(far, offsets, n - 1))
    return idx[k]


def pursuit_jax(xs, ys, px, py, center, window: int, r2, n: int):
    """`nearest_then_beyond` in jax.numpy."""
    j, _ = nearest_jax(xs, ys, px, py, center, window)
    return j, first_beyond_jax(xs, ys, px, py, j, r2, n)


# ---------------------------------------------------------------------------------------------
# The kernel: built, loaded and checked once per process


def compiler() -> str | None:
    """The C++ compiler the kernel is built with ($CXX, else g++, else c++), or None."""
    for name in (os.environ.get("CXX"), "g++", "c++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _kernel_dir() -> Path | None:
    """Where built kernels are kept between processes: the package's cache folder's `kernels`
    (`compile_cache.chosen_dir`: the command line's `--cache-dir`, else the environment's or
    the platform's; None, a temporary folder, when the cache is off)."""
    folder = chosen_dir()
    return None if folder is None else folder / "kernels"


def _cpu_id() -> str:
    """What -march=native depends on: the CPU's model and feature flags (Linux), else the machine."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        import platform

        return platform.processor() + platform.machine()


def _build(cxx: str) -> Path:
    """The kernel's shared library, built now or found in the cache folder (a file named by
    the hash of everything that decides its code, written under a temporary name and renamed,
    so that a killed build never leaves a library that looks complete)."""
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=60).stdout
    key = hashlib.sha256(
        "\0".join([_SOURCE, " ".join(FLAGS), version, jax.ffi.include_dir(), jax.__version__, _cpu_id()]).encode()
    ).hexdigest()[:20]
    folder = _kernel_dir()
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if not os.access(folder, os.W_OK):
                folder = None
        except OSError:
            folder = None
    if folder is None:  # this process's only: removed when it exits (a loaded library may be unlinked)
        folder = Path(tempfile.mkdtemp(prefix="dubins_jax_kernels_"))
        atexit.register(shutil.rmtree, folder, True)
    lib = folder / f"window_search_{key}.so"
    if lib.exists():
        return lib
    with _build_lock(lib.with_name(f".{lib.name}.lock")):  # processes starting together build it once
        if not lib.exists():
            _compile(cxx, lib)
    return lib


@contextlib.contextmanager
def _build_lock(path: Path):
    """An exclusive lock on `path` where the platform has `fcntl` (else none: each builds)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    try:
        f = open(path, "a")
    except OSError:
        yield
        return
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def _compile(cxx: str, lib: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="dubins_jax_build_") as tmp:
        src = Path(tmp) / "window_search.cc"
        src.write_text(_SOURCE)
        out = Path(tmp) / "window_search.so"
        cmd = [cxx, *FLAGS, "-I", jax.ffi.include_dir(), str(src), "-o", str(out)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr.strip()[-2000:]}")
        part = lib.with_name(f".{lib.name}.partial-{os.getpid()}")
        shutil.copyfile(out, part)
        os.replace(part, lib)


_LOCK = threading.Lock()
_STATE: dict = {}  # "lib", "error", and per dtype the check's outcome


def _load():
    """The loaded library with both targets registered for the CPU, or None (why in _STATE)."""
    with _LOCK:
        if "lib" in _STATE or "error" in _STATE:
            return _STATE.get("lib")
        if os.environ.get(ENV_SWITCH, "").strip().lower() in _OFF:
            _STATE["error"] = f"{ENV_SWITCH}={os.environ[ENV_SWITCH]}"
            return None
        cxx = compiler()
        if cxx is None:
            _STATE["error"] = "no C++ compiler (g++ or c++ on PATH, or $CXX)"
            return None
        try:
            path = _build(cxx)
            lib = ctypes.CDLL(str(path))
            jax.ffi.register_ffi_target(_NEAREST, jax.ffi.pycapsule(lib.DubinsJaxNearest), platform="cpu")
            jax.ffi.register_ffi_target(_BEYOND, jax.ffi.pycapsule(lib.DubinsJaxFirstBeyond), platform="cpu")
            jax.ffi.register_ffi_target(_PURSUIT, jax.ffi.pycapsule(lib.DubinsJaxPursuit), platform="cpu")
        except Exception as err:  # a speed-up only: any failure leaves the pure-JAX search
            _STATE["error"] = f"build failed: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
            return None
        _STATE["lib"], _STATE["path"] = lib, str(path)
        return lib


def _nearest_ffi(xs, ys, px, py, center, skip, window: int, fma: int):
    call = jax.ffi.ffi_call(
        _NEAREST,
        (jax.ShapeDtypeStruct(jnp.shape(center), jnp.int32), jax.ShapeDtypeStruct(jnp.shape(px), xs.dtype)),
        vmap_method="expand_dims",
    )
    return call(xs, ys, px, py, center, skip, window=np.int64(window), fma=np.int64(fma))


def _beyond_ffi(xs, ys, px, py, j, r2, n: int, fma: int):
    call = jax.ffi.ffi_call(_BEYOND, jax.ShapeDtypeStruct(jnp.shape(j), jnp.int32), vmap_method="expand_dims")
    return call(xs, ys, px, py, j, r2, n=np.int64(n), fma=np.int64(fma))


def _pursuit_ffi(xs, ys, px, py, center, r2, window: int, n: int, fma: int):
    out = jax.ShapeDtypeStruct(jnp.shape(center), jnp.int32)
    call = jax.ffi.ffi_call(_PURSUIT, (out, out), vmap_method="expand_dims")
    return call(xs, ys, px, py, center, r2, window=np.int64(window), n=np.int64(n), fma=np.int64(fma))


def _check_data(dtype):
    """A reference and positions on which the two forms of d2 differ often (a hard check)."""
    rng = np.random.default_rng(0)
    m, b = 300, 4096
    xs, ys = (rng.normal(size=(2, m)) * 7).astype(dtype)
    px, py = (rng.normal(size=(2, b)) * 7).astype(dtype)
    center = rng.integers(-30, m + 30, size=b).astype(np.int32)
    r2 = (rng.uniform(0, 60, size=b) ** 2).astype(dtype)
    # exact ties, the ends of the reference, infinite positions (not NaN: see the module docstring)
    px[:4], py[:4], center[:4] = xs[[5, 6, 7, 8]], ys[[5, 6, 7, 8]], np.int32([-100, 0, m - 1, 10**6])
    xs[50], ys[50] = xs[49], ys[49]
    px[4], py[4], center[4] = (xs[49] + xs[50]) / 2, ys[49], 49
    px[5], px[6], py[6], py[7] = np.inf, -np.inf, np.inf, -np.inf
    return xs, ys, px, py, center, r2


def _matching_form(dtype) -> int | None:
    """Which form of d2 (1: fma, 0: plain) makes the kernel give XLA's bits for both searches
    (and the two in one call), on `_check_data`; None when neither does (then the kernel is not used)."""
    xs, ys, px, py, center, r2 = (jnp.asarray(v) for v in _check_data(dtype))
    window, n = 20, 80
    skip = jnp.arange(px.shape[0]) % 7 == 3
    near = jax.jit(jax.vmap(lambda a, b, c, s: nearest_jax(xs, ys, a, b, c, window, s)))
    far = jax.jit(jax.vmap(lambda a, b, c, r: first_beyond_jax(xs, ys, a, b, c, r, n)))
    both = jax.jit(jax.vmap(lambda a, b, c, r: pursuit_jax(xs, ys, a, b, c, window, r, n)))
    want = [np.asarray(v) for v in (*near(px, py, center, skip), far(px, py, center, r2), *both(px, py, center, r2))]
    for fma in (1, 0):
        k_near = jax.jit(jax.vmap(lambda a, b, c, s, f=fma: _nearest_ffi(xs, ys, a, b, c, s, window, f)))
        k_far = jax.jit(jax.vmap(lambda a, b, c, r, f=fma: _beyond_ffi(xs, ys, a, b, c, r, n, f)))
        k_both = jax.jit(jax.vmap(lambda a, b, c, r, f=fma: _pursuit_ffi(xs, ys, a, b, c, r, window, n, f)))
        got = [
            np.asarray(v)
            for v in (*k_near(px, py, center, skip), k_far(px, py, center, r2), *k_both(px, py, center, r2))
        ]
        if all(np.array_equal(g, w, equal_nan=True) for g, w in zip(got, want)):
            return fma
    return None


def _form(dtype) -> int | None:
    """The kernel's d2 form for `dtype` in this process (checked once), or None: no kernel."""
    dtype = np.dtype(dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)) or _load() is None:
        return None
    name = f"form_{dtype.name}"
    with _LOCK:
        if name in _STATE:
            return _STATE[name]
    # The check's outcome depends on the library (its path is its key: source, compiler, flags,
    # jax, CPU) and on how XLA compiles (XLA_FLAGS): kept beside the library, so that a second
    # process (each command-line run) does not compile the check's programs again.
    flags = hashlib.sha256(os.environ.get("XLA_FLAGS", "").encode()).hexdigest()[:12]
    kept = Path(_STATE["path"]).with_suffix(f".{flags}.{dtype.name}.check")
    try:
        text = kept.read_text().strip()
        form = {"1": 1, "0": 0, "-": None}[text]
        found = True
    except (OSError, KeyError):
        found = False
    if not found:
        with jax.ensure_compile_time_eval(), jax.enable_x64(dtype == np.float64):
            try:
                form = _matching_form(dtype)
            except Exception as err:  # the kernel failed to run: the pure-JAX search
                form = None
                _STATE[f"why_{dtype.name}"] = f"the kernel failed: {str(err).splitlines()[0]}"
        if f"why_{dtype.name}" not in _STATE:
            with contextlib.suppress(OSError):  # a speed-up only
                part = kept.with_name(f".{kept.name}.partial-{os.getpid()}")
                part.write_text("-" if form is None else str(form))
                os.replace(part, kept)
    with _LOCK:
        _STATE.setdefault(name, form)
        if form is None:
            _STATE.setdefault(f"why_{dtype.name}", "its bits differ from the pure-JAX search's")
        return _STATE[name]


_PURE_JAX = [0]  # > 0 inside `pure_jax()`


@contextlib.contextmanager
def pure_jax():
    """Within it, the searches traced use the pure-JAX search even where the kernel would run
    (to compare the two; a program already compiled keeps the search it was traced with, so
    give it a fresh trace: `jax.jit` caches by function and argument shapes)."""
    _PURE_JAX[0] += 1
    try:
        yield
    finally:
        _PURE_JAX[0] -= 1


def kernel_status(dtype=np.float32) -> str:
    """One line: which search the trackers run on a CPU in `dtype`, and why (builds and checks
    the kernel if that was not done yet)."""
    dtype = np.dtype(dtype)
    form = _form(dtype)
    if form is not None:
        return f"compiled kernel ({'fma' if form else 'no fma'}, {_STATE['path']})"
    why = _STATE.get("error") or _STATE.get(f"why_{dtype.name}") or f"{dtype.name} is not supported"
    return f"pure JAX ({why})"


# ---------------------------------------------------------------------------------------------
# The searches: the kernel on a CPU where it was checked, else the pure-JAX search


def _float_tangent(t, like):
    return jnp.zeros_like(like) if isinstance(t, jax.custom_derivatives.SymbolicZero) else t


@functools.partial(jax.custom_jvp, nondiff_argnums=(6, 7))
def _nearest_kernel(xs, ys, px, py, center, skip, window, fma):
    return _nearest_ffi(xs, ys, px, py, center, skip, window, fma)


@_nearest_kernel.defjvp
def _nearest_kernel_jvp(window, fma, primals, tangents):
    xs, ys, px, py, center, skip = primals
    index, dist = _nearest_kernel(xs, ys, px, py, center, skip, window, fma)
    txs, tys, tpx, tpy = (_float_tangent(t, p) for t, p in zip(tangents[:4], primals[:4]))
    dx, dy = xs[index] - px, ys[index] - py
    tdist = jnp.where(skip, 0, (dx * (txs[index] - tpx) + dy * (tys[index] - tpy)) / dist)
    return (index, dist), (jnp.zeros(jnp.shape(index), jax.dtypes.float0), tdist)


def _same_dtype(*arrays) -> bool:
    """Whether the kernel computes what the pure-JAX search would: every float operand of one
    dtype and no Python scalar (the pure-JAX search would promote, or take a weak type)."""
    return all(isinstance(a, jax.Array | np.ndarray) and a.dtype == arrays[0].dtype for a in arrays)


def _platform_dependent(args, kernel, default):
    return jax.lax.platform_dependent(*args, cpu=kernel, default=default)


def nearest(xs, ys, px, py, center, window: int, *, skip=None):
    """Nearest reference point to (px, py) among indices [center − W, center + W].

    The window is shifted to stay inside [0, M − 1] (n = min(2W + 1, M) points); ties go to
    the lower index.  The kernel on a CPU (see the module docstring), else `nearest_jax`; the
    same bits either way.

    Args:
        xs, ys: (M,) reference positions; px, py: the position (scalars of their dtype).
        center: int32 scalar; window: W (static int ≥ 0).
        skip: bool scalar, or None (False): True where the result is not needed, which then
            is (center, +inf) without a search (a tracker that is already close).

    Returns:
        (index int32, distance) scalars.

    Example:
        >>> xs = jnp.arange(10.0); ys = jnp.zeros(10)
        >>> i, d = nearest(xs, ys, jnp.float32(6.2), jnp.float32(0.0), jnp.int32(4), 2)
        >>> int(i), round(float(d), 3)
        (6, 0.2)
    """
    center = jnp.asarray(center, jnp.int32)
    fma = _form(xs.dtype) if _same_dtype(xs, ys, px, py) and not _PURE_JAX[0] else None
    if fma is None:
        return nearest_jax(xs, ys, px, py, center, window, skip)
    args = (xs, ys, px, py, center, jnp.zeros((), bool) if skip is None else jnp.asarray(skip, bool))
    kernel = lambda x, y, a, b, c, s: _nearest_kernel(x, y, a, b, c, s, window, fma)
    default = lambda x, y, a, b, c, s: nearest_jax(x, y, a, b, c, window, None if skip is None else s)
    return _platform_dependent(args, kernel, default)


def first_beyond(xs, ys, px, py, j, r2, n: int):
    """The first of the indices j, ..., j + n − 1 (clamped to [0, M − 1]) whose point is at
    least √r2 from (px, py); the last of them if none is.

    Args:
        xs, ys: (M,) reference positions; px, py: the position; j: int32 scalar; r2: the squared
            distance (a scalar of the positions' dtype); n: how many indices (static int ≥ 1).

    Returns:
        index, int32 scalar (it has no derivative).
    """
    j = jnp.asarray(j, jnp.int32)
    args = (xs, ys, px, py, j, r2)
    fma = _form(xs.dtype) if _same_dtype(xs, ys, px, py, r2) and not _PURE_JAX[0] else None
    if fma is None:
        return first_beyond_jax(xs, ys, px, py, j, r2, n)
    stop = jax.lax.stop_gradient  # an integer result: no derivative to carry
    kernel = lambda x, y, a, b, c, r: _beyond_ffi(stop(x), stop(y), stop(a), stop(b), c, stop(r), n, fma)
    default = lambda x, y, a, b, c, r: first_beyond_jax(x, y, a, b, c, r, n)
    return _platform_dependent(args, kernel, default)


def nearest_then_beyond(xs, ys, px, py, center, window: int, r2, n: int):
    """Pure pursuit's two searches: j, the nearest index among [center − W, center + W]
    (`nearest`), then the aim index `first_beyond(xs, ys, px, py, j, r2, n)`; the same bits
    as the two calls, in one pass of the kernel over the batch where it runs.

    Args:
        xs, ys: (M,) reference positions; px, py: the position; center: int32 scalar;
            window: W (static int ≥ 0); r2: the squared distance (a scalar of the positions'
            dtype); n: how many indices the aim search reads (static int ≥ 1).

    Returns:
        (j, aim index), int32 scalars (they have no derivative).
    """
    center = jnp.asarray(center, jnp.int32)
    fma = _form(xs.dtype) if _same_dtype(xs, ys, px, py, r2) and not _PURE_JAX[0] else None
    if fma is None:  # each search as it would run alone (one of them may still take the kernel)
        j, _ = nearest(xs, ys, px, py, center, window)
        return j, first_beyond(xs, ys, px, py, j, r2, n)
    stop = jax.lax.stop_gradient  # integer results: no derivative to carry
    kernel = lambda x, y, a, b, c, r: _pursuit_ffi(stop(x), stop(y), stop(a), stop(b), c, stop(r), window, n, fma)
    default = lambda x, y, a, b, c, r: pursuit_jax(x, y, a, b, c, window, r, n)
    return _platform_dependent((xs, ys, px, py, center, r2), kernel, default)
