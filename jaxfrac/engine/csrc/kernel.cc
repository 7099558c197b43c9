// jaxfrac CPU kernel: the spring lattice of MODEL.md, time-stepped in SIMD registers.
//
// Two data layouts, one set of sweep routines (template parameter FOLD):
// * lanes: arrays (P, C, n, B), B a multiple of L (L = 8 or 4 lanes per group, see below); L
//   consecutive samples form a group and every vector operation handles the same spring of L
//   samples (no masks, no gathers).
//   Used by the trial-step and evaluation handlers below (the JAX loop and derivatives).
// * fold: one sample per group, arrays (samples, P, C, ceil(n/L), L): lane l holds rows
//   l*R .. l*R+R-1 of every column; springs that cross a block boundary take their far end
//   from the next lane by a lane rotation. Used by the engine, which runs whole simulations.
//
// Physics (eta = 1, l0 = 1): spring vector d = reference vector + (u_second - u_first),
// g = k (1 - 1/|d|), force g d on the first endpoint and -g d on the second; wall columns move
// at -/+ vs in x and, in y, with the mean force (free), not at all (clamped), or per particle
// (compressible). Criterion quantity s: tension k(|d|-1) or signed energy c k(|d|-1)||d|-1|
// (c, the energy rule's reading, passed in from jaxfrac/physics/criteria.py). Wall stress: sum of
// g |d_x| over the diagonals at a wall, divided by H0 = n - 1.
//
// Handlers, each for float32 and float64:
//   jaxfrac_step_*: trial step (RK4 or Euler) from (u0, v0 = velocity at u0) with step h per
//     lane -> u1, v1, sigma, energy at u1, and the first threshold crossing (count, fraction
//     of the step by linear interpolation of s, spring index; ties to the lowest index).
//   jaxfrac_eval_*: velocity, s of every spring, sigma and energy at u.
//   jaxfrac_run_*: the engine: up to max_steps iterations of jaxfrac/engine/loop.py's
//     step_lanes for every sample (trial step, refined redo, cuts with the dual forest,
//     observables, stop rules), in place on the state arrays.
//
// Every code and layout shared with the JAX loop (status codes and the stop rule's order, the
// packed rows of the lane state, wall/criterion/solver codes) comes from contract.h, generated
// from jaxfrac/engine/contract.py at build time: none is restated here.
//
// Compiled at first use by jaxfrac/engine/kernel.py with -O3 -march=native -ffp-contract=off (so that
// the same expression always rounds the same way; fused multiply-adds are written explicitly).

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <thread>
#include <type_traits>
#include <vector>

#ifndef JAXFRAC_NO_FFI
#include "xla/ffi/api/ffi.h"
namespace ffi = xla::ffi;
#endif

#if defined(__AVX__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

// Lanes per group: 8 where 8 doubles fill one register (AVX-512), 4 otherwise (AVX2: a 64-byte
// vector there is two registers, and passing or spilling it goes through memory). Chosen by
// jaxfrac/engine/kernel.py (lanes()), which passes it as -DJAXFRAC_LANES; the Python layouts follow it.
#ifndef JAXFRAC_LANES
#if defined(__AVX512F__)
#define JAXFRAC_LANES 8
#else
#define JAXFRAC_LANES 4
#endif
#endif

namespace {

constexpr int L = JAXFRAC_LANES;
static_assert(L == 4 || L == 8, "JAXFRAC_LANES must be 4 or 8");

template <class T>
struct VecOf {
  typedef T type __attribute__((vector_size(L * sizeof(T))));
};
template <class T>
using V = typename VecOf<T>::type;

// Unaligned vector access through a typed (not char) pointer, so that the compiler knows a
// store of doubles cannot modify the integers and pointers that index the arrays.
template <class T>
struct UnalignedOf {
  typedef T type __attribute__((vector_size(L * sizeof(T)), aligned(sizeof(T))));
};
template <class T>
inline V<T> load(const T* p) {
  return *reinterpret_cast<const typename UnalignedOf<T>::type*>(p);
}
template <class T>
inline void store(T* p, V<T> v) {
  *reinterpret_cast<typename UnalignedOf<T>::type*>(p) = v;
}
template <class T>
inline V<T> splat(T x) {
  V<T> v = {};
  return v + x;
}
template <class W>
inline W vabs(W x) {
  return x < 0 ? -x : x;
}
template <class M>
inline bool any_lane(M m) {
  bool any = false;
  for (int l = 0; l < L; l++) any |= m[l] != 0;
  return any;
}

// Fold layout lane moves: lane l receives lane l+1 (rot_down: "the row above my block") or
// lane l-1 (rot_up); the lane shifted in from outside gets 0.
template <class T>
inline V<T> rot_down(V<T> v) {
  typedef typename VecOf<std::conditional_t<sizeof(T) == 8, int64_t, int32_t>>::type I;
#if JAXFRAC_LANES == 8
  const I idx = {1, 2, 3, 4, 5, 6, 7, 8};
#else
  const I idx = {1, 2, 3, 4};
#endif
  return __builtin_shuffle(v, V<T>{}, idx);
}
template <class T>
inline V<T> rot_up(V<T> v) {
  typedef typename VecOf<std::conditional_t<sizeof(T) == 8, int64_t, int32_t>>::type I;
#if JAXFRAC_LANES == 8
  const I idx = {8, 0, 1, 2, 3, 4, 5, 6};
#else
  const I idx = {4, 0, 1, 2};
#endif
  return __builtin_shuffle(v, V<T>{}, idx);
}
template <class T>
inline T hsum(V<T> v) {
  T s = 0;
  for (int l = 0; l < L; l++) s += v[l];
  return s;
}

// Fused multiply-add a*b + c and c - a*b, where the hardware has them. Used explicitly (the
// kernel is compiled with -ffp-contract=off), so a given expression always rounds the same way.
// The intrinsics follow the register a vector fills: 8 doubles (512 bits), 4 doubles or 8
// floats (256), 4 floats (128).
inline V<double> fmadd(V<double> a, V<double> b, V<double> c) {
#if JAXFRAC_LANES == 8 && defined(__AVX512F__)
  return (V<double>)_mm512_fmadd_pd((__m512d)a, (__m512d)b, (__m512d)c);
#elif JAXFRAC_LANES == 4 && defined(__FMA__)
  return (V<double>)_mm256_fmadd_pd((__m256d)a, (__m256d)b, (__m256d)c);
#else
  return a * b + c;
#endif
}
inline V<double> fnmadd(V<double> a, V<double> b, V<double> c) {
#if JAXFRAC_LANES == 8 && defined(__AVX512F__)
  return (V<double>)_mm512_fnmadd_pd((__m512d)a, (__m512d)b, (__m512d)c);
#elif JAXFRAC_LANES == 4 && defined(__FMA__)
  return (V<double>)_mm256_fnmadd_pd((__m256d)a, (__m256d)b, (__m256d)c);
#else
  return c - a * b;
#endif
}
inline V<float> fmadd(V<float> a, V<float> b, V<float> c) {
#if JAXFRAC_LANES == 8 && defined(__FMA__)
  return (V<float>)_mm256_fmadd_ps((__m256)a, (__m256)b, (__m256)c);
#elif JAXFRAC_LANES == 4 && defined(__FMA__)
  return (V<float>)_mm_fmadd_ps((__m128)a, (__m128)b, (__m128)c);
#else
  return a * b + c;
#endif
}
inline V<float> fnmadd(V<float> a, V<float> b, V<float> c) {
#if JAXFRAC_LANES == 8 && defined(__FMA__)
  return (V<float>)_mm256_fnmadd_ps((__m256)a, (__m256)b, (__m256)c);
#elif JAXFRAC_LANES == 4 && defined(__FMA__)
  return (V<float>)_mm_fnmadd_ps((__m128)a, (__m128)b, (__m128)c);
#else
  return c - a * b;
#endif
}

// 1/sqrt(q) to full precision from an estimate y of relative error < 2^-14 (AVX-512's rsqrt14):
// one fourth-order correction (benchmarks/NOTES.md, entry 18). With e = 1 - q y^2,
// 1/sqrt(q) = y (1 - e)^(-1/2) = y (1 + e/2 + 3e^2/8 + 5e^3/16) + O(y e^4), e^4 < 2^-56.
// Fewer operations and a shorter chain than two Newton steps, and more accurate (max. relative
// error 1.3e-16 against 2.7e-16).
[[maybe_unused]] inline V<double> refine_rsqrt14(V<double> q, V<double> y) {
  V<double> e = fnmadd(q, y * y, splat(1.0));
  V<double> p = fmadd(e, splat(0.3125), splat(0.375));
  p = fmadd(e, p, splat(0.5));
  return fmadd(y, e * p, y);
}
[[maybe_unused]] inline V<float> refine_rsqrt14(V<float> q, V<float> y) {  // one Newton step
  V<float> h = q * 0.5f;
  return y * fnmadd(h, y * y, splat(1.5f));
}

// 1/sqrt(q) to full precision, for q > 0 (see sq_length): AVX-512's estimate and a correction;
// without AVX-512, the correctly rounded square root and division of the vector unit.
inline V<double> inv_sqrt(V<double> q) {
#if JAXFRAC_LANES == 8 && defined(__AVX512F__)
  return refine_rsqrt14(q, (V<double>)_mm512_rsqrt14_pd((__m512d)q));
#elif JAXFRAC_LANES == 4 && defined(__AVX512F__) && defined(__AVX512VL__)
  return refine_rsqrt14(q, (V<double>)_mm256_rsqrt14_pd((__m256d)q));
#elif JAXFRAC_LANES == 4 && defined(__AVX__)
  return (V<double>)_mm256_div_pd(_mm256_set1_pd(1.0), _mm256_sqrt_pd((__m256d)q));
#else
  V<double> r;
  for (int i = 0; i < L; i++) r[i] = 1.0 / std::sqrt(q[i]);
  return r;
#endif
}
inline V<float> inv_sqrt(V<float> q) {
#if JAXFRAC_LANES == 8 && defined(__AVX512F__) && defined(__AVX512VL__)
  return refine_rsqrt14(q, (V<float>)_mm256_rsqrt14_ps((__m256)q));
#elif JAXFRAC_LANES == 4 && defined(__AVX512F__) && defined(__AVX512VL__)
  return refine_rsqrt14(q, (V<float>)_mm_rsqrt14_ps((__m128)q));
#elif JAXFRAC_LANES == 8 && defined(__AVX__)
  return (V<float>)_mm256_div_ps(_mm256_set1_ps(1.0f), _mm256_sqrt_ps((__m256)q));
#elif JAXFRAC_LANES == 4 && defined(__AVX__)
  return (V<float>)_mm_div_ps(_mm_set1_ps(1.0f), _mm_sqrt_ps((__m128)q));
#else
  V<float> r;
  for (int i = 0; i < L; i++) r[i] = 1.0f / std::sqrt(q[i]);
  return r;
#endif
}

// |d|^2 = dx^2 + (dy^2 + tiny), in the same fused multiply-adds as dx^2 + dy^2 would take. The
// tiny addend keeps q > 0: a spring whose two ends coincide (possible once it is cut: nothing
// keeps particles apart) would otherwise give 0 * 1/sqrt(0) = NaN in its (zero) force. For any
// q not itself tiny the addend vanishes in rounding, so results are those of dx^2 + dy^2; it
// costs nothing (an FMA in place of a multiply), unlike a max() before 1/sqrt.
template <class T>
inline V<T> sq_length(V<T> dx, V<T> dy) {
  const V<T> tiny = splat<T>(sizeof(T) == 8 ? T(1e-300) : T(1e-30));
  return fmadd(dx, dx, fmadd(dy, dy, tiny));
}

// A (P, C, n, lanes) field seen from one group: element (p, c, j) at p*pstride + (c*n+j)*stride.
template <class T>
struct Field {
  T* base;
  int64_t stride;   // distance between consecutive (c, j) points
  int64_t pstride;  // distance between planes
  int n;
  int wrap = 0;     // if > 0: a ring buffer of `wrap` columns (a power of 2; c at c mod wrap)
  T* col(int p, int c) const {
    return base + p * pstride + int64_t(wrap ? c & (wrap - 1) : c) * n * stride;
  }
  T* at(int p, int c, int j) const { return col(p, c) + j * stride; }
};

constexpr int RING = 4;  // a power of 2
static_assert((RING & (RING - 1)) == 0, "RING must be a power of 2");

// A compact (stride L) ring buffer of RING columns of a two-plane field.
template <class T>
struct Ring {
  T* base;
  int64_t pstride;
  int n;
  T* col(int p, int c) const { return base + p * pstride + int64_t(c & (RING - 1)) * n * L; }
  Field<const T> field() const { return Field<const T>{base, L, pstride, n, RING}; }
};

// Lattice geometry as one group sees it. Lane layout: n = the lattice's rows. Fold layout
// (FOLD below: one sample spread over the lanes, rows in blocks of n per lane): n = rows per
// lane, ng = the lattice's rows. Either way H0 = ng - 1.
struct Geo {
  int C, n, ng;
  double sx(int s) const { return ((s & 1) ? 1.0 : -1.0) * 0.86602540378443864676; }
  int odd(int s) const { return (s & 1) ? s : s + 1; }
  int even(int s) const { return (s & 1) ? s + 1 : s; }
};

#include "contract.h"  // the codes, row layouts, method tables and stop rule (see the top)
// The breaking rule, as jaxfrac/physics/criteria.py states it: kind (a Criterion code of contract.h) and, for the
// energy rule, the coefficient c of s = c k (l - 1) |l - 1| (the reading: 1/2 or 1).
struct Crit {
  int kind;
  double coef;
};

// Spring vector of grid spring (f, c, j) at displacements u. The main sweep below writes the
// same expressions inline; both must stay identical so that s0 recomputed here for a crossing
// spring equals, bit for bit, the s the previous step's sweep saw.
// The row above row j of column c: in the fold layout the top row of a lane's block is
// followed by the next lane's row 0.
template <class T, bool FOLD>
inline V<T> row_above(const T* col, int64_t stride, int j, int n) {
  if (FOLD && j == n - 1) return rot_down<T>(load(col));
  return load(col + (j + 1) * stride);
}

template <class T, bool FOLD>
inline void spring_vector(const Geo& G, const Field<const T>& u, int f, int c, int j, V<T>& dx,
                          V<T>& dy) {
  if (f == 0) {
    dx = row_above<T, FOLD>(u.col(0, c), u.stride, j, G.n) - load(u.at(0, c, j));
    dy = T(1) + (row_above<T, FOLD>(u.col(1, c), u.stride, j, G.n) - load(u.at(1, c, j)));
  } else {
    int o = G.odd(c), e = G.even(c);
    V<T> ex = f == 1 ? load(u.at(0, e, j)) : row_above<T, FOLD>(u.col(0, e), u.stride, j, G.n);
    V<T> ey = f == 1 ? load(u.at(1, e, j)) : row_above<T, FOLD>(u.col(1, e), u.stride, j, G.n);
    dx = (T(G.sx(c)) + ex) - load(u.at(0, o, j));
    dy = (T(f == 1 ? -0.5 : 0.5) + ey) - load(u.at(1, o, j));
  }
}

template <class W>
inline W quantity(W len, W k, Crit criterion) {
  using T = std::remove_cv_t<std::remove_reference_t<decltype(len[0])>>;
  W stretch = len - 1;
  W t = k * stretch;
  return criterion.kind == FORCE ? t : W(t * T(criterion.coef)) * vabs(stretch);
}

// Energy released by cutting a spring of constant k whose criterion quantity is s, in the
// criterion's units: s^2 / 2k (force rule), |s| (energy rule). jaxfrac/physics/criteria.py::released
// is the statement of the rule; jaxfrac/engine/kernel.py checks this one against it (and quantity above
// against _criteria.quantity) through jaxfrac_probe_rules when it loads the kernel.
template <class T>
inline T energy_released(T s, T k, Crit criterion) {
  return criterion.kind == FORCE ? s * s / (T(2) * k) : std::abs(s);
}

template <class T, bool FOLD>
inline V<T> spring_quantity(const Geo& G, const Field<const T>& u, const Field<const T>& k, int f,
                            int c, int j, Crit criterion) {
  V<T> dx, dy;
  spring_vector<T, FOLD>(G, u, f, c, j, dx, dy);
  V<T> q = sq_length<T>(dx, dy);
  V<T> r = inv_sqrt(q);
  return quantity(q * r, load(k.at(f, c, j)), criterion);
}

// The loading and energy rules, stated once in jaxfrac/physics/observables.py (the functions
// of the same names, the same expressions in the same order): jaxfrac/engine/kernel.py's
// check_rules compares these with those, to the bit, through jaxfrac_probe_observables when it
// loads the kernel.
template <class T>
inline T strain(T t, T vs, T W0) { return T(2) * vs * t / W0; }
// The tangent of strain(t, vs, W0) along (dt, dvs) (the C engine's own linearisation).
template <class T>
inline T strain_tangent(T t, T dt, T vs, T dvs, T W0) { return T(2) * (dvs * t + vs * dt) / W0; }
template <class T>
inline T wall_work(T H0, T vs, T h, T sigma_sum_old, T sigma_sum_new) {
  return H0 * vs * h * T(0.5) * (sigma_sum_old + sigma_sum_new);
}
template <class T>
inline T E_s_increment(T H0, T W0, T mean_old, T mean_new, T deps) { return H0 * W0 * T(0.5) * (mean_old + mean_new) * deps; }
template <class T>
inline T energy_excess(T energy_new, T energy_old, T work) {
  return (energy_new - energy_old - work) / (energy_old + std::abs(work) + T(1e-300));
}

template <class T>
struct Crossing {
  int count[L];
  T frac[L];
  int64_t arg[L];
  void reset() {
    for (int i = 0; i < L; i++) count[i] = 0, frac[i] = T(2), arg[i] = -1;
  }
};

// The breaking threshold of a step's springs: v (per lane) times, where `scale` is set, each
// spring's threshold multiplier (a field in the layout of the spring constants; the
// threshold_scale argument of contract.h's EngineConst). Without a field every multiplier is 1 and no sweep
// loads one: a null pointer, tested once per row loop like the crossing detection itself.
template <class T>
struct Thr {
  V<T> v = {};
  const Field<const T>* scale = nullptr;
};

template <class T>
struct Full {  // inputs and results of a full sweep, besides the velocity
  Crit criterion = {FORCE, 0.0};
  const Field<const T>* u0 = nullptr;  // if set: detect crossings of thr relative to u0
  V<T> thr = {};
  const Field<const T>* thr_scale = nullptr;  // if set: spring (f, c, j)'s threshold is thr x this field there
  Crossing<T>* cross = nullptr;
  const Field<T>* s_out = nullptr;  // if set: store s of every spring
  V<T> sig_l = {}, sig_r = {}, energy = {};
};

// Per-thread scratch memory; ID keeps the users apart (0: step_group, 1-2: the engine).
template <class T, int ID>
T* scratch(size_t size) {
  thread_local std::vector<V<T>> buf;  // vectors: 64-byte aligned (C++17 aligned new)
  const size_t nv = (size + L - 1) / L;
  if (buf.size() < nv) buf.resize(nv);
  return reinterpret_cast<T*>(buf.data());
}

// Tangents (forward-mode sensitivities) carried through a sweep, for the fold layout: nt <= NTMAX
// directions, each with tangent positions dpos[t] and spring constants dk[t] and a wall-speed
// tangent dvs[t]. For a spring with vector d, length l = |d|, r = 1/l and g = k (1 - r):
//   dl = r (d . dd),  dg = dk (1 - r) + k r^3 (d . dd),  dF = dg d + g dd
// (dd: the tangent of d), the linearisation of the force g d. Tangent forces accumulate in dF
// like the forces in F, per direction; finalize applies the walls' constraint to them (x: -/+ dvs,
// y: the mean (free), zero (clamped) or as is (compressible)). With FULL, the tangents of the
// wall stresses and the energy.
// NTMAX, the most directions one engine call carries, is contract.h's (jaxfrac/engine/contract.py MAX_TANGENTS)

// Whether a direction's spring-constant tangents dk are zero everywhere (the tangents of v_s,
// threshold and dt): the sweeps then skip dk's loads and terms. A cut sets a spring's k and dk
// to 0 and nothing else writes them, so a run's answer at its start holds throughout.
template <class T>
bool all_zero(const Field<const T>& f, int planes, int C, int n) {
  V<T> any = {};
  for (int p = 0; p < planes; p++)
    for (int c = 0; c < C; c++)
      for (int j = 0; j < n; j++) any = any + vabs(load(f.at(p, c, j)));
  for (int l = 0; l < L; l++)
    if (!(any[l] == T(0))) return false;  // NaN too
  return true;
}

template <class T>
struct TanSweep {
  int nt = 0;
  const Field<const T>* dpos = nullptr;  // nt fields
  const Field<const T>* dk = nullptr;    // nt fields
  const bool* dk_zero = nullptr;         // nt flags: dk[t] is zero everywhere
  V<T> dvs[NTMAX] = {};
  V<T>* dF = nullptr;  // nt * 4 n vectors: [t][parity][component][row]
  V<T> dsig_l[NTMAX] = {}, dsig_r[NTMAX] = {}, denergy[NTMAX] = {};
  V<T>* col(int t, int c, int comp, int n) const { return dF + size_t((t * 2 + (c & 1)) * 2 + comp) * n; }
};

// The factors of a spring's force tangent shared by all directions: k r^3 and 1 - r (r = 1/l).
template <class T>
struct SpringLin {
  V<T> kr3, omr;
  SpringLin(V<T> kk, V<T> r) : kr3(kk * (r * r * r)), omr(T(1) - r) {}
};

// The tangent of one spring's force (fx, fy on its first endpoint) and, for FULL, of twice its
// energy (added to de); r = 1/l, g = k (1 - r) and len = l as the primal computed them. DK: the
// direction has spring-constant tangents (dkk; else dk = 0 and dkk is not read). Contracted
// (fused multiply-adds): a tangent is not held to the primal's operation order.
template <class T, bool DK>
inline void spring_tangent(V<T> dx, V<T> dy, V<T> ddx, V<T> ddy, V<T> kk, V<T> dkk, V<T> r, V<T> g, V<T> len,
                           const SpringLin<T>& lin, V<T>& dfx, V<T>& dfy, V<T>& de, bool full) {
  V<T> dot = fmadd(dx, ddx, dy * ddy);
  V<T> dg = DK ? fmadd(lin.kr3, dot, dkk * lin.omr) : lin.kr3 * dot;
  dfx = fmadd(dg, dx, g * ddx);
  dfy = fmadd(dg, dy, g * ddy);
  if (full) {
    V<T> st = len - T(1);
    V<T> w = (T(2) * kk) * (st * r);
    de = fmadd(w, dot, de);
    if (DK) de = fmadd(dkk, st * st, de);
  }
}

// A sweep over the lattice at positions `pos`, advanced one column at a time so that several
// sweeps (the stages of a Runge-Kutta step) can run as a wavefront over a few hot columns.
// Forces accumulate in a two-column rolling buffer (parity-indexed: the strip between columns
// c-1 and c touches exactly those two). advance(c), c = 0..C-1: prep(c) (before column c is
// first read), the vertical springs of column c, then the strip left of it; that completes
// column c-1: the wall constraint is applied and fin(c-1, Fx, Fy) receives its velocities
// (after which nothing in this sweep reads pos's column c-1 again). advance(C) completes the
// last column. With FULL: criterion quantities, wall stress, energy, threshold crossings.
template <class T, bool FULL, bool FOLD, class Prep, class Fin, int NT = 0>
struct Sweep {
  static constexpr bool TAN = NT > 0;  // NT tangent directions (a constant: the loops over them unroll)
  static_assert(!TAN || FOLD, "tangents are carried in the fold layout only");
  const Geo& G;
  const Field<const T>& pos;
  const Field<const T>& k;
  V<T> vs;
  int walls;
  Full<T>* full;
  V<T>* F;  // 4 n vectors: [parity][component][row]
  Prep& prep;
  Fin& fin;
  // If set: forces accumulate straight into this (2, C, n) field instead of the rolling
  // buffer (it must hold each column's n vectors contiguously and 64-byte aligned).
  const Field<T>* direct = nullptr;
  TanSweep<T>* tan = nullptr;  // TAN: the tangent directions
  V<T> sig_l = {}, sig_r = {}, energy = {};

