"""`roofline_clf`: the loiter-CLF closed loop as a compiled C kernel, the machine's limit for it.

The same arithmetic as `rollout_batch("clf", ...)` in metrics-only mode, written the way a
kernel for this machine would be: the Cody–Waite reduction and Cephes polynomials of
`dynamics.sincos` (for θ and for half the turn), k̄(x̄) with the blend's exponential as the
Cephes `expf` polynomial, the clip, the exact arc step, and the band metrics (first index in
the band, last index outside it, control cost up to reaching it, final distance).  The samples
are laid out as a structure of arrays in tiles of `TILE` that stay in L1; the loop over a
tile's samples is vectorised (`#pragma omp simd`, AVX-512 where the CPU has it) and the tiles
run on every core (`#pragma omp parallel for`).

It is compiled when the benchmark runs (`gcc -O3 -march=native -fopenmp -fno-math-errno -fno-trapping-math`: the
last two flags only let `sqrtf` and `rintf` be vector instructions and both sides of a select be
evaluated; neither reorders arithmetic) into a temporary directory and
loaded with ctypes; without a C compiler the entry is marked skipped.  float32 and float64 are
two builds of one source (`real` is the working type).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile

import numpy as np

from .baselines import LoopConstants

TILE = 512  # samples per tile: x, y, θ, cost, two counters = 12 KiB in float32, inside L1

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

#ifdef DOUBLE
typedef double real;
typedef int64_t bits;
#define SQRT sqrt
#define RINT rint
#define FLOOR floor
#define ABS fabs
/* Cephes sin/cos (double) */
#define P1 1.57079625129699707031
#define P2 7.54978941586159635335e-8
#define P3 5.39030252995776476554e-15
static inline real sin_poly(real z) {
    return ((((1.58962301576546568060e-10 * z - 2.50507477628578072866e-8) * z + 2.75573136213857245213e-6) * z
             - 1.98412698295895385996e-4) * z + 8.33333333332211858878e-3) * z - 1.66666666666666307295e-1;
}
static inline real cos_poly(real z) {
    return ((((-1.13585365213876817300e-11 * z + 2.08757008419747316778e-9) * z - 2.75573141792967388112e-7) * z
             + 2.48015872888517045348e-5) * z - 1.38888888888730564116e-3) * z + 4.16666666666665929218e-2;
}
#define EXP_HI 709.0
#define EXP_BIAS 1023
#define EXP_SHIFT 52
#else
typedef float real;
typedef int32_t bits;
#define SQRT sqrtf
#define RINT rintf
#define FLOOR floorf
#define ABS fabsf
#define P1 1.5703125f
#define P2 4.837512969970703125e-4f
#define P3 7.54978995489188216e-8f
static inline real sin_poly(real z) { return (-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f; }
static inline real cos_poly(real z) {
    return (2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f;
}
#define EXP_HI 88.0f
#define EXP_BIAS 127
#define EXP_SHIFT 23
#endif

#define TILE_N 512

/* dynamics.sincos: reduce by the nearest multiple q of pi/2 in three parts, the minimax
   polynomials on [-pi/4, pi/4], sign and swap from q mod 4. */
static inline void sincos_poly(real a, real *s_out, real *c_out) {
    real q = RINT(a * (real)0.63661977236758134308);
    real r = ((a - q * P1) - q * P2) - q * P3;
    real z = r * r;
    real s = r + r * z * sin_poly(z);
    real c = (real)1 - (real)0.5 * z + z * z * cos_poly(z);
    int quadrant = ((int)q) & 3;
    real sw_s = (quadrant & 1) ? c : s;
    real sw_c = (quadrant & 1) ? s : c;
    *s_out = (quadrant >= 2) ? -sw_s : sw_s;
    *c_out = ((quadrant == 1) | (quadrant == 2)) ? -sw_c : sw_c;
}

/* Cephes expf: exp(x) = 2^n exp(r), |r| <= ln2/2, a degree-5 polynomial; clamped so that
   2^n stays a normal number (the blend only needs 1/(1 + exp(s)) to saturate). */
static inline real exp_poly(real x) {
    x = x > EXP_HI ? EXP_HI : (x < -EXP_HI ? -EXP_HI : x);
    real n = FLOOR(x * (real)1.44269504088896341 + (real)0.5);
    real r = x - n * (real)0.693359375 - n * (real)(-2.12194440e-4);
    real z = r * r;
    real p = ((((((real)1.9875691500E-4 * r + (real)1.3981999507E-3) * r + (real)8.3334519073E-3) * r
               + (real)4.1665795894E-2) * r + (real)1.6666665459E-1) * r + (real)5.0000001201E-1) * z + r + (real)1;
    bits e = ((bits)n + EXP_BIAS) << EXP_SHIFT;
    real scale;
    memcpy(&scale, &e, sizeof scale);
    return p * scale;
}

/* k: speed, u_max, u_top, a, eps, cx, cy, radius, delta, dt (LoopConstants) */
void roofline_clf(int64_t n_samples, int64_t n_steps, const real *x0, const real *y0, const real *t0,
                  const real *k, int32_t *reach, int32_t *last_out, real *cost, real *final_error) {
    const real v = k[0], u_max = k[1], u_top = k[2], a = k[3], eps = k[4], cx = k[5], cy = k[6];
    const real radius = k[7], delta = k[8], dt = k[9];
    const real clo = (real)1e-3 * (eps < (real)1 ? eps : (real)1);
    const int64_t n_tiles = (n_samples + TILE_N - 1) / TILE_N;
#pragma omp parallel for schedule(dynamic, 2)
    for (int64_t t = 0; t < n_tiles; t++) {
        real x[TILE_N], y[TILE_N], th[TILE_N], c[TILE_N];
        int32_t re[TILE_N], lo[TILE_N];
        const int64_t base = t * TILE_N;
        const int64_t n = n_samples - base < TILE_N ? n_samples - base : TILE_N;
        for (int64_t j = 0; j < TILE_N; j++) { /* a short last tile repeats its first sample */
            int64_t src = base + (j < n ? j : 0);
            x[j] = x0[src]; y[j] = y0[src]; th[j] = t0[src];
            real dx = x[j] - cx, dy = y[j] - cy;
            int inb = ABS(SQRT(dx * dx + dy * dy) - radius) <= delta;
            re[j] = inb ? 0 : -1;
            lo[j] = inb ? -1 : 0;
            c[j] = 0;
        }
        for (int32_t i = 0; i < (int32_t)n_steps; i++) {
#pragma omp simd
            for (int64_t j = 0; j < TILE_N; j++) {
                real st, ct, sh, ch;
                sincos_poly(th[j], &st, &ct);
                real xbar = ct * (x[j] - cx) + st * (y[j] - cy);
                real xs = xbar < clo - eps ? clo - eps : (xbar > -clo ? -clo : xbar);
                real s = (real)1 / (xs + eps) + (real)1 / xs;
                real blend = (u_top - a) / ((real)1 + exp_poly(s)) + a;
                real u = xbar >= 0 ? u_top : (xbar > -eps ? blend : a);
                u = u > u_max ? u_max : (u < -u_max ? -u_max : u);
                real half = (real)0.5 * u * dt;
                sincos_poly(half, &sh, &ch);
                int small = ABS(half) < (real)1e-4;
                real sinc = small ? (real)1 - half * half * (real)(1.0 / 6.0) : sh / (small ? (real)1 : half);
                real chord = v * dt * sinc;
                real xn = x[j] + chord * (ct * ch - st * sh);
                real yn = y[j] + chord * (st * ch + ct * sh);
                th[j] = th[j] + (real)2 * half;
                x[j] = xn;
                y[j] = yn;
                real dx = xn - cx, dy = yn - cy;
                int inb = ABS(SQRT(dx * dx + dy * dy) - radius) <= delta;
                int not_yet = re[j] < 0;
                c[j] += not_yet ? u * u * dt : (real)0;
                re[j] = (not_yet & inb) ? i + 1 : re[j];
                lo[j] = inb ? lo[j] : i + 1;
            }
        }
        for (int64_t j = 0; j < n; j++) {
            real dx = x[j] - cx, dy = y[j] - cy;
            reach[base + j] = re[j];
            last_out[base + j] = lo[j];
            cost[base + j] = c[j];
            final_error[base + j] = ABS(SQRT(dx * dx + dy * dy) - radius);
        }
    }
}
"""