  V<T>* col(int c, int comp) const {
    if (direct) return reinterpret_cast<V<T>*>(direct->col(comp, c));
    return F + size_t((c & 1) * 2 + comp) * G.n;
  }

  // Force of a spring with vector (dx, dy) on its first endpoint; with FULL, also its s, and
  // its energy added to e (a local of the caller: a member would be reloaded after every
  // store to the force buffer, which has the same type).
  V<T> spring(int f, int c, int j, V<T> dx, V<T> dy, V<T> kk, V<T>& fx, V<T>& fy, V<T>& e,
              Crit criterion, T* s_out) {
    V<T> r, g, len;
    return spring(f, c, j, dx, dy, kk, fx, fy, e, criterion, s_out, r, g, len);
  }
  // the same, also returning 1/l, g and (FULL) l for the tangents
  V<T> spring(int f, int c, int j, V<T> dx, V<T> dy, V<T> kk, V<T>& fx, V<T>& fy, V<T>& e,
              Crit criterion, T* s_out, V<T>& r, V<T>& g, V<T>& len) {
    V<T> q = sq_length<T>(dx, dy);
    r = inv_sqrt(q);
    g = fnmadd(kk, r, kk);  // tension / length = k (1 - 1/l)
    fx = g * dx;
    fy = g * dy;
    if constexpr (FULL) {
      len = q * r;
      V<T> stretch = len - T(1);
      e += (kk * stretch) * stretch;  // twice the energy; halved once per sweep
      V<T> s = quantity(len, kk, criterion);
      if (s_out) store(s_out + f * full->s_out->pstride + (int64_t(c) * G.n + j) * full->s_out->stride, s);
      return s;
    }
    return V<T>{};
  }
  T* s_base() const { return FULL && full->s_out ? full->s_out->base : nullptr; }
  Crit crit() const { return FULL ? full->criterion : Crit{FORCE, 0.0}; }

  // A row had a lane above threshold: find its springs and interpolate their crossing times.
  void check_row(int f, int c, int jmax) {
    Crossing<T>& X = *full->cross;
    for (int j = 0; j < jmax; j++) {
      V<T> s1 = spring_quantity<T, FOLD>(G, pos, k, f, c, j, full->criterion);
      V<T> s0 = spring_quantity<T, FOLD>(G, *full->u0, k, f, c, j, full->criterion);
      V<T> tl = full->thr;  // the springs' own thresholds
      if (full->thr_scale) tl = tl * load(full->thr_scale->at(f, c, j));
      for (int l = 0; l < L; l++) {
        if (!(s1[l] > tl[l])) continue;
        // grid index of the spring in the (3, C, ng) layout of the lattice; in the fold layout
        // the whole group is one sample, recorded in slot 0
        int64_t p = (int64_t(f) * G.C + c) * G.ng + (FOLD ? l * G.n + j : j);
        int x = FOLD ? 0 : l;
        T fr = (tl[l] - s0[l]) / (s1[l] - s0[l]);
        fr = std::min(std::max(fr, T(0)), T(1));
        X.count[x]++;
        if (fr < X.frac[x] || (fr == X.frac[x] && p < X.arg[x])) X.frac[x] = fr, X.arg[x] = p;
      }
    }
  }

  bool detect() const { return FULL && full->u0 != nullptr; }
  // the threshold multipliers of plane f's column c while detecting (null: none, all 1)
  const T* thr_col(int f, int c) const { return detect() && full->thr_scale ? full->thr_scale->col(f, c) : nullptr; }
  int64_t thr_stride() const { return detect() && full->thr_scale ? full->thr_scale->stride : 0; }

  void verticals(int c) {
    const int n = G.n, nc = n - (c & 1);
    const int64_t ps = pos.stride, ks = k.stride;
    const T *px = pos.col(0, c), *py = pos.col(1, c), *kc = k.col(0, c);
    V<T>*Fx = col(c, 0), *Fy = col(c, 1);
    const V<T> zero = {}, thr = FULL && full->u0 ? full->thr : zero;
    const T* tc = thr_col(0, c);
    const int64_t ts = thr_stride();
    V<T> prevx = zero, prevy = zero, e = zero;
    const Crit criterion = crit();
    T* so = s_base();
    auto over = zero < zero;
    const int jmax = FOLD ? n : nc - 1;  // fold: every local row (unused springs have k = 0)
    constexpr int nt = NT;
    V<T> dprevx[NTMAX] = {}, dprevy[NTMAX] = {}, de[NTMAX] = {};
    // per direction: the tangent positions' and constants' columns, the tangent force columns
    const T *dpx[NTMAX] = {}, *dpy[NTMAX] = {}, *dkc[NTMAX] = {};
    V<T>*dFx[NTMAX] = {}, *dFy[NTMAX] = {};
    bool dkz[NTMAX] = {};
    for (int t = 0; t < nt; t++) {
      dkz[t] = tan->dk_zero[t];
      dpx[t] = tan->dpos[t].col(0, c), dpy[t] = tan->dpos[t].col(1, c), dkc[t] = tan->dk[t].col(0, c);
      dFx[t] = tan->col(t, c, 0, n), dFy[t] = tan->col(t, c, 1, n);
    }
    for (int j = 0; j < jmax; j++) {
      V<T> dx = row_above<T, FOLD>(px, ps, j, n) - load(px + j * ps);
      V<T> dy = T(1) + (row_above<T, FOLD>(py, ps, j, n) - load(py + j * ps));
      V<T> fx, fy, r, g, len;
      V<T> kk = load(kc + j * ks);
      V<T> s = spring(0, c, j, dx, dy, kk, fx, fy, e, criterion, so, r, g, len);
      if (detect()) over |= s > (tc ? thr * load(tc + j * ts) : thr);
      Fx[j] = fx - prevx, Fy[j] = fy - prevy;
      prevx = fx, prevy = fy;
      if constexpr (TAN) {
        const SpringLin<T> lin(kk, r);
        for (int t = 0; t < nt; t++) {  // tangent fields: stride L (the fold layout)
          V<T> ddx = row_above<T, FOLD>(dpx[t], L, j, n) - load(dpx[t] + j * L);
          V<T> ddy = row_above<T, FOLD>(dpy[t], L, j, n) - load(dpy[t] + j * L);
          V<T> dfx, dfy;
          if (dkz[t])
            spring_tangent<T, false>(dx, dy, ddx, ddy, kk, kk, r, g, len, lin, dfx, dfy, de[t], FULL);
          else
            spring_tangent<T, true>(dx, dy, ddx, ddy, kk, load(dkc[t] + j * L), r, g, len, lin, dfx, dfy, de[t], FULL);
          dFx[t][j] = dfx - dprevx[t], dFy[t][j] = dfy - dprevy[t];
          dprevx[t] = dfx, dprevy[t] = dfy;
        }
      }
    }
    if (FOLD) {  // the top spring of each block pulls on row 0 of the next lane's block
      Fx[0] -= rot_up<T>(prevx), Fy[0] -= rot_up<T>(prevy);
      if constexpr (TAN) {
        for (int t = 0; t < nt; t++) {
          dFx[t][0] -= rot_up<T>(dprevx[t]), dFy[t][0] -= rot_up<T>(dprevy[t]);
          tan->denergy[t] += de[t];
        }
      }
    } else {
      Fx[nc - 1] = zero - prevx, Fy[nc - 1] = zero - prevy;
      if (nc < n) Fx[n - 1] = zero, Fy[n - 1] = zero;  // ghost row
    }
    energy += e;
    if (detect() && any_lane(over)) check_row(0, c, jmax);
  }

  void strip(int s) {
    const int n = G.n, o = G.odd(s), e = G.even(s);
    const int64_t ps = pos.stride, ks = k.stride;
    const T sx = T(G.sx(s));
    const T *ox = pos.col(0, o), *oy = pos.col(1, o), *ex = pos.col(0, e), *ey = pos.col(1, e);
    const T *klo = k.col(1, s), *kup = k.col(2, s);
    V<T>*Fox = col(o, 0), *Foy = col(o, 1), *Fex = col(e, 0), *Fey = col(e, 1);
    const V<T> zero = {}, thr = FULL && full->u0 ? full->thr : zero;
    const T *tlo = thr_col(1, s), *tup = thr_col(2, s);
    const int64_t ts = thr_stride();
    V<T> upx = zero, upy = zero;  // upper-diagonal force of the previous row, due at (e, j)
    V<T> wall = zero, en = zero, en2 = zero;  // two energy chains: the adds do not wait on each other
    const Crit criterion = crit();
    T* so = s_base();
    auto over_lo = zero < zero, over_up = zero < zero;
    const int jmax = FOLD ? n : n - 1;
    constexpr int nt = NT;
    V<T> dupx[NTMAX] = {}, dupy[NTMAX] = {}, de[NTMAX] = {}, dwall[NTMAX] = {};
    const T *dox[NTMAX] = {}, *doy[NTMAX] = {}, *dex[NTMAX] = {}, *dey[NTMAX] = {}, *dklo[NTMAX] = {}, *dkup[NTMAX] = {};
    V<T>*dFox[NTMAX] = {}, *dFoy[NTMAX] = {}, *dFex[NTMAX] = {}, *dFey[NTMAX] = {};
    bool dkz[NTMAX] = {};
    for (int t = 0; t < nt; t++) {
      dkz[t] = tan->dk_zero[t];
      const Field<const T>& dp = tan->dpos[t];
      dox[t] = dp.col(0, o), doy[t] = dp.col(1, o), dex[t] = dp.col(0, e), dey[t] = dp.col(1, e);
      dklo[t] = tan->dk[t].col(1, s), dkup[t] = tan->dk[t].col(2, s);
      dFox[t] = tan->col(t, o, 0, n), dFoy[t] = tan->col(t, o, 1, n), dFex[t] = tan->col(t, e, 0, n), dFey[t] = tan->col(t, e, 1, n);
    }
    for (int j = 0; j < jmax; j++) {
      V<T> oxj = load(ox + j * ps), oyj = load(oy + j * ps);
      V<T> dxl = (sx + load(ex + j * ps)) - oxj, dyl = (T(-0.5) + load(ey + j * ps)) - oyj;
      V<T> dxu = (sx + row_above<T, FOLD>(ex, ps, j, n)) - oxj, dyu = (T(0.5) + row_above<T, FOLD>(ey, ps, j, n)) - oyj;
      V<T> flx, fly, fux, fuy, rl, gl, ll, ru, gu, lu;
      V<T> kl = load(klo + j * ks), ku = load(kup + j * ks);
      V<T> s_lo = spring(1, s, j, dxl, dyl, kl, flx, fly, en, criterion, so, rl, gl, ll);
      V<T> s_up = spring(2, s, j, dxu, dyu, ku, fux, fuy, en2, criterion, so, ru, gu, lu);
      if (detect()) {
        over_lo |= s_lo > (tlo ? thr * load(tlo + j * ts) : thr);
        over_up |= s_up > (tup ? thr * load(tup + j * ts) : thr);
      }
      if (FULL && (s == 0 || s == G.C - 2)) {
        // g |dx| = (g dx) sign(dx): the horizontal component of the tension (signed).
        wall += (dxl < 0 ? -flx : flx) + (dxu < 0 ? -fux : fux);
      }
      Fox[j] += flx + fux, Foy[j] += fly + fuy;
      Fex[j] -= flx + upx, Fey[j] -= fly + upy;
      upx = fux, upy = fuy;
      if constexpr (TAN) {
        const SpringLin<T> linl(kl, rl), linu(ku, ru);
        for (int t = 0; t < nt; t++) {  // tangent fields: stride L (the fold layout)
          V<T> doxj = load(dox[t] + j * L), doyj = load(doy[t] + j * L);
          V<T> ddxl = load(dex[t] + j * L) - doxj, ddyl = load(dey[t] + j * L) - doyj;
          V<T> ddxu = row_above<T, FOLD>(dex[t], L, j, n) - doxj, ddyu = row_above<T, FOLD>(dey[t], L, j, n) - doyj;
          V<T> dflx, dfly, dfux, dfuy;
          if (dkz[t]) {
            spring_tangent<T, false>(dxl, dyl, ddxl, ddyl, kl, kl, rl, gl, ll, linl, dflx, dfly, de[t], FULL);
            spring_tangent<T, false>(dxu, dyu, ddxu, ddyu, ku, ku, ru, gu, lu, linu, dfux, dfuy, de[t], FULL);
          } else {
            spring_tangent<T, true>(dxl, dyl, ddxl, ddyl, kl, load(dklo[t] + j * L), rl, gl, ll, linl, dflx, dfly, de[t], FULL);
            spring_tangent<T, true>(dxu, dyu, ddxu, ddyu, ku, load(dkup[t] + j * L), ru, gu, lu, linu, dfux, dfuy, de[t], FULL);
          }
          if (FULL && (s == 0 || s == G.C - 2)) dwall[t] += (dxl < 0 ? -dflx : dflx) + (dxu < 0 ? -dfux : dfux);
          dFox[t][j] += dflx + dfux, dFoy[t][j] += dfly + dfuy;
          dFex[t][j] -= dflx + dupx[t], dFey[t][j] -= dfly + dupy[t];
          dupx[t] = dfux, dupy[t] = dfuy;
        }
      }
    }
    if (FOLD) {
      Fex[0] -= rot_up<T>(upx), Fey[0] -= rot_up<T>(upy);
      if constexpr (TAN) {
        for (int t = 0; t < nt; t++) {
          dFex[t][0] -= rot_up<T>(dupx[t]), dFey[t][0] -= rot_up<T>(dupy[t]);
          tan->denergy[t] += de[t];
          if (s == 0) tan->dsig_l[t] += dwall[t];
          if (s == G.C - 2) tan->dsig_r[t] += dwall[t];
        }
      }
    } else {
      Fex[n - 1] -= upx, Fey[n - 1] -= upy;
    }
    energy += en + en2;
    if (s == 0) sig_l += wall;
    if (s == G.C - 2) sig_r += wall;
    if (detect() && any_lane(over_lo)) check_row(1, s, jmax);
    if (detect() && any_lane(over_up)) check_row(2, s, jmax);
  }

  void finalize(int c) {
    V<T>*Fx = col(c, 0), *Fy = col(c, 1);
    if ((c == 0 || c == G.C - 1) && !FOLD) {
      const int nc = G.n - (c & 1);
      const V<T> zero = {};
      V<T> vx = (c == 0 ? T(-1) : T(1)) * vs;
      V<T> mean = zero;
      if (walls == FREE) {
        for (int j = 0; j < nc; j++) mean += Fy[j];
        mean = mean / T(nc);
      }
      for (int j = 0; j < nc; j++) {
        Fx[j] = vx;
        if (walls == FREE) Fy[j] = mean;
        if (walls == CLAMPED) Fy[j] = zero;
      }
    } else if (c == 0 || c == G.C - 1) {  // fold: one wall over all lanes; rows past it stay put
      const int nc = G.ng - (c & 1);
      const V<T> zero = {};
      V<T> vx = (c == 0 ? T(-1) : T(1)) * vs;
      V<T> sum = zero;
      for (int j = 0; j < G.n; j++) sum += Fy[j];  // unused rows carry no force
      V<T> mean = splat<T>(hsum<T>(sum) / T(nc));
      for (int j = 0; j < G.n; j++) {
        V<T> m = zero;
        for (int l = 0; l < L; l++) m[l] = l * G.n + j < nc ? T(1) : T(0);
        Fx[j] = m * vx;
        if (walls == FREE) Fy[j] = m * mean;
        if (walls == CLAMPED) Fy[j] = zero;
      }
      if constexpr (TAN) {
        for (int t = 0; t < NT; t++) {
          V<T>*dFx = tan->col(t, c, 0, G.n), *dFy = tan->col(t, c, 1, G.n);
          V<T> dvx = (c == 0 ? T(-1) : T(1)) * tan->dvs[t], dsum = zero;
          for (int j = 0; j < G.n; j++) dsum += dFy[j];
          V<T> dmean = splat<T>(hsum<T>(dsum) / T(nc));
          for (int j = 0; j < G.n; j++) {
            V<T> m = zero;
            for (int l = 0; l < L; l++) m[l] = l * G.n + j < nc ? T(1) : T(0);
            dFx[j] = m * dvx;
            if (walls == FREE) dFy[j] = m * dmean;
            if (walls == CLAMPED) dFy[j] = zero;
          }
        }
      }
    }
    fin(c, Fx, Fy);
  }