FLAGS = ("-O3", "-march=native", "-fopenmp", "-fno-math-errno", "-fno-trapping-math", "-shared", "-fPIC")


def compiler() -> str | None:
    """The C compiler the kernel is built with ($CC, else gcc, else cc), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


class Kernel:
    """The compiled kernel for one dtype (float32 or float64); the library is built in a
    temporary directory, removed once it is loaded (POSIX) or when the kernel is closed."""

    def __init__(self, dtype) -> None:
        self.dtype = np.dtype(dtype)
        cc = compiler()
        if cc is None:
            raise RuntimeError("no C compiler (gcc or cc on PATH, or $CC)")
        self._dir = tempfile.mkdtemp(prefix="dubins_jax_roofline_")
        src = os.path.join(self._dir, "roofline.c")
        lib = os.path.join(self._dir, "roofline.so")
        with open(src, "w") as f:
            f.write(_SOURCE.replace("#define TILE_N 512", f"#define TILE_N {TILE}"))
        defs = ["-DDOUBLE"] if self.dtype == np.float64 else []
        done = subprocess.run([cc, *FLAGS, *defs, src, "-o", lib, "-lm"], capture_output=True, text=True)
        if done.returncode:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise RuntimeError(f"{cc} failed: {done.stderr.strip().splitlines()[-1] if done.stderr else ''}")
        self._lib = ctypes.CDLL(lib)
        if os.name == "posix":  # the loaded library outlives its file: nothing is left if the run is killed
            shutil.rmtree(self._dir, ignore_errors=True)
        self._fn = self._lib.roofline_clf
        self._fn.restype = None
        self.flags = " ".join([cc, *FLAGS[:5], *defs])

    def __call__(self, x0s: np.ndarray, n_steps: int, c: LoopConstants):
        """(reach_index, last_out, cost, final_error), each (S,), as `baselines.numpy_clf`."""
        x0s = np.asarray(x0s, self.dtype)
        s = x0s.shape[0]
        cols = [np.ascontiguousarray(x0s[:, j]) for j in range(3)]
        k = np.asarray(tuple(c), self.dtype)
        reach = np.empty(s, np.int32)
        last_out = np.empty(s, np.int32)
        cost = np.empty(s, self.dtype)
        final_error = np.empty(s, self.dtype)
        ptr = lambda a: a.ctypes.data_as(ctypes.c_void_p)
        self._fn(
            ctypes.c_int64(s),
            ctypes.c_int64(n_steps),
            *(ptr(a) for a in cols),
            ptr(k),
            ptr(reach),
            ptr(last_out),
            ptr(cost),
            ptr(final_error),
        )
        return reach, last_out, cost, final_error

    def close(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)