  void advance(int c) {
    if (c < G.C) {
      prep(c);
      verticals(c);
      if (c > 0) strip(c - 1), finalize(c - 1);
    } else {
      finalize(G.C - 1);
      if constexpr (FULL) {
        if (FOLD) sig_l = splat<T>(hsum<T>(sig_l)), sig_r = splat<T>(hsum<T>(sig_r)), energy = splat<T>(hsum<T>(energy));
        full->sig_l = sig_l / T(G.ng - 1);
        full->sig_r = sig_r / T(G.ng - 1);
        full->energy = energy * T(0.5);
        if constexpr (TAN) {
          for (int t = 0; t < NT; t++) {
            tan->dsig_l[t] = splat<T>(hsum<T>(tan->dsig_l[t])) / T(G.ng - 1);
            tan->dsig_r[t] = splat<T>(hsum<T>(tan->dsig_r[t])) / T(G.ng - 1);
            tan->denergy[t] = splat<T>(hsum<T>(tan->denergy[t])) * T(0.5);
          }
        }
      }
    }
  }
};

template <class T, bool FULL, bool FOLD, class Prep, class Fin>
Sweep<T, FULL, FOLD, Prep, Fin> make_sweep(const Geo& G, const Field<const T>& pos,
                                           const Field<const T>& k, V<T> vs, int walls, Full<T>* full,
                                           V<T>* F, Prep& prep, Fin& fin) {
  return Sweep<T, FULL, FOLD, Prep, Fin>{G, pos, k, vs, walls, full, F, prep, fin};
}

// Rolling force buffers for `sweeps` concurrent sweeps (C++17 aligned allocation).
template <class T>
V<T>* rolling(int sweeps, int n) {
  thread_local std::vector<V<T>> rb;
  if (rb.size() < size_t(4) * n * sweeps) rb.resize(size_t(4) * n * sweeps);
  return rb.data();
}

template <class T>
struct GroupOut {  // per-lane results of one group
  V<T> sig_l = {}, sig_r = {}, energy = {};
  Crossing<T> cross;
  bool nonfinite[L] = {};
  T err = 0;  // an adaptive method's local error estimate (its norm)
};

// The tangents of a step (forward-mode sensitivities, fold layout): step_group and rkc_step_group
// with TAN carry, beside each stage value, its tangent in every direction, in the same wavefront
// and rings; for Y = u0 + (h a) F(Y'): dY = du0 + (h a) dF + (dh a) F, dF the tangent force at Y'
// (TanSweep). The primal arithmetic is the same expression in the same order as without TAN. dh:
// the step's tangent (zero for an adaptive method's step, whose sizes are held fixed; the
// crossing time's tangent for a redo; dt's for a fixed step).
template <class T>
struct TanStep {  // no zero-initialisation: the engine without tangents makes these per step, unread
  int nt = 0;
  Field<const T> du0[NTMAX], dv0[NTMAX], dk[NTMAX];
  bool dk_zero[NTMAX];  // dk[t] is zero everywhere (set with dk)
  Field<T> du1[NTMAX], dv1[NTMAX];
  V<T> dvs[NTMAX];
  T dh[NTMAX];
  V<T> dsig_l[NTMAX], dsig_r[NTMAX], denergy[NTMAX];  // results: at u1 (written by the step)
};

// A read-only view of a field.
template <class T>
Field<const T> as_const(const Field<T>& f) {
  return Field<const T>{f.base, f.stride, f.pstride, f.n, f.wrap};
}

// Tangent force buffers (nt * 4 n vectors), per thread.
template <class T>
V<T>* tan_rolling(int nt, int n) {
  thread_local std::vector<V<T>> rb;
  if (rb.size() < size_t(4) * n * std::max(nt, 1)) rb.resize(size_t(4) * n * std::max(nt, 1));
  return rb.data();
}

// One trial step of one group: (u0, v0) -> (u1, v1) and everything measured at u1, by the
// fixed-step method `solver`: the table of jaxfrac/methods/integrators.py (SOLVER_STAGES, SOLVER_A,
// SOLVER_B in contract.h), executed as the JAX step executes it:
//   ys2 = u0 + h a1 k1, ys3 = u0 + h a2 k2, ..., inc = h b1 k1 + h b2 k2 + ... (accumulated in
//   that order), u1 = u0 + inc; one stage (Euler): u1 = u0 + h b1 k1.
// Each h q is rounded as (h * numerator) / denominator, as in Python. RK4: a = 1/2, 1/2, 1 and
// b = 1/6, 1/3, 1/3, 1/6. The stages run as a wavefront: at time tau, stage 2 advances column
// tau, stage 3 column tau-1, ..., and the final evaluation at u1 column tau-(S-1) (each needs
// its input one column ahead of what it finalizes), so only a handful of columns are in cache.
// With `emb` (RK4 only, fold layout: a hybrid RKC's step, jaxfrac/methods/integrators.py::RKC), also
// RK4's embedded third-order estimate est = (h/6) (k4 - f(u1)) in the adaptive norm (RMS over the
// 2 n_particles components, weights atol + rtol max(|u0|, |u1|)), into out.err.
template <class T>
struct Embedded {
  T rtol, atol;
  int n_particles;
};

template <class T, bool FOLD = false, int NT = 0>
void step_group(const Geo& G, const Field<const T>& u0, const Field<const T>& v0,
                const Field<const T>& k, const Field<T>& u1, const Field<T>& v1, V<T> h, V<T> vs,
                Thr<T> thr, int solver, int walls, Crit criterion, GroupOut<T>& out, TanStep<T>* ts = nullptr,
                const Embedded<T>* emb = nullptr) {
  constexpr bool TAN = NT > 0;
  constexpr int nt = NT;
  const int C = G.C, n = G.n;
  const int S = SOLVER_STAGES[solver];
  auto scaled = [&](const int* q, V<T> x) { return q[0] == 1 ? x / T(q[1]) : (x * T(q[0])) / T(q[1]); };
  V<T> a[MAX_STAGES - 1] = {}, b[MAX_STAGES] = {};
  for (int j = 0; j < S - 1; j++) a[j] = scaled(SOLVER_A[solver][j], h);
  for (int j = 0; j < S; j++) b[j] = scaled(SOLVER_B[solver][j], h);
  V<T> da[NTMAX][MAX_STAGES - 1] = {}, db[NTMAX][MAX_STAGES] = {};  // TAN: the same of dh
  for (int t = 0; t < nt; t++) {
    for (int j = 0; j < S - 1; j++) da[t][j] = scaled(SOLVER_A[solver][j], splat<T>(ts->dh[t]));
    for (int j = 0; j < S; j++) db[t][j] = scaled(SOLVER_B[solver][j], splat<T>(ts->dh[t]));
  }
  // Stage positions and the increment live for at most four consecutive columns of the
  // wavefront: ring buffers of four columns (Ring::col wraps c mod 4) keep them in L1/L2.
  // TAN: their tangents likewise, one set per direction.
  const int64_t rplane = int64_t(RING) * n * L;
  T* buf = scratch<T, 0>(8 * rplane * (1 + nt));
  auto ring = [&](int i, int t) { return Ring<T>{buf + (size_t(t + 1) * 8 + 2 * i) * rplane, rplane, n}; };
  Ring<T> ys2 = ring(0, -1), ys3 = ring(1, -1), ys4 = ring(2, -1), inc = ring(3, -1);
  Field<const T> c2 = ys2.field(), c3 = ys3.field(), c4 = ys4.field();
  // emb: the last stage's slope k4, kept until the final evaluation reaches its column
  Ring<T> last = emb ? Ring<T>{scratch<T, 7>(2 * rplane), rplane, n} : Ring<T>{nullptr, rplane, n};
  Ring<T> dys[3][NTMAX], dinc[NTMAX];
  Field<const T> dc[3][NTMAX], du1c[NTMAX];
  for (int t = 0; t < nt; t++) {
    for (int i = 0; i < 3; i++) dys[i][t] = ring(i, t), dc[i][t] = dys[i][t].field();
    dinc[t] = ring(3, t);
    du1c[t] = Field<const T>{ts->du1[t].base, ts->du1[t].stride, ts->du1[t].pstride, n};
  }
  V<T>* F = rolling<T>(4, n);
  V<T>* dF = TAN ? tan_rolling<T>(4 * nt, n) : nullptr;
  TanSweep<T> tw[TAN ? 4 : 1];  // TAN: the sweeps of stages 2, 3, 4 and the final one
  for (int i = 0; i < 4 && TAN; i++) {
    tw[i].nt = nt, tw[i].dk = ts->dk, tw[i].dk_zero = ts->dk_zero, tw[i].dF = dF + size_t(4) * n * nt * i;
    tw[i].dpos = i < 3 ? dc[i] : du1c;
    for (int t = 0; t < nt; t++) tw[i].dvs[t] = ts->dvs[t];
  }
  const int64_t s0 = u0.stride;

  auto none = [](int) {};
  auto prep2 = [&](int c) {  // ys2 = u0 + h a1 k1, inc = h b1 k1
    for (int p = 0; p < 2; p++) {
      const T *y0 = u0.col(p, c), *k1 = v0.col(p, c);
      T *y = ys2.col(p, c), *w = inc.col(p, c);
      for (int j = 0; j < n; j++) {
        V<T> kk = load(k1 + j * v0.stride);
        store(y + j * L, load(y0 + j * s0) + a[0] * kk);
        store(w + j * L, b[0] * kk);
      }
      for (int t = 0; t < nt; t++) {  // dys2 = du0 + h a1 dk1 + dh a1 k1, dinc = h b1 dk1 + dh b1 k1
        const T *dy0 = ts->du0[t].col(p, c), *dk1 = ts->dv0[t].col(p, c);
        T *dy = dys[0][t].col(p, c), *dw = dinc[t].col(p, c);
        if (ts->dh[t] == T(0)) {  // the dh terms are zeros
          for (int j = 0; j < n; j++) {
            V<T> dkk = load(dk1 + j * L);
            store(dy + j * L, load(dy0 + j * L) + a[0] * dkk);
            store(dw + j * L, b[0] * dkk);
          }
          continue;
        }
        for (int j = 0; j < n; j++) {
          V<T> kk = load(k1 + j * v0.stride), dkk = load(dk1 + j * L);
          store(dy + j * L, load(dy0 + j * L) + (a[0] * dkk + da[t][0] * kk));
          store(dw + j * L, b[0] * dkk + db[t][0] * kk);
        }
      }
    }
  };
  // stage q + 1 (q = 1, 2, 3) finalizes k_{q+1}: inc += h b_q k, and the next stage's input u0 + h a_q k
  auto stage_fin = [&](const Ring<T>* next, int q, int next_i) {
    const V<T> step = q < S - 1 ? a[q] : V<T>{}, weight = b[q];
    return [&, next, step, weight, q, next_i](int c, V<T>* Fx, V<T>* Fy) {
      V<T>* Fp[2] = {Fx, Fy};
      for (int p = 0; p < 2; p++) {
        const T* y0 = u0.col(p, c);
        T* w = inc.col(p, c);
        T* y = next ? next->col(p, c) : nullptr;
        for (int j = 0; j < n; j++) {
          V<T> kk = Fp[p][j];
          store(w + j * L, load(w + j * L) + weight * kk);
          if (next) store(y + j * L, load(y0 + j * s0) + step * kk);
        }
        if (emb && q == S - 1)
          for (int j = 0; j < n; j++) store(last.col(p, c) + j * L, Fp[p][j]);
        for (int t = 0; t < nt; t++) {
          const V<T>* dk = tw[q - 1].col(t, c, p, n);
          const T* dy0 = ts->du0[t].col(p, c);
          T* dw = dinc[t].col(p, c);
          T* dy = next ? dys[next_i][t].col(p, c) : nullptr;
          const V<T> dstep = q < S - 1 ? da[t][q] : V<T>{}, dweight = db[t][q];
          if (ts->dh[t] == T(0)) {  // the dh terms are zeros
            for (int j = 0; j < n; j++) {
              store(dw + j * L, load(dw + j * L) + weight * dk[j]);
              if (next) store(dy + j * L, load(dy0 + j * L) + step * dk[j]);
            }
            continue;
          }
          for (int j = 0; j < n; j++) {
            V<T> kk = Fp[p][j];
            store(dw + j * L, load(dw + j * L) + (weight * dk[j] + dweight * kk));
            if (next) store(dy + j * L, load(dy0 + j * L) + (step * dk[j] + dstep * kk));
          }
        }
      }
    };
  };
  auto fin2 = stage_fin(S > 2 ? &ys3 : nullptr, 1, 1);
  auto fin3 = stage_fin(S > 3 ? &ys4 : nullptr, 2, 2);
  auto fin4 = stage_fin(nullptr, 3, 0);
  auto prep5 = [&](int c) {  // u1 = u0 + inc, or u0 + h b1 v0 for a one-stage method
    for (int p = 0; p < 2; p++) {
      const T* y0 = u0.col(p, c);
      const T* w = S > 1 ? inc.col(p, c) : v0.col(p, c);
      const int64_t ws = S > 1 ? L : v0.stride;
      T* y = u1.col(p, c);
      for (int j = 0; j < n; j++) {
        V<T> d = load(w + j * ws);
        store(y + j * u1.stride, load(y0 + j * s0) + (S > 1 ? d : b[0] * d));
      }
      for (int t = 0; t < nt; t++) {  // du1 = du0 + dinc, or du0 + h b1 dv0 + dh b1 v0
        const T* dy0 = ts->du0[t].col(p, c);
        T* dy = ts->du1[t].col(p, c);
        for (int j = 0; j < n; j++) {
          V<T> dd = S > 1 ? load(dinc[t].col(p, c) + j * L)
                          : b[0] * load(ts->dv0[t].col(p, c) + j * L) + db[t][0] * load(w + j * ws);
          store(dy + j * L, load(dy0 + j * L) + dd);
        }
      }
    }
  };
  // The final sweep's forces are the velocity v1: accumulated in v1 itself where its layout
  // allows (fold layout), else copied there column by column.
  const Field<T>* direct = v1.stride == L && reinterpret_cast<uintptr_t>(v1.base) % 64 == 0 ? &v1 : nullptr;
  V<T> eacc = {};  // emb: the sum of squares of the weighted estimate
  auto fin5 = [&](int c, V<T>* Fx, V<T>* Fy) {
    for (int t = 0; t < nt; t++)
      for (int p = 0; p < 2; p++) {
        const V<T>* d = tw[3].col(t, c, p, n);
        for (int j = 0; j < n; j++) store(ts->dv1[t].at(p, c, j), d[j]);
      }
    if (emb) {  // est = (h/6) (k4 - f(u1)), column by column
      const V<T> w6 = b[S - 1], rt = splat<T>(emb->rtol), at = splat<T>(emb->atol);
      const V<T>* F1[2] = {Fx, Fy};
      V<T> sum = eacc;
      for (int p = 0; p < 2; p++) {
        const T *x0 = u0.col(p, c), *x1 = u1.col(p, c), *k4 = last.col(p, c);
        for (int j = 0; j < n; j++) {
          V<T> a0 = load(x0 + j * s0), a1 = load(x1 + j * u1.stride);
          V<T> est = w6 * (load(k4 + j * L) - F1[p][j]);
          V<T> b0 = vabs(a0), b1 = vabs(a1);
          V<T> q = est / (at + rt * (b0 > b1 ? b0 : b1));
          sum += q * q;
        }
      }
      eacc = sum;
    }
    if (direct) return;  // already there
    T *px = v1.col(0, c), *py = v1.col(1, c);
    for (int j = 0; j < n; j++) store(px + j * v1.stride, Fx[j]), store(py + j * v1.stride, Fy[j]);
  };
  out.cross.reset();
  Full<T> full;
  full.criterion = criterion, full.u0 = &u0, full.thr = thr.v, full.thr_scale = thr.scale, full.cross = &out.cross;
  Field<const T> u1c{u1.base, u1.stride, u1.pstride, n};
  Sweep<T, true, FOLD, decltype(prep5), decltype(fin5), NT> s5{G, u1c, k, vs, walls, &full, F + 12 * n, prep5, fin5};
  Sweep<T, false, FOLD, decltype(prep2), decltype(fin2), NT> s2{G, c2, k, vs, walls, nullptr, F, prep2, fin2};
  Sweep<T, false, FOLD, decltype(none), decltype(fin3), NT> s3{G, c3, k, vs, walls, nullptr, F + 4 * n, none, fin3};
  Sweep<T, false, FOLD, decltype(none), decltype(fin4), NT> s4{G, c4, k, vs, walls, nullptr, F + 8 * n, none, fin4};
  s5.direct = direct;
  if constexpr (TAN) s2.tan = &tw[0], s3.tan = &tw[1], s4.tan = &tw[2], s5.tan = &tw[3];
  const int lag = S - 1;  // the final evaluation trails the first stage sweep by S - 1 columns
  for (int tau = 0; tau <= C + lag; tau++) {
    if (S > 1 && tau <= C) s2.advance(tau);
    if (S > 2 && tau >= 1 && tau - 1 <= C) s3.advance(tau - 1);
    if (S > 3 && tau >= 2 && tau - 2 <= C) s4.advance(tau - 2);
    if (tau >= lag) s5.advance(tau - lag);
  }
  if (emb) out.err = std::sqrt(hsum<T>(eacc) / T(2 * emb->n_particles));
  out.sig_l = full.sig_l, out.sig_r = full.sig_r, out.energy = full.energy;
  if constexpr (TAN) {
    for (int t = 0; t < nt; t++) ts->dsig_l[t] = tw[3].dsig_l[t], ts->dsig_r[t] = tw[3].dsig_r[t], ts->denergy[t] = tw[3].denergy[t];
  }
  // A non-finite position anywhere makes its springs', hence the whole energy, non-finite.
  auto flag = !(vabs(full.energy) <= T(1e300));
  for (int l = 0; l < L; l++) out.nonfinite[l] = FOLD ? any_lane(flag) : flag[l] != 0;
}

// One s-stage RKC2 step of one group (jaxfrac/methods/integrators.py::RKC, its table row `row`:
// row[0] = mu~_1, row[5 j ..] = (1 - mu_j - nu_j, mu_j, nu_j, mu~_j, gamma~_j) for j = 2..s):
//   Y_1 = u0 + mu~_1 h v0,
//   Y_j = (1 - mu_j - nu_j) u0 + mu_j Y_{j-1} + nu_j Y_{j-2} + mu~_j h f(Y_{j-1}) + gamma~_j h v0,
// u1 = Y_s, then the full evaluation at u1 (velocity, stress, energy, threshold crossings
// relative to u0) and the RKC error estimate 0.8 (u0 - u1) + 0.4 h (v0 + v1) in the RMS norm
// over the 2 n_particles components with weights atol + rtol max(|u0|, |u1|) (returned).
// The s - 1 stage sweeps and the final one run as a wavefront, like step_group's: at time tau
// the sweep of stage j advances column tau - (j - 2) (it needs Y_{j-1} one column ahead of
// what it finalizes), the final one column tau - (s - 1). Y_1 .. Y_{s-1} live in rings of RING
// columns (only a few columns of each are live at once: they stay in L1), Y_0 is u0, Y_s is u1.
template <class T, bool FOLD = true, int NT = 0>
T rkc_step_group(const Geo& G, const Field<const T>& u0, const Field<const T>& v0, const Field<const T>& k,
                 const Field<T>& u1, const Field<T>& v1, T h, int stages, const T* row, T rtol, T atol,
                 int n_particles, V<T> vs, Thr<T> thr, int walls, Crit criterion, GroupOut<T>& out,
                 TanStep<T>* ts = nullptr) {
  constexpr bool TAN = NT > 0;
  constexpr int nt = NT;
  const int C = G.C, n = G.n;
  const int64_t rplane = int64_t(RING) * n * L;
  T* buf = scratch<T, 3>(size_t(2) * rplane * std::max(stages - 1, 1) * (1 + nt));
  // Y_j's field: u0 for j = 0, u1 for j = s; in between a ring of RING columns each (Y_j's
  // column c is last read two wavefront steps after it is written, by stage j + 2). TAN: the
  // tangents dY_j[t] likewise (du0, du1 at the ends).
  auto ring = [&](int j, int t) {  // t = -1: the primal
    return Field<T>{buf + size_t(2) * rplane * ((t + 1) * std::max(stages - 1, 1) + (j - 1)), L, rplane, n, RING};
  };
  using Tan = std::array<Field<const T>, NTMAX>;
  std::vector<Field<T>> Y(stages + 1);
  std::vector<std::array<Field<T>, NTMAX>> dY(TAN ? stages + 1 : 0);  // TAN only: no allocation otherwise
  for (int j = 0; j <= stages; j++) {
    Y[j] = j == 0 ? Field<T>{const_cast<T*>(u0.base), u0.stride, u0.pstride, n}
           : j == stages ? Field<T>{u1.base, u1.stride, u1.pstride, n}
                         : ring(j, -1);
    for (int t = 0; t < nt; t++) {
      const Field<const T>& d0 = ts->du0[t];
      dY[j][t] = j == 0 ? Field<T>{const_cast<T*>(d0.base), d0.stride, d0.pstride, n} : j == stages ? ts->du1[t] : ring(j, t);
    }
  }
  std::vector<Field<const T>> Yc(stages + 1);
  std::vector<Tan> dYc(TAN ? stages + 1 : 0);
  for (int j = 0; j <= stages; j++) {
    Yc[j] = as_const(Y[j]);
    for (int t = 0; t < nt; t++) dYc[j][t] = as_const(dY[j][t]);
  }
  const V<T> m1 = splat<T>(row[0] * h);
  struct Stage {
    V<T> c0, mu, nu, mut, gat;
  };
  struct DStage {  // TAN: mu~ dh, gamma~ dh, mu~_1 dh per direction
    V<T> dmut[NTMAX], dgat[NTMAX], dm1[NTMAX];
  };
  std::vector<Stage> coef(stages + 1);
  std::vector<DStage> dcoef(TAN ? stages + 1 : 0);
  for (int j = 2; j <= stages; j++) {
    const T* c5 = row + RKC_TABLE_COLS * j;
    coef[j] = Stage{splat<T>(c5[0]), splat<T>(c5[1]), splat<T>(c5[2]), splat<T>(c5[3] * h), splat<T>(c5[4] * h)};
    for (int t = 0; t < nt; t++)
      dcoef[j].dmut[t] = splat<T>(c5[3] * ts->dh[t]), dcoef[j].dgat[t] = splat<T>(c5[4] * ts->dh[t]),
      dcoef[j].dm1[t] = splat<T>(row[0] * ts->dh[t]);
  }
  // stage j's sweep: prep (stage 2 only) writes Y_1 = u0 + mu~_1 h v0; fin writes Y_j
  struct Prep {
    const Field<const T>* u0; const Field<const T>* v0; Field<T> y1; V<T> m1; int n; bool first;
    const TanStep<T>* ts; const std::array<Field<T>, NTMAX>* dy1; const DStage* cf;
    void operator()(int c) const {
      if (!first) return;
      const V<T> m = m1;
      for (int p = 0; p < 2; p++) {
        const T *a0 = u0->col(p, c), *f0 = v0->col(p, c);
        T* d = y1.col(p, c);
        for (int j = 0; j < n; j++) store(d + j * L, load(a0 + j * L) + m * load(f0 + j * L));
        if constexpr (TAN) {  // dY_1 = du0 + mu~_1 (h dv0 + dh v0)
          for (int t = 0; t < NT; t++) {
            const T *da0 = ts->du0[t].col(p, c), *df0 = ts->dv0[t].col(p, c);
            T* dd = (*dy1)[t].col(p, c);
            const V<T> dm = cf->dm1[t];
            if (ts->dh[t] == T(0))  // a step whose size is held fixed: the dh terms are zeros
              for (int j = 0; j < n; j++) store(dd + j * L, load(da0 + j * L) + m * load(df0 + j * L));
            else
              for (int j = 0; j < n; j++)
                store(dd + j * L, load(da0 + j * L) + (m * load(df0 + j * L) + dm * load(f0 + j * L)));
          }
        }
      }
    }
  };
  struct Fin {
    const Field<const T>* u0; const Field<const T>* v0; const Field<const T>* p1; const Field<const T>* p2;
    Field<T> dst; const Stage* cf; int n;
    const TanStep<T>* ts; const Tan* dp1; const Tan* dp2; const std::array<Field<T>, NTMAX>* ddst; const TanSweep<T>* tw;
    const DStage* dcf;
    void operator()(int c, V<T>* Fx, V<T>* Fy) const {
      // locals: a store of vectors could alias the coefficients and fields seen through pointers
      const V<T> c0 = cf->c0, mu = cf->mu, nu = cf->nu, mut = cf->mut, gat = cf->gat;
      V<T>* Fp[2] = {Fx, Fy};
      for (int p = 0; p < 2; p++) {
        const T *a0 = u0->col(p, c), *a1 = p1->col(p, c), *a2 = p2->col(p, c), *f0 = v0->col(p, c);
        T* d = dst.col(p, c);
        for (int j = 0; j < n; j++)
          store(d + j * L, c0 * load(a0 + j * L) + mu * load(a1 + j * L) + nu * load(a2 + j * L) + mut * Fp[p][j] +
                               gat * load(f0 + j * L));
        if constexpr (TAN) {  // dY_j = c0 du0 + mu dY_{j-1} + nu dY_{j-2} + mu~ (h dF + dh F) + gamma~ (h dv0 + dh v0)
          for (int t = 0; t < NT; t++) {
            const T *da0 = ts->du0[t].col(p, c), *da1 = (*dp1)[t].col(p, c), *da2 = (*dp2)[t].col(p, c);
            const T* df0 = ts->dv0[t].col(p, c);
            const V<T>* dF = tw->col(t, c, p, n);
            T* dd = (*ddst)[t].col(p, c);
            const V<T> dmut = dcf->dmut[t], dgat = dcf->dgat[t];
            if (ts->dh[t] == T(0))  // the dh terms are zeros (the same sums without them)
              for (int j = 0; j < n; j++)
                store(dd + j * L, c0 * load(da0 + j * L) + mu * load(da1 + j * L) + nu * load(da2 + j * L) +
                                      mut * dF[j] + gat * load(df0 + j * L));
            else
              for (int j = 0; j < n; j++)
                store(dd + j * L, c0 * load(da0 + j * L) + mu * load(da1 + j * L) + nu * load(da2 + j * L) +
                                      (mut * dF[j] + dmut * Fp[p][j]) + (gat * load(df0 + j * L) + dgat * load(f0 + j * L)));
          }
        }
      }
    }
  };
  using StageSweep = Sweep<T, false, FOLD, Prep, Fin, NT>;
  std::vector<Prep> preps(stages + 1);
  std::vector<Fin> fins(stages + 1);
  std::vector<TanSweep<T>> tws(TAN ? stages + 1 : 0);
  std::vector<StageSweep> sweeps;
  sweeps.reserve(stages + 1);
  V<T>* F = rolling<T>(stages + 1, n);
  V<T>* dF = TAN ? tan_rolling<T>(nt * (stages + 1), n) : nullptr;
  auto tan_of = [&](int i, int j) -> TanSweep<T>* {  // the tangent directions of sweep i (at Y_j)
    if constexpr (TAN) {
      TanSweep<T>& tw = tws[i];
      tw.nt = nt, tw.dpos = dYc[j].data(), tw.dk = ts->dk, tw.dk_zero = ts->dk_zero, tw.dF = dF + size_t(4) * n * nt * i;
      for (int t = 0; t < nt; t++) tw.dvs[t] = ts->dvs[t];
      return &tw;
    }
    return nullptr;
  };
  auto at_ = [](auto& vec, int j) { return vec.empty() ? nullptr : &vec[j]; };
  for (int j = 2; j <= stages; j++) {
    TanSweep<T>* tw = tan_of(j - 2, j - 1);
    preps[j] = Prep{&u0, &v0, Y[1], m1, n, j == 2, ts, at_(dY, 1), at_(dcoef, 2)};
    fins[j] = Fin{&u0, &v0, &Yc[j - 1], &Yc[j - 2], Y[j], &coef[j], n, ts, at_(dYc, j - 1), at_(dYc, j - 2), at_(dY, j), tw,
                  at_(dcoef, j)};
    sweeps.push_back(StageSweep{G, Yc[j - 1], k, vs, walls, nullptr, F + size_t(4) * n * (j - 2), preps[j], fins[j]});
    if constexpr (TAN) sweeps.back().tan = tw;
  }
  // the final evaluation at u1, with the error estimate of each column as it completes
  out.cross.reset();
  Full<T> full;
  full.criterion = criterion, full.u0 = &u0, full.thr = thr.v, full.thr_scale = thr.scale, full.cross = &out.cross;
  const Field<T>* direct = v1.stride == L && reinterpret_cast<uintptr_t>(v1.base) % 64 == 0 ? &v1 : nullptr;
  V<T> acc = {};
  const V<T> rt = splat<T>(rtol), at = splat<T>(atol), hv = splat<T>(T(0.4) * h);
  auto none = [](int) {};
  TanSweep<T>* twl = tan_of(stages, stages);
  auto fin_last = [&](int c, V<T>* Fx, V<T>* Fy) {
    if (!direct)
      for (int j = 0; j < n; j++) store(v1.at(0, c, j), Fx[j]), store(v1.at(1, c, j), Fy[j]);
    if constexpr (TAN) {
      for (int t = 0; t < nt; t++)
        for (int p = 0; p < 2; p++) {
          const V<T>* d = twl->col(t, c, p, n);
          for (int j = 0; j < n; j++) store(ts->dv1[t].at(p, c, j), d[j]);
        }
    }
    V<T> sum = acc;
    for (int p = 0; p < 2; p++) {
      const T *x0 = u0.col(p, c), *x1 = u1.col(p, c), *f0 = v0.col(p, c), *f1 = v1.col(p, c);
      for (int j = 0; j < n; j++) {
        V<T> a0 = load(x0 + j * L), a1 = load(x1 + j * L);
        V<T> est = T(0.8) * (a0 - a1) + hv * (load(f0 + j * L) + load(f1 + j * L));
        V<T> b0 = vabs(a0), b1 = vabs(a1);
        V<T> q = est / (at + rt * (b0 > b1 ? b0 : b1));
        sum += q * q;
      }
    }
    acc = sum;
  };
  Sweep<T, true, FOLD, decltype(none), decltype(fin_last), NT> last{G, Yc[stages], k, vs, walls, &full,
                                                                    F + size_t(4) * n * stages, none, fin_last};
  last.direct = direct;
  if constexpr (TAN) last.tan = twl;
  const int S = int(sweeps.size());  // stage sweeps: stage j = 2 + i
  for (int tau = 0; tau <= C + S; tau++) {
    for (int i = 0; i < S; i++)
      if (tau - i >= 0 && tau - i <= C) sweeps[i].advance(tau - i);
    if (tau - S >= 0) last.advance(tau - S);
  }
  out.sig_l = full.sig_l, out.sig_r = full.sig_r, out.energy = full.energy;
  if constexpr (TAN) {
    for (int t = 0; t < nt; t++) ts->dsig_l[t] = twl->dsig_l[t], ts->dsig_r[t] = twl->dsig_r[t], ts->denergy[t] = twl->denergy[t];
  }
  auto flag = !(vabs(full.energy) <= T(1e300));
  for (int l = 0; l < L; l++) out.nonfinite[l] = FOLD ? any_lane(flag) : flag[l] != 0;
  return std::sqrt(hsum<T>(acc) / T(2 * n_particles));
}

// Full evaluation of one group: velocity, s of every spring (unused entries 0), stress, energy.
template <class T, bool FOLD = false>
void eval_group(const Geo& G, const Field<const T>& u, const Field<const T>& k, const Field<T>& v,
                const Field<T>& s, V<T> vs, int walls, Crit criterion, GroupOut<T>& out) {
  for (int p = 0; p < 3; p++)
    for (int c = 0; c < G.C; c++)
      for (int j = 0; j < G.n; j++) store(s.at(p, c, j), V<T>{});
  Full<T> full;
  full.criterion = criterion, full.s_out = &s;
  auto none = [](int) {};
  auto write_v = [&](int c, V<T>* Fx, V<T>* Fy) {
    for (int j = 0; j < G.n; j++) store(v.at(0, c, j), Fx[j]), store(v.at(1, c, j), Fy[j]);
  };
  auto sw = make_sweep<T, true, FOLD>(G, u, k, vs, walls, &full, rolling<T>(1, G.n), none, write_v);
  for (int c = 0; c <= G.C; c++) sw.advance(c);
  out.sig_l = full.sig_l, out.sig_r = full.sig_r, out.energy = full.energy;
}

// ---------------------------------------------------------------------------------------
// Tangents outside the steps (fold layout): a single sweep, the evaluation after a cut, one spring's s.
// One sweep over all columns at pos (tangents dpos), with the tangent results copied to ts.
template <class T, int NT, bool FULL, class Prep, class Fin>
void tan_sweep(const Geo& G, const Field<const T>& pos, const Field<const T>* dpos, const Field<const T>& k,
               TanStep<T>& ts, V<T> vs, int walls, Full<T>* full, Prep& prep, Fin& fin, TanSweep<T>& tw) {
  tw = TanSweep<T>{};
  tw.nt = NT, tw.dpos = dpos, tw.dk = ts.dk, tw.dk_zero = ts.dk_zero, tw.dF = tan_rolling<T>(NT, G.n);
  for (int t = 0; t < NT; t++) tw.dvs[t] = ts.dvs[t];
  Sweep<T, FULL, true, Prep, Fin, NT> sw{G, pos, k, vs, walls, full, rolling<T>(1, G.n), prep, fin};
  sw.tan = &tw;
  for (int c = 0; c <= G.C; c++) sw.advance(c);
  if constexpr (FULL) {
    for (int t = 0; t < NT; t++) ts.dsig_l[t] = tw.dsig_l[t], ts.dsig_r[t] = tw.dsig_r[t], ts.denergy[t] = tw.denergy[t];
  }
}

// A whole field (planes, C, n) of the fold layout in a scratch buffer.
template <class T>
Field<T> whole(T* base, int C, int n) {
  return Field<T>{base, L, int64_t(C) * n * L, n};
}



// eval_group (fold layout) with tangents: the velocity at u and its tangent (du from ts.du0,
// into ts.dv1), the stresses and the energy with theirs.
template <class T, int NT>
void tan_eval_group(const Geo& G, const Field<const T>& u, const Field<const T>& k, const Field<T>& v, V<T> vs,
                    int walls, Crit criterion, GroupOut<T>& out, TanStep<T>& ts) {
  const int n = G.n, nt = NT;
  Full<T> full;
  full.criterion = criterion;
  TanSweep<T> tw;
  auto none = [](int) {};
  auto fin = [&](int c, V<T>* Fx, V<T>* Fy) {
    for (int j = 0; j < n; j++) store(v.at(0, c, j), Fx[j]), store(v.at(1, c, j), Fy[j]);
    for (int t = 0; t < nt; t++)
      for (int p = 0; p < 2; p++)
        for (int j = 0; j < n; j++) store(ts.dv1[t].at(p, c, j), tw.col(t, c, p, n)[j]);
  };
  tan_sweep<T, NT, true>(G, u, ts.du0, k, ts, vs, walls, &full, none, fin, tw);
  out.sig_l = full.sig_l, out.sig_r = full.sig_r, out.energy = full.energy;
}

// The criterion quantity of one spring (grid index p over (3, C, ng), fold layout) at u, and its
// tangent for tangent positions du and constants dk: ds = dk (l - 1) + k dl (force), or
// c (dk (l - 1) |l - 1| + 2 k |l - 1| dl) (energy), dl = (d . dd) / l.
template <class T>
T quantity_tangent(const Geo& G, const Field<const T>& u, const Field<const T>& k, const Field<const T>& du,
                   const Field<const T>& dk, int64_t p, Crit criterion) {
  constexpr bool FOLD = true;
  const int n = G.n;
  const int f = int(p / (int64_t(G.C) * G.ng)), c = int((p / G.ng) % G.C), jg = int(p % G.ng), j = jg % n, l = jg / n;
  V<T> dx, dy, ddx, ddy;
  spring_vector<T, FOLD>(G, u, f, c, j, dx, dy);
  if (f == 0) {
    ddx = row_above<T, FOLD>(du.col(0, c), du.stride, j, n) - load(du.at(0, c, j));
    ddy = row_above<T, FOLD>(du.col(1, c), du.stride, j, n) - load(du.at(1, c, j));
  } else {
    int o = G.odd(c), e = G.even(c);
    ddx = (f == 1 ? load(du.at(0, e, j)) : row_above<T, FOLD>(du.col(0, e), du.stride, j, n)) - load(du.at(0, o, j));
    ddy = (f == 1 ? load(du.at(1, e, j)) : row_above<T, FOLD>(du.col(1, e), du.stride, j, n)) - load(du.at(1, o, j));
  }
  const T q = dx[l] * dx[l] + dy[l] * dy[l], len = std::sqrt(q), st = len - T(1);
  const T kk = k.at(f, c, j)[l], dkk = dk.at(f, c, j)[l];
  const T dl = (dx[l] * ddx[l] + dy[l] * ddy[l]) / len;
  if (criterion.kind == FORCE) return dkk * st + kk * dl;
  return T(criterion.coef) * (dkk * st * std::abs(st) + T(2) * kk * std::abs(st) * dl);
}


template <class T>
struct Dims {
  int C, n;
  int64_t B;
  int groups;
};

template <class P, class T>
Field<P> batch_field(P* p, const Dims<T>& d, int g) {
  return Field<P>{p + int64_t(g) * L, d.B, int64_t(d.C) * d.n * d.B, d.n};
}

template <class T>
void copy_group(const Field<const T>& src, const Field<T>& dst, int planes, const Geo& G) {
  for (int p = 0; p < planes; p++)
    for (int c = 0; c < G.C; c++)
      for (int j = 0; j < G.n; j++) store(dst.at(p, c, j), load(src.at(p, c, j)));
}

inline bool group_active(const int32_t* active, int g) {
  for (int l = 0; l < L; l++)
    if (active[g * L + l]) return true;
  return false;
}

// ---------------------------------------------------------------------------------------
// The engine: whole runs in C. Each group of L lanes loops on its own through the five phases
// of jaxfrac/engine/loop.py::step_lanes (GroupRun below): advance (the trial step), locate (the
// redo for lanes whose springs crossed the threshold, snapshot landing, the clock), cut (with
// events, the dual forest and the disconnection test), observe (the observables, curve and
// snapshots) and stop (the stop rules). It mirrors step_lanes operation for operation (tests
// compare the two).

template <class T>
struct Engine {
  Geo G;
  int64_t B;
  int P, M, S, X, depth, n_faces;
  int solver, walls;
  Crit criterion;
  T H0, W0, record_every, energy_tol;
  T *u, *v, *k, *fs, *curve, *breaks, *snap_u, *snap_at;
  int32_t *is, *parent, *rank, *break_spring;
  bool *snap_alive, *snap_taken;
  const T *par, *snap_target;
  const bool* snap_is_stress;
  const int32_t *grid_to_canon, *grid_faces;
  const T* method;  // METHOD_ROWS
  const T* rkc;     // RKC.table(): (rkc_stages + 1, rkc_stages + 1, RKC_TABLE_COLS)
  int rkc_stages, crossing, crossing_iters, n_particles;
  int max_steps;
  bool stop_on_finish;
  std::atomic<bool>* finished;
  // tangents (jaxfrac_run_tan): nt directions. du, dv (nt, samples, 2, C, n, L); dk (nt, samples,
  // 3, C, n, L); dfs (nt, NF, samples); dpar (nt, NP, samples); dcurve (nt, NC, P, samples);
  // dbreaks (nt, NB, M, samples)
  int nt = 0;
  T *du = nullptr, *dv = nullptr, *dk = nullptr, *dfs = nullptr, *dcurve = nullptr, *dbreaks = nullptr;
  const T* dpar = nullptr;
  // the threshold multipliers (samples, 3, C, n, L) in k's layout, or null (every multiplier 1)
  const T* thr_scale = nullptr;
};

// The dual forest (union by rank; the walls are disconnected when the TOP and BOTTOM outer faces,
// n_faces and n_faces + 1, share a root). The rule is code in both engines, stated once: the
// docstring of jaxfrac/physics/connectivity.py (and its union and find).
template <class T>
int32_t uf_find(const int32_t* parent, int64_t B, int64_t lane, int32_t x) {
  while (parent[x * B + lane] != x) x = parent[x * B + lane];
  return x;
}

template <class T>
void uf_union(int32_t* parent, int32_t* rank, int64_t B, int64_t lane, int32_t a, int32_t b) {
  int32_t ra = uf_find<T>(parent, B, lane, a), rb = uf_find<T>(parent, B, lane, b);
  if (ra == rb) return;
  bool swap = rank[ra * B + lane] < rank[rb * B + lane];
  int32_t hi = swap ? rb : ra, lo = swap ? ra : rb;
  parent[lo * B + lane] = hi;
  if (rank[hi * B + lane] == rank[lo * B + lane]) rank[hi * B + lane] += 1;
}

// One group's run (group g: one sample spread over the lanes, the fold layout, each sample's
// arrays one contiguous block (planes, C, n, L)), one step at a time as the five phases of
// jaxfrac/engine/loop.py::step_lanes, with the same names and in the same order: advance ->
// locate -> cut -> observe -> stop (run_group below loops on them). The members are the run's
// views of its state and its parameters (set once), and the step's results, which each phase
// writes for the next (loop.py's Trial, Step, Cuts, Observed). Written for NS samples per
// group (slot s) so that the bookkeeping reads like step_lanes; the fold layout has NS = 1.
// NT > 0: the same run with NT tangent directions carried beside the state (forward mode, the
// pathwise derivative: which springs are cut, in which order, and an adaptive method's step
// sizes are held fixed; the crossing times are differentiated through the crossing rule). The
// primal operations are exactly those of the run without tangents.
template <class T, int NT>
struct GroupRun {
  static constexpr bool FOLD = true;
  static constexpr int NS = 1;
  static_assert(NS == 1, "the step below advances one sample per group");
  static constexpr bool TAN = NT > 0;
  static constexpr int nt = NT;
  const Engine<T>& E;
  const int g;
  const Geo& G;
  const int C, n, ng;
  const int64_t Bs, cn, plane, G3;
  const bool adaptive;
  const Field<T> state_u, state_v, kf;
  const Field<const T> kc;
  // Ping-pong buffers: the state arrays and a compact scratch copy.
  Field<T> su, sv, pv /* post-cut velocity */, s_pre, vtmp;
  Field<T> cur_u, cur_v, nxt_u, nxt_v;
  T dt[NS], vs_[NS], thr_[NS];
  V<T> vs = {};
  Thr<T> thr;  // the lanes' threshold and (tsf, if the run has them) the springs' multipliers
  Field<const T> tsf;
  // ---- tangents: the state's (ping-pong like the state), the parameters', the scalars'
  Field<T> dstate_u[NTMAX], dstate_v[NTMAX], dkf[NTMAX], dsu[NTMAX], dsv[NTMAX], dpv[NTMAX];
  Field<T> dcur_u[NTMAX], dcur_v[NTMAX], dnxt_u[NTMAX], dnxt_v[NTMAX];
  Field<const T> dkc[NTMAX];
  bool dk_zero[NTMAX] = {};
  T ddt[NTMAX] = {}, dvs_[NTMAX] = {}, dthr[NTMAX] = {};
  bool running_at_entry[NS];
  // advance (loop.py::Trial): the trial step from (u0, v0), its measurements (out, with their
  // tangents tout), acceptance and the next step
  bool running[NS], any_running;
  T h_try[NS], h_next[NS];
  Field<const T> u0, v0;
  GroupOut<T> out;
  TanStep<T> tout;
  T dh_try[NTMAX];  // the step's tangent: dt for a fixed step, none for an adaptive one
  int evals[NS];
  bool accepted[NS];
  // locate (loop.py::Step): where the step ends, its tangent, and the clock after it
  bool crossed[NS], any_crossed;
  int64_t target[NS];
  T h[NS], dh[NTMAX];
  T t_old[NS], eps_old[NS], t_part[NS], t_new[NS], eps_new[NS];
  int32_t n_full[NS], n_redo[NS];
  T dt_old[NTMAX], deps_old[NTMAX], dt_part[NTMAX], dt_new[NTMAX], deps_new[NTMAX];
  // cut (loop.py::Cuts): at the step's end u1; the state after the cuts, what they released
  Field<const T> u1;
  bool disc[NS], overflow[NS], too_many[NS];
  T released[NS], sig_post_l[NS], sig_post_r[NS], energy_post[NS], mean_pre[NS];
  // tangents (one sample): of the mean stress before the cuts, the stresses and energy after
  // them, the energy released
  T dmean_pre[NTMAX], dsig_post_l[NTMAX], dsig_post_r[NTMAX], denergy_post[NTMAX], dreleased[NTMAX];
  // observe (loop.py::Observed): what the stop rules read besides the above
  T excess[NS];
  bool curve_full[NS];

  GroupRun(const Engine<T>& E_, int g_)
      : E(E_), g(g_), G(E_.G), C(G.C), n(G.n), ng(G.ng), Bs(E_.B), cn(int64_t(C) * n), plane(cn * L),
        G3(3 * int64_t(C) * ng), adaptive(SOLVER_ADAPTIVE[E_.solver]), state_u{E.u + g * 2 * plane, L, plane, n},
        state_v{E.v + g * 2 * plane, L, plane, n}, kf{E.k + g * 3 * plane, L, plane, n}, kc{kf.base, L, plane, n} {
    T* buf = scratch<T, 1>(size_t(4 + 2 + 3) * plane);
    T* buf2 = scratch<T, 2>(size_t(4) * plane);
    su = Field<T>{buf, L, plane, n}, sv = Field<T>{buf + 2 * plane, L, plane, n};
    pv = Field<T>{buf + 4 * plane, L, plane, n};
    s_pre = Field<T>{buf + 6 * plane, L, plane, n};
    vtmp = Field<T>{buf2, L, plane, n};
    cur_u = state_u, cur_v = state_v, nxt_u = su, nxt_v = sv;
    for (int s = 0; s < NS; s++) dt[s] = par(P_DT, s), vs_[s] = par(P_VS, s), thr_[s] = par(P_THR, s);
    for (int l = 0; l < L; l++) vs[l] = vs_[FOLD ? 0 : l], thr.v[l] = thr_[FOLD ? 0 : l];
    if (E.thr_scale) tsf = Field<const T>{E.thr_scale + g * 3 * plane, L, plane, n}, thr.scale = &tsf;
    if constexpr (TAN) {
      T* tb = scratch<T, 6>(size_t(6) * NTMAX * plane);
      for (int t = 0; t < nt; t++) {
        dstate_u[t] = Field<T>{E.du + (int64_t(t) * Bs + g) * 2 * plane, L, plane, n};
        dstate_v[t] = Field<T>{E.dv + (int64_t(t) * Bs + g) * 2 * plane, L, plane, n};
        dkf[t] = Field<T>{E.dk + (int64_t(t) * Bs + g) * 3 * plane, L, plane, n};
        dkc[t] = Field<const T>{dkf[t].base, L, plane, n};
        dk_zero[t] = all_zero<T>(dkc[t], 3, C, n);
        dsu[t] = whole<T>(tb + size_t(6 * t) * plane, C, n), dsv[t] = whole<T>(tb + size_t(6 * t + 2) * plane, C, n);
        dpv[t] = whole<T>(tb + size_t(6 * t + 4) * plane, C, n);
        dcur_u[t] = dstate_u[t], dcur_v[t] = dstate_v[t], dnxt_u[t] = dsu[t], dnxt_v[t] = dsv[t];
        ddt[t] = dpar(t, P_DT), dvs_[t] = dpar(t, P_VS), dthr[t] = dpar(t, P_THR);
      }
    }
    for (int s = 0; s < NS; s++) running_at_entry[s] = is(I_STATUS, s) == RUNNING;
  }

  // The group's rows of the engine's arrays, and their tangents.
  T& fs(int row, int s) const { return E.fs[row * Bs + g * NS + s]; }
  int32_t& is(int row, int s) const { return E.is[row * Bs + g * NS + s]; }
  T par(int row, int s) const { return E.par[row * Bs + g * NS + s]; }
  T& dfs(int t, int row) const { return E.dfs[(int64_t(t) * NF + row) * Bs + g]; }
  T dpar(int t, int row) const { return E.dpar[(int64_t(t) * NP + row) * Bs + g]; }
  T& dcurve(int t, int row, int i) const { return E.dcurve[((int64_t(t) * NC + row) * E.P + i) * Bs + g]; }
  T& dbreaks(int t, int row, int i) const { return E.dbreaks[((int64_t(t) * NB + row) * E.M + i) * Bs + g]; }
  // element (f, c, j) of sample s (j a row of the lattice) in a field of this group
  T& elem(const Field<T>& fld, int f, int c, int j, int) const { return fld.at(f, c, j % n)[j / n]; }
  V<T> lanes_of(const T* per_sample) const {
    V<T> v = {};
    for (int l = 0; l < L; l++) v[l] = per_sample[FOLD ? 0 : l];
    return v;
  }
  // RKC (jaxfrac/methods/integrators.py::RKC.stages_for): the fewest stages whose stability interval covers
  // margin h rho, h first shortened to h_max and to what the largest covers
  T limit(int st) const { return E.rkc[(size_t(st) * (E.rkc_stages + 1)) * RKC_TABLE_COLS + 2]; }
  // a hybrid RKC's step is RK4(3) where margin h rho lies within RK4's interval (rk4_limit > 0)
  bool uses_rk4(T hh) const {
    return (E.method[M_MARGIN] * hh) * fs(F_RHO, 0) <= E.method[M_RK4_LIMIT] && E.method[M_RK4_LIMIT] > T(0);
  }
  int stages_for(T& hh, T rho) const {
    const T margin = E.method[M_MARGIN];
    hh = std::min(std::min(hh, E.method[M_H_MAX]), limit(E.rkc_stages) / (margin * rho));
    const T need = (margin * hh) * rho;
    int st = 2;
    while (st < E.rkc_stages && limit(st) < need) st++;
    return st;
  }
  // the threshold of the spring with grid index p (3, C, ng): thr x its multiplier, if any;
  // and its tangent in direction t (the multipliers are constants)
  T scale_at(int64_t p) const {
    const int f = int(p / (int64_t(C) * ng)), c = int((p / ng) % C), jg = int(p % ng);
    return tsf.at(f, c, jg % n)[jg / n];
  }
  T thr_at(int64_t p) const { return thr.scale ? thr_[0] * scale_at(p) : thr_[0]; }
  T dthr_at(int t, int64_t p) const { return thr.scale ? dthr[t] * scale_at(p) : dthr[t]; }
  // s of the spring with grid index p (3, C, ng) at positions uu
  T quantity_at(const Field<const T>& uu, int64_t p) const {
    const int f = int(p / (int64_t(C) * ng)), c = int((p / ng) % C), jg = int(p % ng);
    return spring_quantity<T, FOLD>(G, uu, kc, f, c, jg % n, E.criterion)[jg / n];
  }
  // s of spring p at uu and its tangent in direction t (at duu)
  T dquantity(const Field<const T>& uu, const Field<T>& duu, int t, int64_t p) const {
    return quantity_tangent<T>(G, uu, kc, as_const(duu), dkc[t], p, E.criterion);
  }

  // One step of the method from (u0, v0) into (nxt_u, nxt_v); returns the evaluations it took.
  // TAN: with the tangents, dhh the step's tangent per direction, into tso (du1, dv1: dnxt)
  int solve(T hh, const T* dhh, GroupOut<T>& o, TanStep<T>& tso) {
    const T* row = nullptr;
    int stages = 0;
    if (adaptive) {
      const T h0 = hh;
      stages = stages_for(hh, fs(F_RHO, 0));
      row = E.rkc + size_t(stages) * (E.rkc_stages + 1) * RKC_TABLE_COLS;
      if (hh != h0) dhh = nullptr;  // shortened to a bound: a constant
    }
    // a hybrid's RK4(3) step (jaxfrac/methods/integrators.py::RKC.uses_rk4): RK4 with its estimate
    const bool rk4 = adaptive && uses_rk4(hh);
    const int solver = rk4 ? int(RK4) : E.solver, n_evals = rk4 ? SOLVER_STAGES[RK4] : stages;
    const Embedded<T> emb{E.method[M_RTOL], E.method[M_ATOL], E.n_particles};
    if constexpr (TAN) {
      tso.nt = nt;
      for (int t = 0; t < nt; t++) {
        tso.du0[t] = as_const(dcur_u[t]), tso.dv0[t] = as_const(dcur_v[t]), tso.dk[t] = dkc[t], tso.dk_zero[t] = dk_zero[t];
        tso.du1[t] = dnxt_u[t], tso.dv1[t] = dnxt_v[t], tso.dvs[t] = splat<T>(dvs_[t]), tso.dh[t] = dhh ? dhh[t] : T(0);
      }
      if (adaptive && !rk4) {
        o.err = rkc_step_group<T, FOLD, NT>(G, u0, v0, kc, nxt_u, nxt_v, hh, stages, row, E.method[M_RTOL],
                                              E.method[M_ATOL], E.n_particles, vs, thr, E.walls, E.criterion, o, &tso);
        return stages;
      }
      T hs[NS] = {hh};
      step_group<T, FOLD, NT>(G, u0, v0, kc, nxt_u, nxt_v, lanes_of(hs), vs, thr, solver, E.walls, E.criterion, o, &tso,
                              rk4 ? &emb : nullptr);
      return adaptive ? n_evals : SOLVER_STAGES[E.solver];
    }
    if (adaptive && !rk4) {
      o.err = rkc_step_group<T, FOLD>(G, u0, v0, kc, nxt_u, nxt_v, hh, stages, row,
                                      E.method[M_RTOL], E.method[M_ATOL], E.n_particles, vs, thr, E.walls, E.criterion, o);
      return stages;
    }
    T hs[NS] = {hh};
    step_group<T, FOLD>(G, u0, v0, kc, nxt_u, nxt_v, lanes_of(hs), vs, thr, solver, E.walls, E.criterion, o, nullptr,
                        rk4 ? &emb : nullptr);
    return adaptive ? n_evals : SOLVER_STAGES[E.solver];
  }
  // a redo's measurements at its end replace the trial's (its crossings are read separately)
  void adopt(const GroupOut<T>& r, const TanStep<T>& tr) {
    out.sig_l = r.sig_l, out.sig_r = r.sig_r, out.energy = r.energy;
    for (int l = 0; l < L; l++) out.nonfinite[l] = r.nonfinite[l];
    for (int t = 0; t < nt; t++) tout.dsig_l[t] = tr.dsig_l[t], tout.dsig_r[t] = tr.dsig_r[t], tout.denergy[t] = tr.denergy[t];
  }

  // ---- Phase 1, advance (jaxfrac/engine/loop.py::advance): the method's trial step from the
  // state; an adaptive method's error control accepts or rejects it and proposes the next step.
  // Returns false where no lane runs.
  bool advance() {
    any_running = false;
    for (int s = 0; s < NS; s++) {
      running[s] = is(I_STATUS, s) == RUNNING;
      any_running |= running[s];
      h_try[s] = running[s] ? dt[s] : T(0);
      if (adaptive && running[s]) h_try[s] = fs(F_H, s), stages_for(h_try[s], fs(F_RHO, s));
      h_next[s] = fs(F_H, s);
    }
    if (!any_running) return false;
    u0 = Field<const T>{cur_u.base, cur_u.stride, cur_u.pstride, n};
    v0 = Field<const T>{cur_v.base, cur_v.stride, cur_v.pstride, n};
    out = GroupOut<T>{};
    for (int t = 0; t < NTMAX; t++) dh_try[t] = T(0), dh[t] = T(0);
    for (int t = 0; t < nt; t++) dh_try[t] = adaptive ? T(0) : ddt[t], dh[t] = dh_try[t];
    for (int s = 0; s < NS; s++) evals[s] = 0;
    evals[0] = running[0] ? solve(h_try[0], dh_try, out, tout) : 0;
    for (int s = 0; s < NS; s++) {
      accepted[s] = running[s];
      if (adaptive && running[s]) {
        const bool finite = !out.nonfinite[s] && std::isfinite(out.err);
        accepted[s] = finite && out.err <= T(1);
        // the controller (jaxfrac/methods/integrators.py, RKC.step_factor): its constants are rows
        const T e = finite ? out.err : T(1);
        const T grow = std::pow(e, -E.method[uses_rk4(h_try[s]) ? M_RK4_ERROR_EXPONENT : M_ERROR_EXPONENT]);
        T fac = std::min(std::max(E.method[M_SAFETY] * grow, E.method[M_FACMIN]), E.method[M_FACMAX]);
        h_next[s] = h_try[s] * (finite ? fac : E.method[M_FACMIN]);
      }
    }
    return true;
  }

  // ---- Phase 2, locate (jaxfrac/engine/loop.py::locate): an accepted step that crossed the
  // threshold is redone to end at the crossing: the paper's one redo at the linear crossing
  // time, or redo steps (regula falsi, Illinois; locate_crossing) until the target's s is within
  // crossing_tol thr; an adaptive step that passes a pending snapshot target is landed on it
  // (land_on_snapshots); then the clock advances (clock).
  void locate() {
    any_crossed = false;
    for (int s = 0; s < NS; s++) {
      crossed[s] = accepted[s] && out.cross.count[s] > 0;
      any_crossed |= crossed[s];
      target[s] = out.cross.arg[s];
      h[s] = crossed[s] ? out.cross.frac[s] * h_try[s] : h_try[s];
    }
    if (TAN && crossed[0]) {  // frac = (thr - s0) / (s1 - s0) of the target, clipped to [0, 1]
      Field<const T> u1c = as_const(nxt_u);
      const int64_t a = target[0];
      const T s0 = quantity_at(u0, a), s1 = quantity_at(u1c, a), fr = (thr_at(a) - s0) / (s1 - s0);
      for (int t = 0; t < nt; t++) {
        const T ds0 = dquantity(u0, dcur_u[t], t, a), ds1 = dquantity(u1c, dnxt_u[t], t, a);
        const T dfr = fr > T(0) && fr < T(1) ? ((dthr_at(t, a) - ds0) - fr * (ds1 - ds0)) / (s1 - s0) : T(0);
        dh[t] = dfr * h_try[0] + out.cross.frac[0] * dh_try[t];
      }
    }
    if (any_crossed && E.crossing == X_LINEAR) {
      GroupOut<T> redo;
      TanStep<T> tredo;
      evals[0] += solve(h[0], dh, redo, tredo);
      adopt(redo, tredo);
    } else if (any_crossed) {
      locate_crossing();
    }
    if (adaptive && E.S > 0 && accepted[0] && !crossed[0]) land_on_snapshots();
    for (int s = 0; s < NS; s++) {
      if (adaptive && crossed[s]) h_next[s] = std::min(h_next[s], dt[s]);  // restart from at most dt
      if (running[s]) fs(F_H, s) = h_next[s], is(I_N_EVALS, s) += evals[s] + (crossed[s] ? 2 : 0);
    }
    clock();
  }

  // The located crossing, with its tangent. The rule is code in both engines, stated once: the
  // docstring of jaxfrac/engine/loop.py::_locate (regula falsi, Illinois, on g(h) = s_a(h) - thr;
  // a redo that finds another spring crossing first makes it the target, bracket [0, h]; thr
  // and the tolerance crossing_tol thr are the target's own, thr_at(a)).
  void locate_crossing() {
    Field<const T> u1c{nxt_u.base, nxt_u.stride, nxt_u.pstride, n};
    int64_t a = target[0];
    T thr0 = thr_at(a), tol = E.method[M_CROSSING_TOL] * thr0;
    T lo = 0, glo = quantity_at(u0, a) - thr0, hi = h_try[0], ghi = quantity_at(u1c, a) - thr0, hh = h_try[0];
    // and their tangents, per direction
    T dlo[NTMAX] = {}, dglo[NTMAX] = {}, dhi[NTMAX] = {}, dghi[NTMAX] = {}, dhh[NTMAX] = {};
    for (int t = 0; t < nt; t++) {
      dglo[t] = dquantity(u0, dcur_u[t], t, a) - dthr_at(t, a), dhi[t] = dh_try[t];
      dghi[t] = dquantity(u1c, dnxt_u[t], t, a) - dthr_at(t, a), dhh[t] = dh_try[t];
    }
    int side = 0;
    for (int it = 0; it < E.crossing_iters; it++) {
      const T raw = lo - glo * (hi - lo) / (ghi - glo), x = std::max(raw, lo);
      hh = std::min(x, hi);
      for (int t = 0; t < nt; t++) {
        const T dg = ghi - glo;
        const T draw = dlo[t] - (dglo[t] * (hi - lo) + glo * (dhi[t] - dlo[t])) / dg + glo * (hi - lo) * (dghi[t] - dglo[t]) / (dg * dg);
        dhh[t] = hi < x ? dhi[t] : raw < lo ? dlo[t] : draw;
      }
      GroupOut<T> r;
      TanStep<T> tr;
      evals[0] += solve(hh, dhh, r, tr);
      adopt(r, tr);
      const T g = quantity_at(u1c, a) - thr0;
      const bool sw = r.cross.count[0] > 0 && r.cross.arg[0] != a;
      if (sw) {
        a = r.cross.arg[0], thr0 = thr_at(a), tol = E.method[M_CROSSING_TOL] * thr0;
        hi = hh, ghi = quantity_at(u1c, a) - thr0, lo = 0, glo = quantity_at(u0, a) - thr0, side = 0;
        for (int t = 0; t < nt; t++) {
          dhi[t] = dhh[t], dghi[t] = dquantity(u1c, dnxt_u[t], t, a) - dthr_at(t, a);
          dlo[t] = 0, dglo[t] = dquantity(u0, dcur_u[t], t, a) - dthr_at(t, a);
        }
      } else if (g > 0) {
        const bool halve = side == 1;
        if (halve) glo *= T(0.5);
        hi = hh, ghi = g, side = 1;
        for (int t = 0; t < nt; t++) {
          if (halve) dglo[t] *= T(0.5);
          dhi[t] = dhh[t], dghi[t] = dquantity(u1c, dnxt_u[t], t, a) - dthr_at(t, a);
        }
      } else {
        const bool halve = side == -1;
        if (halve) ghi *= T(0.5);
        lo = hh, glo = g, side = -1;
        for (int t = 0; t < nt; t++) {
          if (halve) dghi[t] *= T(0.5);
          dlo[t] = dhh[t], dglo[t] = dquantity(u1c, dnxt_u[t], t, a) - dthr_at(t, a);
        }
      }
      if (!sw && std::abs(g) <= tol) break;
    }
    h[0] = hh, target[0] = a;
    for (int t = 0; t < nt; t++) dh[t] = dhh[t];
  }

  // An adaptive step that passes a pending snapshot target (no cut in it) is redone once, to the
  // linearly interpolated time of the first target (jaxfrac/engine/loop.py::_land_on_snapshots).
  void land_on_snapshots() {
    const int64_t slot0 = g * NS;
    const T t_old = T(is(I_N_FULL, 0)) * dt[0] + fs(F_T_PART, 0);
    const T eps_old = strain(t_old, vs_[0], E.W0), eps_new = strain(t_old + h[0], vs_[0], E.W0);
    const T sig_old = (fs(F_SIG_L, 0) + fs(F_SIG_R, 0)) / T(2), sig_new = (out.sig_l[0] + out.sig_r[0]) / T(2);
    T frac = T(2);
    bool hit = false;
    int first = -1;
    for (int q = 0; q < E.S; q++) {
      if (E.snap_taken[q * Bs + slot0]) continue;
      const T o = E.snap_is_stress[q] ? sig_old : eps_old, nw = E.snap_is_stress[q] ? sig_new : eps_new;
      const T tg = E.snap_target[q];
      if (!(o < tg && nw > tg)) continue;
      hit = true;
      const T f = (tg - o) / (nw - o);
      if (f < frac) first = q;
      frac = std::min(frac, f);
    }
    if (!hit) return;
    if constexpr (TAN) {  // frac = (target - old) / (new - old) of the first target
      const bool stress = E.snap_is_stress[first];
      const T o = stress ? sig_old : eps_old, nw = stress ? sig_new : eps_new, tg = E.snap_target[first];
      const T dt_old_base = T(is(I_N_FULL, 0));
      for (int t = 0; t < nt; t++) {
        const T dt_old = dt_old_base * ddt[t] + dfs(t, F_T_PART);
        const T d_o = stress ? (dfs(t, F_SIG_L) + dfs(t, F_SIG_R)) / T(2) : strain_tangent(t_old, dt_old, vs_[0], dvs_[t], E.W0);
        const T d_n = stress ? (tout.dsig_l[t][0] + tout.dsig_r[t][0]) / T(2)
                             : strain_tangent(t_old + h[0], dt_old + dh[t], vs_[0], dvs_[t], E.W0);
        const T dfrac = (-d_o * (nw - o) - (tg - o) * (d_n - d_o)) / ((nw - o) * (nw - o));
        dh[t] = dfrac * h[0] + frac * dh[t];
      }
    }
    h[0] = frac * h[0];
    GroupOut<T> r;
    TanStep<T> tr;
    evals[0] += solve(h[0], dh, r, tr);
    adopt(r, tr);
  }

  // The clock after the step (jaxfrac/engine/loop.py::_clock), with its tangent: a fixed step
  // counts a full step of dt unless it was cut short at a crossing (then its h is added to
  // t_part); every adaptive step adds its h (and counts as a redo). The state takes it where the
  // step is accepted (a rejected lane stays where it is).
  void clock() {
    for (int s = 0; s < NS; s++) {
      t_old[s] = T(is(I_N_FULL, s)) * dt[s] + fs(F_T_PART, s);
      eps_old[s] = strain(t_old[s], vs_[s], E.W0);
      n_full[s] = is(I_N_FULL, s) + (running[s] && !crossed[s] && !adaptive ? 1 : 0);
      n_redo[s] = is(I_N_REDO, s) + (crossed[s] || adaptive ? 1 : 0);
      t_part[s] = fs(F_T_PART, s) + (crossed[s] || adaptive ? h[s] : T(0));
      t_new[s] = T(n_full[s]) * dt[s] + t_part[s];
      eps_new[s] = strain(t_new[s], vs_[s], E.W0);
      for (int t = 0; t < NTMAX; t++) dt_old[t] = deps_old[t] = dt_part[t] = dt_new[t] = deps_new[t] = T(0);
      for (int t = 0; t < nt; t++) {
        dt_old[t] = T(is(I_N_FULL, s)) * ddt[t] + dfs(t, F_T_PART);
        deps_old[t] = strain_tangent(t_old[s], dt_old[t], vs_[s], dvs_[t], E.W0);
        dt_part[t] = dfs(t, F_T_PART) + (crossed[s] || adaptive ? dh[t] : T(0));
        dt_new[t] = T(n_full[s]) * ddt[t] + dt_part[t];
        deps_new[t] = strain_tangent(t_new[s], dt_new[t], vs_[s], dvs_[t], E.W0);
      }
      if (!(running[s] && accepted[s])) continue;
      is(I_N_FULL, s) = n_full[s], is(I_N_REDO, s) = n_redo[s];
      if (crossed[s] || adaptive) {
        fs(F_T_PART, s) = t_part[s];
        for (int t = 0; t < nt; t++) dfs(t, F_T_PART) = dt_part[t];
      }
    }
  }

  // A rejected trial step (an adaptive method's): the lane stays where it is, with a shorter
  // step; cut and observe do not run and the state keeps its buffers.
  bool rejected() const { return running[0] && !accepted[0]; }

  // ---- Phase 3, cut (jaxfrac/engine/loop.py::cut): in the crossed lanes the target spring and
  // every alive spring above the threshold at the step's end are cut (cut_springs: events, the
  // dual forest, the disconnection test); then the lattice is evaluated again for the velocities,
  // stresses and energy after the cuts (evaluate_after_cuts).
  void cut() {
    u1 = Field<const T>{nxt_u.base, nxt_u.stride, nxt_u.pstride, n};
    for (int s = 0; s < NS; s++) disc[s] = overflow[s] = too_many[s] = false, released[s] = T(0);
    for (int t = 0; t < NTMAX; t++)
      dmean_pre[t] = dsig_post_l[t] = dsig_post_r[t] = denergy_post[t] = dreleased[t] = T(0);
    for (int s = 0; s < NS; s++) {
      sig_post_l[s] = out.sig_l[s], sig_post_r[s] = out.sig_r[s], energy_post[s] = out.energy[s];
      mean_pre[s] = (out.sig_l[s] + out.sig_r[s]) / T(2);
      for (int t = 0; t < nt; t++) {
        dmean_pre[t] = (tout.dsig_l[t][0] + tout.dsig_r[t][0]) / T(2);
        dsig_post_l[t] = tout.dsig_l[t][0], dsig_post_r[t] = tout.dsig_r[t][0], denergy_post[t] = tout.denergy[t][0];
      }
    }
    if (!any_crossed) return;
    GroupOut<T> pre;
    eval_group<T, FOLD>(G, u1, kc, vtmp, s_pre, vs, E.walls, E.criterion, pre);
    for (int s = 0; s < NS; s++)
      if (crossed[s]) cut_springs(s);
    evaluate_after_cuts();
  }

  // Cut, in sample s, the crossing spring and every alive spring above threshold (s_pre: the
  // criterion quantities at the step's end), in ascending grid order: each event recorded, the
  // dual forest joined across the spring (uf_union), the walls tested (uf_find).
  void cut_springs(int s) {
    const int64_t slot0 = g * NS + s;
    int count = 0, nvalid = 0;
    for (int64_t p = 0; p < G3; p++) {
      int f = int(p / (int64_t(C) * ng)), c = int((p / ng) % C), j = int(p % ng);
      T sp = elem(s_pre, f, c, j, s), kp = elem(kf, f, c, j, s);
      if (!((sp > thr_at(p) && kp > T(0)) || p == target[s])) continue;
      count++;
      if (nvalid >= E.X) continue;
      T rel = energy_released<T>(sp, kp, E.criterion);
      int32_t slot = is(I_N_CUT, s) + nvalid;
      T drel[NTMAX] = {};
      for (int t = 0; t < nt; t++) {
        const T dsp = dquantity(u1, dnxt_u[t], t, p), dkp = elem(dkf[t], f, c, j, s);
        drel[t] = E.criterion.kind == FORCE ? sp * dsp / kp - sp * sp * dkp / (T(2) * kp * kp) : (sp < 0 ? -dsp : dsp);
        dreleased[t] += drel[t];
      }
      if (slot < E.M) {
        E.breaks[(B_TIME * int64_t(E.M) + slot) * Bs + slot0] = t_new[s];
        E.breaks[(B_EPS * int64_t(E.M) + slot) * Bs + slot0] = eps_new[s];
        E.breaks[(B_SIGMA * int64_t(E.M) + slot) * Bs + slot0] = mean_pre[s];
        E.breaks[(B_ENERGY * int64_t(E.M) + slot) * Bs + slot0] = rel;
        E.break_spring[slot * Bs + slot0] = E.grid_to_canon[p];
        for (int t = 0; t < nt; t++) {
          dbreaks(t, B_TIME, slot) = dt_new[t], dbreaks(t, B_EPS, slot) = deps_new[t];
          dbreaks(t, B_SIGMA, slot) = dmean_pre[t], dbreaks(t, B_ENERGY, slot) = drel[t];
        }
      }
      released[s] += rel;
      uf_union<T>(E.parent, E.rank, Bs, slot0, E.grid_faces[2 * p], E.grid_faces[2 * p + 1]);
      elem(kf, f, c, j, s) = T(0);
      for (int t = 0; t < nt; t++) elem(dkf[t], f, c, j, s) = T(0);
      nvalid++;
    }
    overflow[s] = is(I_N_CUT, s) + count > E.M;
    too_many[s] = count > E.X;
    is(I_N_CUT, s) += nvalid;
    disc[s] = uf_find<T>(E.parent, Bs, slot0, E.n_faces) == uf_find<T>(E.parent, Bs, slot0, E.n_faces + 1);
  }

  // The lattice after the cuts: velocities into nxt_v, the stresses and energy (and tangents).
  void evaluate_after_cuts() {
    GroupOut<T> post;
    if constexpr (TAN) {
      TanStep<T> tp;
      tp.nt = nt;
      for (int t = 0; t < nt; t++) tp.du0[t] = as_const(dnxt_u[t]), tp.dk[t] = dkc[t], tp.dk_zero[t] = dk_zero[t], tp.dv1[t] = dpv[t], tp.dvs[t] = splat<T>(dvs_[t]);
      tan_eval_group<T, NT>(G, u1, kc, pv, vs, E.walls, E.criterion, post, tp);
      for (int t = 0; t < nt; t++) {
        dsig_post_l[t] = tp.dsig_l[t][0], dsig_post_r[t] = tp.dsig_r[t][0], denergy_post[t] = tp.denergy[t][0];
        for (int p = 0; p < 2; p++)
          for (int c = 0; c < C; c++)
            for (int j = 0; j < n; j++) store(dnxt_v[t].at(p, c, j), load(dpv[t].at(p, c, j)));
      }
    } else {
      eval_group<T, FOLD>(G, u1, kc, pv, s_pre, vs, E.walls, E.criterion, post);
    }
    for (int s = 0; s < NS; s++) {
      if (!crossed[s]) continue;
      sig_post_l[s] = post.sig_l[s], sig_post_r[s] = post.sig_r[s], energy_post[s] = post.energy[s];
      for (int p = 0; p < 2; p++)
        for (int c = 0; c < C; c++)
          for (int j = 0; j < n; j++) {
            if (FOLD) store(nxt_v.at(p, c, j), load(pv.at(p, c, j)));
            else nxt_v.at(p, c, j)[s] = pv.at(p, c, j)[s];
          }
    }
  }

  // ---- Phase 4, observe (jaxfrac/engine/loop.py::observe): E_s by the trapezoid rule on (eps,
  // mean sigma) with the stress before the cut, sigma_max and eps_max, the energy guard, the
  // curve (a point at every record_every of strain, and just before and after every cut), the
  // snapshots (take_snapshots); the state takes the stresses and energy after the cuts.
  void observe() {
    for (int s = 0; s < NS; s++) {
      if (!running[s]) continue;
      const int64_t slot0 = g * NS + s;
      T mean_old = (fs(F_SIG_L, s) + fs(F_SIG_R, s)) / T(2);
      for (int t = 0; t < nt; t++) {  // the tangents of E_s, sigma_max, eps_max
        const T dmean_old = (dfs(t, F_SIG_L) + dfs(t, F_SIG_R)) / T(2);
        dfs(t, F_E_S) += E.H0 * E.W0 * T(0.5) * ((dmean_old + dmean_pre[t]) * (eps_new[s] - eps_old[s]) +
                                                 (mean_old + mean_pre[s]) * (deps_new[t] - deps_old[t]));
        if (mean_pre[s] > fs(F_SIGMA_MAX, s)) dfs(t, F_SIGMA_MAX) = dmean_pre[t], dfs(t, F_EPS_MAX) = deps_new[t];
      }
      fs(F_E_S, s) += E_s_increment(E.H0, E.W0, mean_old, mean_pre[s], eps_new[s] - eps_old[s]);
      if (mean_pre[s] > fs(F_SIGMA_MAX, s)) fs(F_SIGMA_MAX, s) = mean_pre[s], fs(F_EPS_MAX, s) = eps_new[s];
      T work = wall_work(E.H0, vs_[s], h[s], fs(F_SIG_L, s) + fs(F_SIG_R, s), out.sig_l[s] + out.sig_r[s]);
      excess[s] = energy_excess(out.energy[s], fs(F_ENERGY, s), work);
      fs(F_EXCESS, s) = std::max(fs(F_EXCESS, s), excess[s]);
      bool mark = eps_new[s] >= T(is(I_NEXT_MARK, s)) * E.record_every;
      if (mark) is(I_NEXT_MARK, s) = int32_t(std::floor(eps_new[s] / E.record_every)) + 1;
      int npts = (crossed[s] ? 1 : 0) + ((crossed[s] || mark) ? 1 : 0);
      curve_full[s] = is(I_N_CURVE, s) + npts > E.P;
      int32_t nc = is(I_N_CURVE, s);
      auto put = [&](int32_t i, T e, T sl, T sr, const T* dsl, const T* dsr) {
        if (i >= E.P) return;
        E.curve[(C_EPS * int64_t(E.P) + i) * Bs + slot0] = e;
        E.curve[(C_SIG_L * int64_t(E.P) + i) * Bs + slot0] = sl;
        E.curve[(C_SIG_R * int64_t(E.P) + i) * Bs + slot0] = sr;
        for (int t = 0; t < nt; t++)
          dcurve(t, C_EPS, i) = deps_new[t], dcurve(t, C_SIG_L, i) = dsl[t], dcurve(t, C_SIG_R, i) = dsr[t];
      };
      T dpre_l[NTMAX] = {}, dpre_r[NTMAX] = {};
      for (int t = 0; t < nt; t++) dpre_l[t] = tout.dsig_l[t][0], dpre_r[t] = tout.dsig_r[t][0];
      if (crossed[s]) put(nc, eps_new[s], out.sig_l[s], out.sig_r[s], dpre_l, dpre_r);
      if (crossed[s] || mark) put(nc + (crossed[s] ? 1 : 0), eps_new[s], sig_post_l[s], sig_post_r[s], dsig_post_l, dsig_post_r);
      is(I_N_CURVE, s) = std::min(nc + npts, E.P);
      take_snapshots(s, (sig_post_l[s] + sig_post_r[s]) / T(2));
      fs(F_SIG_L, s) = sig_post_l[s], fs(F_SIG_R, s) = sig_post_r[s], fs(F_ENERGY, s) = energy_post[s];
      fs(F_E_R, s) += released[s];
      for (int t = 0; t < nt; t++) {
        dfs(t, F_SIG_L) = dsig_post_l[t], dfs(t, F_SIG_R) = dsig_post_r[t], dfs(t, F_ENERGY) = denergy_post[t];
        dfs(t, F_E_R) += dreleased[t];
      }
    }
  }

  // The positions and alive mask of sample s at the first step whose strain (or mean stress
  // after the cut, mean_post) reaches a pending target (jaxfrac/engine/loop.py::_snapshots).
  void take_snapshots(int s, T mean_post) {
    const int64_t slot0 = g * NS + s;
    for (int q = 0; q < E.S; q++) {
      if (E.snap_taken[q * Bs + slot0]) continue;
      T value = E.snap_is_stress[q] ? mean_post : eps_new[s];
      if (!(value >= E.snap_target[q])) continue;
      E.snap_taken[q * Bs + slot0] = true;
      E.snap_at[(0 * int64_t(E.S) + q) * Bs + slot0] = eps_new[s];
      E.snap_at[(1 * int64_t(E.S) + q) * Bs + slot0] = mean_post;
      // snapshots in the group's own layout: block g of (groups, S, planes, C, n, L)
      for (int p = 0; p < 3; p++)
        for (int c = 0; c < C; c++)
          for (int j = 0; j < n; j++)
            for (int l = 0; l < L; l++) {
              int64_t at = (((int64_t(g) * E.S + q) * 3 + p) * C + c) * n + j;
              E.snap_alive[at * L + l] = kf.at(p, c, j)[l] > T(0);
              if (p < 2) {
                int64_t au = (((int64_t(g) * E.S + q) * 2 + p) * C + c) * n + j;
                E.snap_u[au * L + l] = u1.at(p, c, j)[l];
              }
            }
    }
  }

  // ---- Phase 5, stop (jaxfrac/engine/loop.py::stop): each lane's status after the step, the
  // first stop rule of contract.h's stop_status that holds (jaxfrac/engine/contract.py
  // STOP_ORDER); a lane that was running at entry and stops ends the call under stop_on_finish.
  void stop() {
    if (rejected()) {  // the lane stays where it is, with a shorter step
      is(I_N_REJECT, 0) += 1;
      const bool collapsed = h_next[0] < E.method[M_H_COLLAPSE] * dt[0];
      StopConditions c;
      c.step_collapsed = collapsed;
      int32_t st = stop_status(c);
      is(I_STATUS, 0) = st;
      if (st != RUNNING && running_at_entry[0]) E.finished->store(true, std::memory_order_relaxed);
      return;
    }
    for (int s = 0; s < NS; s++) {
      if (!running[s]) continue;
      bool unstable = out.nonfinite[s] || excess[s] > E.energy_tol;
      const bool collapsed = adaptive && h_next[s] < E.method[M_H_COLLAPSE] * dt[s];
      StopConditions c;  // named, so that their order is STOP_ORDER's alone
      c.unstable = unstable, c.step_collapsed = collapsed, c.too_many_cuts_at_once = too_many[s];
      c.break_buffer_full = overflow[s], c.curve_buffer_full = curve_full[s], c.disconnected = disc[s];
      c.max_strain = eps_new[s] >= par(P_MAX_STRAIN, s);
      int32_t st = stop_status(c);
      is(I_STATUS, s) = st;
      if (st != RUNNING && running_at_entry[s]) E.finished->store(true, std::memory_order_relaxed);
    }
  }

  // The state takes the accepted step: the ping-pong buffers swap.
  void take_step() {
    std::swap(cur_u, nxt_u);
    std::swap(cur_v, nxt_v);
    for (int t = 0; t < nt; t++) std::swap(dcur_u[t], dnxt_u[t]), std::swap(dcur_v[t], dnxt_v[t]);
  }

  // At the end of the call: the final state lives in the scratch where the buffers are swapped;
  // copy it back.
  void finish() {
    if (cur_u.base == state_u.base) return;
    for (int p = 0; p < 2; p++)
      for (int c = 0; c < C; c++)
        for (int j = 0; j < n; j++) {
          store(state_u.at(p, c, j), load(cur_u.at(p, c, j)));
          store(state_v.at(p, c, j), load(cur_v.at(p, c, j)));
          for (int t = 0; t < nt; t++) {
            store(dstate_u[t].at(p, c, j), load(dcur_u[t].at(p, c, j)));
            store(dstate_v[t].at(p, c, j), load(dcur_v[t].at(p, c, j)));
          }
        }
  }
};

// Run group g for up to `budget` iterations (the phases: GroupRun above); returns the
// iterations done.
template <class T, int NT = 0>
int run_group(const Engine<T>& E, int g, int budget) {
  GroupRun<T, NT> R(E, g);
  int it = 0;
  for (; it < budget; it++) {
    if (E.stop_on_finish && E.finished->load(std::memory_order_relaxed)) break;
    if (!R.advance()) break;  // no lane runs
    R.locate();
    const bool rejected = R.rejected();
    if (!rejected) R.cut(), R.observe();
    R.stop();
    if (!rejected) R.take_step();
  }
  R.finish();
  return it;
}

#ifndef JAXFRAC_NO_FFI
// Run body(g) for g in [0, G) on the intra-op thread pool (and this thread).
template <class F>
void parallel_groups(ffi::ThreadPool& pool, int groups, F body) {
  struct Shared {
    std::atomic<int> next{0};
    std::atomic<int> done{0};
  };
  auto sh = std::make_shared<Shared>();
  auto work = [sh, groups, &body]() {
    for (int g; (g = sh->next.fetch_add(1)) < groups;) {
      body(g);
      sh->done.fetch_add(1);
    }
  };
  int helpers = std::min<int64_t>(pool.num_threads(), groups) - 1;
  for (int t = 0; t < helpers; t++) {
    // A helper that starts after all groups are taken only touches the shared counters.
    pool.Schedule([sh, groups, work]() {
      if (sh->next.load() < groups) work();
    });
  }
  work();
  while (sh->done.load() < groups) std::this_thread::yield();
}


// Run many groups for up to max_steps iterations each, in slices: a thread takes the free
// group that has advanced least, runs it for `slice` iterations and puts it back. With more
// groups than threads but not many (the end of an ensemble: 3 long samples on 2 cores), every
// thread stays busy and the groups advance evenly, instead of one thread idling while another
// finishes its last group. run(g, budget) returns the iterations done; fewer than budget means
// the group is done for this call.
template <class F>
void parallel_slices(ffi::ThreadPool& pool, int groups, int max_steps, int slice, F run) {
  struct Shared {
    std::mutex m;
    std::vector<int> done;
    std::vector<char> busy, over;
    int busy_count = 0;
  };
  auto sh = std::make_shared<Shared>();
  sh->done.assign(groups, 0), sh->busy.assign(groups, 0), sh->over.assign(groups, 0);
  auto take = [sh, groups, max_steps]() -> int {  // -1: nothing free now
    int best = -1;
    for (int g = 0; g < groups; g++)
      if (!sh->busy[g] && !sh->over[g] && sh->done[g] < max_steps && (best < 0 || sh->done[g] < sh->done[best])) best = g;
    return best;
  };
  auto work = [sh, take, slice, max_steps, &run]() {
    for (;;) {
      int g, budget;
      {
        std::lock_guard<std::mutex> lock(sh->m);
        g = take();
        if (g < 0) return;
        sh->busy[g] = 1, sh->busy_count++;
        budget = std::min(slice, max_steps - sh->done[g]);
      }
      int it = run(g, budget);
      std::lock_guard<std::mutex> lock(sh->m);
      sh->done[g] += it;
      if (it < budget) sh->over[g] = 1;
      sh->busy[g] = 0, sh->busy_count--;
    }
  };
  int helpers = std::min<int64_t>(pool.num_threads(), groups) - 1;
  for (int t = 0; t < helpers; t++) {
    // A helper that starts late finds nothing to take and touches only the shared state.
    pool.Schedule([sh, work]() { work(); });
  }
  for (;;) {
    work();
    std::lock_guard<std::mutex> lock(sh->m);
    if (sh->busy_count == 0 && take() < 0) break;  // all done (or at max_steps), none running
  }
}
#endif

#ifndef JAXFRAC_NO_FFI
template <ffi::DataType DT>
ffi::Error Step(ffi::ThreadPool pool, ffi::Buffer<DT> u0b, ffi::Buffer<DT> v0b, ffi::Buffer<DT> kb,
                ffi::Buffer<DT> hb, ffi::Buffer<DT> vsb, ffi::Buffer<DT> thrb,
                ffi::Buffer<ffi::S32> activeb, ffi::Buffer<DT> scaleb, int64_t solver, int64_t walls, int64_t criterion,
                double energy_coef, ffi::ResultBuffer<DT> u1b, ffi::ResultBuffer<DT> v1b, ffi::ResultBuffer<DT> sigb,
                ffi::ResultBuffer<DT> energyb, ffi::ResultBuffer<ffi::S32> ncrossb,
                ffi::ResultBuffer<DT> fracb, ffi::ResultBuffer<ffi::S32> argb,
                ffi::ResultBuffer<ffi::S32> flagsb) {
  using T = ffi::NativeType<DT>;
  auto dims = u0b.dimensions();
  if (dims.size() != 4 || dims[0] != 2 || dims[3] % L != 0)
    return ffi::Error::InvalidArgument("jaxfrac_step: u0 must have shape (2, C, n, L*G), L = jaxfrac_lanes()");
  Dims<T> d{int(dims[1]), int(dims[2]), dims[3], int(dims[3] / L)};
  Geo G{d.C, d.n, d.n};
  const T *u0p = u0b.typed_data(), *v0p = v0b.typed_data(), *kp = kb.typed_data();
  const T *hp = hb.typed_data(), *vsp = vsb.typed_data(), *thrp = thrb.typed_data();
  const int32_t* active = activeb.typed_data();
  T *u1p = u1b->typed_data(), *v1p = v1b->typed_data(), *sigp = sigb->typed_data();
  T *energyp = energyb->typed_data(), *fracp = fracb->typed_data();
  int32_t *ncrossp = ncrossb->typed_data(), *argp = argb->typed_data(), *flagsp = flagsb->typed_data();
  const int64_t kpstride = int64_t(d.C) * d.n * d.B;
  // the threshold multipliers: k's shape, or empty (none: every multiplier 1)
  const bool scaled = scaleb.element_count() != 0;
  if (scaled && scaleb.element_count() != kb.element_count())
    return ffi::Error::InvalidArgument("jaxfrac_step: the threshold multipliers must have k's shape (or be empty)");
  const T* scp = scaleb.typed_data();

  parallel_groups(pool, d.groups, [&](int g) {
    Field<const T> u0 = batch_field(u0p, d, g), v0 = batch_field(v0p, d, g);
    Field<const T> k{kp + int64_t(g) * L, d.B, kpstride, d.n};
    Field<const T> sc{scaled ? scp + int64_t(g) * L : nullptr, d.B, kpstride, d.n};
    Field<T> u1 = batch_field(u1p, d, g), v1 = batch_field(v1p, d, g);
    GroupOut<T> out;
    bool act = group_active(active, g);
    if (act) {
      step_group<T>(G, u0, v0, k, u1, v1, load(hp + g * L), load(vsp + g * L),
                    Thr<T>{load(thrp + g * L), scaled ? &sc : nullptr}, int(solver), int(walls), Crit{int(criterion), energy_coef}, out);
    } else {  // nobody reads these lanes: pass the state through
      copy_group<T>(u0, u1, 2, G);
      copy_group<T>(v0, v1, 2, G);
    }
    for (int l = 0; l < L; l++) {
      int b = g * L + l;
      sigp[b] = act ? out.sig_l[l] : T(0);
      sigp[d.B + b] = act ? out.sig_r[l] : T(0);
      energyp[b] = act ? out.energy[l] : T(0);
      ncrossp[b] = act ? out.cross.count[l] : 0;
      fracp[b] = act && out.cross.count[l] ? out.cross.frac[l] : T(1);
      argp[b] = act ? int32_t(out.cross.arg[l]) : -1;
      flagsp[b] = act && out.nonfinite[l] ? 1 : 0;
    }
  });
  return ffi::Error::Success();
}

template <ffi::DataType DT>
ffi::Error Eval(ffi::ThreadPool pool, ffi::Buffer<DT> ub, ffi::Buffer<DT> kb, ffi::Buffer<DT> vsb,
                ffi::Buffer<ffi::S32> activeb, int64_t walls, int64_t criterion, double energy_coef,
                ffi::ResultBuffer<DT> vb, ffi::ResultBuffer<DT> sb, ffi::ResultBuffer<DT> sigb,
                ffi::ResultBuffer<DT> energyb) {
  using T = ffi::NativeType<DT>;
  auto dims = ub.dimensions();
  if (dims.size() != 4 || dims[0] != 2 || dims[3] % L != 0)
    return ffi::Error::InvalidArgument("jaxfrac_eval: u must have shape (2, C, n, L*G), L = jaxfrac_lanes()");
  Dims<T> d{int(dims[1]), int(dims[2]), dims[3], int(dims[3] / L)};
  Geo G{d.C, d.n, d.n};
  const T *up = ub.typed_data(), *kp = kb.typed_data(), *vsp = vsb.typed_data();
  const int32_t* active = activeb.typed_data();
  T *vp = vb->typed_data(), *sp = sb->typed_data(), *sigp = sigb->typed_data();
  T* energyp = energyb->typed_data();
  const int64_t spstride = int64_t(d.C) * d.n * d.B;
  parallel_groups(pool, d.groups, [&](int g) {
    Field<const T> u = batch_field(up, d, g);
    Field<const T> k{kp + int64_t(g) * L, d.B, spstride, d.n};
    Field<T> v = batch_field(vp, d, g);
    Field<T> s{sp + int64_t(g) * L, d.B, spstride, d.n};
    GroupOut<T> out{};
    bool act = group_active(active, g);
    if (act) {
      eval_group<T>(G, u, k, v, s, load(vsp + g * L), int(walls), Crit{int(criterion), energy_coef}, out);
    } else {
      copy_group<T>(k, s, 3, G);  // placeholders nobody reads
      copy_group<T>(u, v, 2, G);
    }
    for (int l = 0; l < L; l++) {
      int b = g * L + l;
      sigp[b] = act ? out.sig_l[l] : T(0);
      sigp[d.B + b] = act ? out.sig_r[l] : T(0);
      energyp[b] = act ? out.energy[l] : T(0);
    }
  });
  return ffi::Error::Success();
}

// The tangent buffers of jaxfrac_run_tan (see Engine), already checked against the state's shapes.
template <class T>
struct TanBuffers {
  int nt;
  T *du, *dv, *dk, *dfs, *dcurve, *dbreaks;
  const T* dpar;
};

template <ffi::DataType DT>
ffi::Error run_engine(ffi::ThreadPool pool, ffi::Buffer<DT> ub, ffi::Buffer<DT> vb, ffi::Buffer<DT> kb,
               ffi::Buffer<DT> fsb, ffi::Buffer<ffi::S32> isb, ffi::Buffer<ffi::S32> parentb,
               ffi::Buffer<ffi::S32> rankb, ffi::Buffer<DT> curveb, ffi::Buffer<DT> breaksb,
               ffi::Buffer<ffi::S32> bspringb, ffi::Buffer<DT> snapub, ffi::Buffer<ffi::PRED> snapab,
               ffi::Buffer<DT> snapatb, ffi::Buffer<ffi::PRED> snaptb, ffi::Buffer<DT> parb,
               ffi::Buffer<DT> recb, ffi::Buffer<DT> snaptargetb, ffi::Buffer<ffi::PRED> snapstressb,
               ffi::Buffer<ffi::S32> g2cb, ffi::Buffer<ffi::S32> facesb, ffi::Buffer<ffi::S32> ctlb,
               ffi::Buffer<DT> methodb, ffi::Buffer<DT> rkcb, ffi::Buffer<DT> thrscaleb, int64_t solver, int64_t walls,
               int64_t criterion, double energy_coef, int64_t max_cuts,
               int64_t rows, ffi::ResultBuffer<DT> uo, ffi::ResultBuffer<DT> vo, ffi::ResultBuffer<DT> ko,
               ffi::ResultBuffer<DT> fso, ffi::ResultBuffer<ffi::S32> iso,
               ffi::ResultBuffer<ffi::S32> parento, ffi::ResultBuffer<ffi::S32> ranko,
               ffi::ResultBuffer<DT> curveo, ffi::ResultBuffer<DT> breakso,
               ffi::ResultBuffer<ffi::S32> bspringo, ffi::ResultBuffer<DT> snapuo,
               ffi::ResultBuffer<ffi::PRED> snapao, ffi::ResultBuffer<DT> snapato,
               ffi::ResultBuffer<ffi::PRED> snapto, ffi::ResultBuffer<ffi::S32> itero,
               const TanBuffers<ffi::NativeType<DT>>* tan) {
  using T = ffi::NativeType<DT>;
  auto dims = ub.dimensions();
  if (dims.size() != 5 || dims[1] != 2 || dims[4] != L)
    return ffi::Error::InvalidArgument("jaxfrac_run: u must have shape (samples, 2, C, ceil(n/L), L), L = jaxfrac_lanes()");
  if (uo->typed_data() != ub.typed_data())
    return ffi::Error::InvalidArgument("jaxfrac_run: the state must be updated in place (aliased)");
  // the packed rows must have the contract's layout (jaxfrac/engine/contract.py)
  const int64_t samples = dims[0];
  auto rows_ok = [&](auto dims, int64_t rows, int64_t cols) {
    return dims.size() == 2 && dims[0] == rows && dims[1] == cols;
  };
  if (!rows_ok(fsb.dimensions(), NF, samples) || !rows_ok(isb.dimensions(), NI, samples) ||
      !rows_ok(parb.dimensions(), NP, samples) || recb.dimensions().size() != 1 ||
      recb.dimensions()[0] != NR || ctlb.dimensions().size() != 1 || ctlb.dimensions()[0] != NCTL ||
      breaksb.dimensions()[0] != NB || curveb.dimensions()[0] != NC || methodb.dimensions().size() != 1 ||
      methodb.dimensions()[0] != NM || rkcb.dimensions().size() != 3 || rkcb.dimensions()[0] != rkcb.dimensions()[1] ||
      rkcb.dimensions()[2] != RKC_TABLE_COLS || rkcb.dimensions()[0] < 3)
    return ffi::Error::InvalidArgument("jaxfrac_run: packed rows do not match jaxfrac/engine/contract.py");
  // the last constant (contract.h EngineConst): the threshold multipliers in k's layout, or empty (none)
  static_assert(K_THRESHOLD_SCALE == NK - 1 && K_RKC_TABLE == NK - 2, "jaxfrac_run's arguments follow EngineConst");
  if (thrscaleb.element_count() != 0 && thrscaleb.element_count() != kb.element_count())
    return ffi::Error::InvalidArgument("jaxfrac_run: the threshold multipliers must have k's shape (or be empty)");
  Engine<T> E;
  E.G = Geo{int(dims[2]), int(dims[3]), int(rows)};
  E.B = dims[0];  // samples = groups; per-sample arrays have this many columns
  const int groups = int(E.B);
  E.P = int(curveb.dimensions()[1]);
  E.M = int(breaksb.dimensions()[1]);
  E.S = int(snaptargetb.dimensions()[0]);
  E.X = int(max_cuts);
  E.n_faces = int(parentb.dimensions()[0]) - 2;
  E.solver = int(solver), E.walls = int(walls), E.criterion = Crit{int(criterion), energy_coef};
  const T* rec = recb.typed_data();
  E.record_every = rec[R_RECORD_EVERY], E.energy_tol = rec[R_ENERGY_TOL], E.H0 = rec[R_H0], E.W0 = rec[R_W0];
  E.u = uo->typed_data(), E.v = vo->typed_data(), E.k = ko->typed_data(), E.fs = fso->typed_data();
  E.is = iso->typed_data(), E.parent = parento->typed_data(), E.rank = ranko->typed_data();
  E.curve = curveo->typed_data(), E.breaks = breakso->typed_data(), E.break_spring = bspringo->typed_data();
  E.snap_u = snapuo->typed_data(), E.snap_alive = snapao->typed_data(), E.snap_at = snapato->typed_data();
  E.snap_taken = snapto->typed_data();
  E.par = parb.typed_data(), E.snap_target = snaptargetb.typed_data(), E.snap_is_stress = snapstressb.typed_data();
  E.grid_to_canon = g2cb.typed_data(), E.grid_faces = facesb.typed_data();
  E.max_steps = ctlb.typed_data()[CTL_MAX_STEPS];
  E.stop_on_finish = ctlb.typed_data()[CTL_STOP_ON_FINISH] != 0;
  E.crossing = ctlb.typed_data()[CTL_CROSSING], E.crossing_iters = ctlb.typed_data()[CTL_CROSSING_ITERS];
  E.n_particles = ctlb.typed_data()[CTL_N_PARTICLES];
  E.method = methodb.typed_data(), E.rkc = rkcb.typed_data(), E.rkc_stages = int(rkcb.dimensions()[0]) - 1;
  E.thr_scale = thrscaleb.element_count() != 0 ? thrscaleb.typed_data() : nullptr;
  std::atomic<bool> finished{false};
  E.finished = &finished;
  // every output must alias its input (checked for u above; XLA honours input_output_aliases)
  if (tan) {
    E.nt = tan->nt, E.du = tan->du, E.dv = tan->dv, E.dk = tan->dk, E.dfs = tan->dfs, E.dcurve = tan->dcurve;
    E.dbreaks = tan->dbreaks, E.dpar = tan->dpar;
  }
  std::vector<int> iters(groups, 0);
  parallel_slices(pool, groups, E.max_steps, 256, [&](int g, int budget) {
    // the number of directions is a template constant (its loops unroll): engines for 1 and 3
    // (jaxfrac/engine/c_engine.py pads 2 directions to 3; each instantiation adds ~5 s to the build)
    int it = !tan ? run_group<T, 0>(E, g, budget) : E.nt == 1 ? run_group<T, 1>(E, g, budget) : run_group<T, 3>(E, g, budget);
    iters[g] += it;
    return it;
  });
  itero->typed_data()[0] = *std::max_element(iters.begin(), iters.end());
  return ffi::Error::Success();
}

#define JAXFRAC_RUN_PARAMS                                                                              \
  ffi::ThreadPool pool, ffi::Buffer<DT> ub, ffi::Buffer<DT> vb, ffi::Buffer<DT> kb, ffi::Buffer<DT> fsb,    \
      ffi::Buffer<ffi::S32> isb, ffi::Buffer<ffi::S32> parentb, ffi::Buffer<ffi::S32> rankb,              \
      ffi::Buffer<DT> curveb, ffi::Buffer<DT> breaksb, ffi::Buffer<ffi::S32> bspringb,                    \
      ffi::Buffer<DT> snapub, ffi::Buffer<ffi::PRED> snapab, ffi::Buffer<DT> snapatb,                     \
      ffi::Buffer<ffi::PRED> snaptb, ffi::Buffer<DT> parb, ffi::Buffer<DT> recb,                          \
      ffi::Buffer<DT> snaptargetb, ffi::Buffer<ffi::PRED> snapstressb, ffi::Buffer<ffi::S32> g2cb,         \
      ffi::Buffer<ffi::S32> facesb, ffi::Buffer<ffi::S32> ctlb, ffi::Buffer<DT> methodb,                  \
      ffi::Buffer<DT> rkcb, ffi::Buffer<DT> thrscaleb
#define JAXFRAC_RUN_ATTRS int64_t solver, int64_t walls, int64_t criterion, double energy_coef, int64_t max_cuts, int64_t rows
#define JAXFRAC_RUN_RETS                                                                                \
  ffi::ResultBuffer<DT> uo, ffi::ResultBuffer<DT> vo, ffi::ResultBuffer<DT> ko, ffi::ResultBuffer<DT> fso, \
      ffi::ResultBuffer<ffi::S32> iso, ffi::ResultBuffer<ffi::S32> parento,                               \
      ffi::ResultBuffer<ffi::S32> ranko, ffi::ResultBuffer<DT> curveo, ffi::ResultBuffer<DT> breakso,     \
      ffi::ResultBuffer<ffi::S32> bspringo, ffi::ResultBuffer<DT> snapuo,                                 \
      ffi::ResultBuffer<ffi::PRED> snapao, ffi::ResultBuffer<DT> snapato,                                 \
      ffi::ResultBuffer<ffi::PRED> snapto, ffi::ResultBuffer<ffi::S32> itero
#define JAXFRAC_RUN_FORWARD                                                                             \
  pool, ub, vb, kb, fsb, isb, parentb, rankb, curveb, breaksb, bspringb, snapub, snapab, snapatb, snaptb, \
      parb, recb, snaptargetb, snapstressb, g2cb, facesb, ctlb, methodb, rkcb, thrscaleb, solver, walls, criterion, \
      energy_coef, max_cuts, rows, uo, vo, ko, fso, iso, parento, ranko, curveo, breakso, bspringo, snapuo, \
      snapao, snapato, snapto, itero

template <ffi::DataType DT>
ffi::Error Run(JAXFRAC_RUN_PARAMS, JAXFRAC_RUN_ATTRS, JAXFRAC_RUN_RETS) {
  return run_engine<DT>(JAXFRAC_RUN_FORWARD, nullptr);
}

// jaxfrac_run with tangents: after run's arguments du, dv (nt, samples, 2, C, n/8, 8), dk (nt,
// samples, 3, C, n/8, 8), dfs (nt, NF, samples), dcurve (nt, NC, P, samples), dbreaks (nt, NB, M,
// samples), dpar (nt, NP, samples); after its results the first six, updated in place.
template <ffi::DataType DT>
ffi::Error RunTan(JAXFRAC_RUN_PARAMS, ffi::Buffer<DT> dub, ffi::Buffer<DT> dvb, ffi::Buffer<DT> dkb,
                  ffi::Buffer<DT> dfsb, ffi::Buffer<DT> dcurveb, ffi::Buffer<DT> dbreaksb, ffi::Buffer<DT> dparb,
                  JAXFRAC_RUN_ATTRS, JAXFRAC_RUN_RETS, ffi::ResultBuffer<DT> duo, ffi::ResultBuffer<DT> dvo,
                  ffi::ResultBuffer<DT> dko, ffi::ResultBuffer<DT> dfso, ffi::ResultBuffer<DT> dcurveo,
                  ffi::ResultBuffer<DT> dbreakso) {
  auto d = dub.dimensions();
  const int64_t nt = d.size() == 6 ? d[0] : -1;
  auto lead = [&](auto dims, auto ref) {  // dims == (nt, *ref)
    if (int64_t(dims.size()) != int64_t(ref.size()) + 1 || dims[0] != nt) return false;
    for (size_t i = 0; i < ref.size(); i++)
      if (dims[i + 1] != ref[i]) return false;
    return true;
  };
  if ((nt != 1 && nt != 3) || !lead(d, ub.dimensions()) || !lead(dvb.dimensions(), vb.dimensions()) ||
      !lead(dkb.dimensions(), kb.dimensions()) || !lead(dfsb.dimensions(), fsb.dimensions()) ||
      !lead(dcurveb.dimensions(), curveb.dimensions()) || !lead(dbreaksb.dimensions(), breaksb.dimensions()) ||
      !lead(dparb.dimensions(), parb.dimensions()))
    return ffi::Error::InvalidArgument("jaxfrac_run_tan: tangents must be (nt, *primal shape), nt = 1 or 3");
  if (duo->typed_data() != dub.typed_data())
    return ffi::Error::InvalidArgument("jaxfrac_run_tan: the tangents must be updated in place (aliased)");
  TanBuffers<ffi::NativeType<DT>> tb{int(nt), duo->typed_data(), dvo->typed_data(), dko->typed_data(),
                                     dfso->typed_data(), dcurveo->typed_data(), dbreakso->typed_data(),
                                     dparb.typed_data()};
  return run_engine<DT>(JAXFRAC_RUN_FORWARD, &tb);
}

#endif

}  // namespace

#ifndef JAXFRAC_NO_FFI
#define JAXFRAC_STEP(NAME, DT)                                                         \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, Step<DT>,                                        \
                                ffi::Ffi::Bind()                                       \
                                    .Ctx<ffi::ThreadPool>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<ffi::S32>>()                      \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Attr<int64_t>("solver")                           \
                                    .Attr<int64_t>("walls")                            \
                                    .Attr<int64_t>("criterion")                        \
                                    .Attr<double>("energy_coef")                       \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<ffi::S32>>()                      \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<ffi::S32>>()                      \
                                    .Ret<ffi::Buffer<ffi::S32>>());

#define JAXFRAC_EVAL(NAME, DT)                                                         \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, Eval<DT>,                                        \
                                ffi::Ffi::Bind()                                       \
                                    .Ctx<ffi::ThreadPool>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<DT>>()                            \
                                    .Arg<ffi::Buffer<ffi::S32>>()                      \
                                    .Attr<int64_t>("walls")                            \
                                    .Attr<int64_t>("criterion")                        \
                                    .Attr<double>("energy_coef")                       \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>()                            \
                                    .Ret<ffi::Buffer<DT>>());

// The bindings of jaxfrac_run and jaxfrac_run_tan (the latter adds the tangents' arguments and
// results after the run's): arguments, attributes, results. The lane state (the first 14) is
// both an argument and a result (aliased): one list, bound as Arg or Ret.
#define JAXFRAC_RUN_STATE(KIND, DT) \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<ffi::S32>>() \
  .KIND<ffi::Buffer<ffi::S32>>() \
  .KIND<ffi::Buffer<ffi::S32>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<ffi::S32>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<ffi::PRED>>() \
  .KIND<ffi::Buffer<DT>>() \
  .KIND<ffi::Buffer<ffi::PRED>>()
#define JAXFRAC_RUN_BIND_ARGS(DT) \
  JAXFRAC_RUN_STATE(Arg, DT) \
  .Arg<ffi::Buffer<DT>>() \
  .Arg<ffi::Buffer<DT>>() \
  .Arg<ffi::Buffer<DT>>() \
  .Arg<ffi::Buffer<ffi::PRED>>() \
  .Arg<ffi::Buffer<ffi::S32>>() \
  .Arg<ffi::Buffer<ffi::S32>>() \
  .Arg<ffi::Buffer<ffi::S32>>() \
  .Arg<ffi::Buffer<DT>>() \
  .Arg<ffi::Buffer<DT>>() \
  .Arg<ffi::Buffer<DT>>()
#define JAXFRAC_RUN_BIND_ATTRS \
  .Attr<int64_t>("solver") \
  .Attr<int64_t>("walls") \
  .Attr<int64_t>("criterion") \
  .Attr<double>("energy_coef") \
  .Attr<int64_t>("max_cuts") \
  .Attr<int64_t>("rows")
#define JAXFRAC_RUN_BIND_RETS(DT) \
  JAXFRAC_RUN_STATE(Ret, DT) \
  .Ret<ffi::Buffer<ffi::S32>>()
#define JAXFRAC_RUN(NAME, DT)                                                                        \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, Run<DT>, ffi::Ffi::Bind().Ctx<ffi::ThreadPool>() JAXFRAC_RUN_BIND_ARGS(DT) \
                                JAXFRAC_RUN_BIND_ATTRS JAXFRAC_RUN_BIND_RETS(DT));

#define JAXFRAC_RUN_TAN(NAME, DT)                                                                    \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, RunTan<DT>,                                                    \
                                ffi::Ffi::Bind().Ctx<ffi::ThreadPool>() JAXFRAC_RUN_BIND_ARGS(DT)        \
                                .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>() \
                                JAXFRAC_RUN_BIND_ATTRS JAXFRAC_RUN_BIND_RETS(DT)                       \
                                .Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>());

// JAXFRAC_PART = 64 or 32 compiles the handlers of one precision only: jaxfrac/engine/kernel.py builds
// the two halves in parallel and links them into one library. Undefined: both.
#if !defined(JAXFRAC_PART) || JAXFRAC_PART == 64
JAXFRAC_STEP(jaxfrac_step_f64, ffi::F64)
JAXFRAC_EVAL(jaxfrac_eval_f64, ffi::F64)
JAXFRAC_RUN(jaxfrac_run_f64, ffi::F64)
JAXFRAC_RUN_TAN(jaxfrac_run_tan_f64, ffi::F64)
#endif
#if !defined(JAXFRAC_PART) || JAXFRAC_PART == 32
JAXFRAC_STEP(jaxfrac_step_f32, ffi::F32)
JAXFRAC_EVAL(jaxfrac_eval_f32, ffi::F32)
JAXFRAC_RUN(jaxfrac_run_f32, ffi::F32)
JAXFRAC_RUN_TAN(jaxfrac_run_tan_f32, ffi::F32)
#endif
#endif

#if !defined(JAXFRAC_PART) || JAXFRAC_PART == 64  // once per library
// The lanes per group this library was built for (JAXFRAC_LANES), for jaxfrac/engine/kernel.py's check
// that its layouts (jaxfrac/engine/kernel.py lanes()) are the kernel's.
extern "C" int jaxfrac_lanes() { return L; }

// The breaking rules as the engine computes them, for jaxfrac/engine/kernel.py's check against
// jaxfrac/physics/criteria.py: for n springs of constants k and lengths len under criterion (kind,
// coef), s_out = quantity(len, k) and rel_out = released(s, k) (float64; returns 0).
extern "C" int jaxfrac_probe_rules(int kind, double coef, int n, const double* len, const double* k, double* s_out,
                                   double* rel_out) {
  const Crit criterion{kind, coef};
  for (int i = 0; i < n; i++) {
    V<double> s = quantity(splat<double>(len[i]), splat<double>(k[i]), criterion);
    s_out[i] = s[0];
    rel_out[i] = energy_released<double>(s[0], k[i], criterion);
  }
  return 0;
}

// The loading and energy rules as the engine computes them (float64), for jaxfrac/engine/kernel.py's
// check against jaxfrac/physics/observables.py: for n rows of inputs a, b, c, d, e,
// out[0 n + i] = strain(a, b, c), out[1 n + i] = wall_work(a, b, c, d, e),
// out[2 n + i] = E_s_increment(a, b, c, d, e), out[3 n + i] = energy_excess(a, b, c).
extern "C" int jaxfrac_probe_observables(int n, const double* a, const double* b, const double* c, const double* d,
                                         const double* e, double* out) {
  for (int i = 0; i < n; i++) {
    out[i] = strain(a[i], b[i], c[i]);
    out[n + i] = wall_work(a[i], b[i], c[i], d[i], e[i]);
    out[2 * n + i] = E_s_increment(a[i], b[i], c[i], d[i], e[i]);
    out[3 * n + i] = energy_excess(a[i], b[i], c[i]);
  }
  return 0;
}
#endif
