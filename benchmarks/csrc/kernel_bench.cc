// Stand-alone timing of the jaxfrac kernel's group step (no JAX, one thread), in both layouts:
// lanes (L samples per group) and fold (one sample spread over the L lanes). L is 8 with
// AVX-512 and 4 without, as jaxfrac/engine/kernel.py builds the kernel; add -DJAXFRAC_LANES=8 (or 4) to
// the build command to time the other width.
// Build (the kernel includes contract.h, generated from jaxfrac/engine/contract.py):
//   python -c "import jaxfrac.engine.contract as c; c.write_header('build'); c.write_rkc_table('build', 16)" && \
//   c++ -O3 -march=native -ffp-contract=off -std=c++17 -DJAXFRAC_NO_FFI -I build benchmarks/csrc/kernel_bench.cc \
//          -o build/kernel_bench
#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <type_traits>

#include "../../jaxfrac/engine/csrc/kernel.cc"
#include "rkc_table.h"  // RKC_MAX_STAGES and RKC_TABLE: jaxfrac.RKC(max_stages=16).table()

// Storage in whole vectors, 64-byte aligned as the engine's XLA buffers and the kernel's own
// scratch are (a std::vector<double> is only 16-byte aligned: every 512-bit access would
// straddle two cache lines).
using Buf = std::vector<V<double>>;
inline double* data(Buf& b) { return reinterpret_cast<double*>(b.data()); }

// solver < 0: RKC with -solver stages (fold layout). NT > 0: with NT tangent directions (fold
// layout), each repeat timed right after the same steps without tangents; returns the median of
// (time with tangents / time without) over the repeats instead (robust to a shared machine).
template <bool FOLD, int NT = 0>
double time_steps(int C, int n, int steps, int solver) {
  const int R = FOLD ? (n + L - 1) / L : n;
  Geo G{C, R, n};
  int64_t plane = int64_t(C) * R * L;
  Buf u0(2 * plane / L), v0(2 * plane / L), k(3 * plane / L), u1(2 * plane / L), v1(2 * plane / L);
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> U(0, 1);
  for (int f = 0; f < 3; f++)
    for (int c = 0; c < C; c++)
      for (int jl = 0; jl < R; jl++)
        for (int l = 0; l < L; l++) {
          int j = FOLD ? l * R + jl : jl;
          bool valid = f == 0 ? j < n - (c & 1) - 1 : (c < C - 1 && j < n - 1);
          k[(f * C + c) * R + jl][l] = valid ? (U(rng) < 0.1 ? 1.0 : 10.0) : 0.0;
        }
  Field<const double> fu0{data(u0), L, plane, R}, fv0{data(v0), L, plane, R}, fk{data(k), L, plane, R};
  Field<double> fu1{data(u1), L, plane, R}, fv1{data(v1), L, plane, R};
  V<double> h = splat<double>(0.01), vs = splat<double>(1e-3), thr = splat<double>(1.0);
  GroupOut<double> out;
  // tangents: unit tangents of the hard springs' constant in every direction, zero state
  std::vector<Buf> du0(NT, Buf(2 * plane / L)), dv0(NT, Buf(2 * plane / L)), du1(NT, Buf(2 * plane / L)),
      dv1(NT, Buf(2 * plane / L)), dk(NT, Buf(3 * plane / L));
  TanStep<double> ts;
  ts.nt = NT;
  for (int t = 0; t < NT; t++) {
    for (size_t i = 0; i < k.size(); i++)
      for (int l = 0; l < L; l++) dk[t][i][l] = k[i][l] == 10.0 ? 1.0 : 0.0;
    ts.du0[t] = {data(du0[t]), L, plane, R}, ts.dv0[t] = {data(dv0[t]), L, plane, R}, ts.dk[t] = {data(dk[t]), L, plane, R};
    ts.du1[t] = {data(du1[t]), L, plane, R}, ts.dv1[t] = {data(dv1[t]), L, plane, R};
    ts.dk_zero[t] = false;  // tangents of the hard springs' constant: dk is read
    ts.dh[t] = 0, ts.dvs[t] = V<double>{};  // an adaptive step (its size held fixed) and d/dk only
  }
  auto run = [&](auto tag) {  // seconds of this thread's CPU time per step (a shared machine's
    constexpr int nt = decltype(tag)::value;  // other processes do not count)
    timespec c0, c1;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
    for (int s = 0; s < steps; s++) {
      if (solver >= 0)
        step_group<double, FOLD, nt>(G, fu0, fv0, fk, fu1, fv1, h, vs, thr, solver, FREE, Crit{FORCE, 0.0}, out, &ts);
      else
        rkc_step_group<double, FOLD, nt>(G, fu0, fv0, fk, fu1, fv1, 0.01, -solver,
                                         RKC_TABLE + size_t(-solver) * (RKC_MAX_STAGES + 1) * RKC_TABLE_COLS,
                                         1e-9, 1e-9, 2525, vs, thr, FREE, Crit{FORCE, 0.0}, out, &ts);
      std::swap(u0, u1), std::swap(v0, v1);
      fu0.base = data(u0), fv0.base = data(v0), fu1.base = data(u1), fv1.base = data(v1);
    }
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
    return ((c1.tv_sec - c0.tv_sec) + 1e-9 * (c1.tv_nsec - c0.tv_nsec)) / steps;
  };
  std::vector<double> ts_;
  for (int rep = 0; rep < 9; rep++) {
    double plain = run(std::integral_constant<int, 0>{});
    ts_.push_back(NT ? run(std::integral_constant<int, NT>{}) / plain : plain);
  }
  std::sort(ts_.begin(), ts_.end());
  return ts_[ts_.size() / 2];
}

#define FOLD_TAN(nt) time_steps<true, nt>(C, n, steps, solver)
int main(int argc, char** argv) {
  int C = argc > 1 ? atoi(argv[1]) : 51, n = argc > 2 ? atoi(argv[2]) : 50;
  int steps = argc > 3 ? atoi(argv[3]) : 200;
  // the Solver codes of contract.h (generated from jaxfrac/engine/contract.py), never literals
  const std::pair<int, const char*> solvers[] = {{RK4, "rk4"}, {HEUN, "heun"}, {EULER, "euler"}};
  for (auto [solver, name] : solvers) {
    double lanes = time_steps<false>(C, n, steps, solver), fold = time_steps<true>(C, n, steps, solver);
    printf("%s, %d x %d: lanes %.1f us per group step = %.2f us per sample-step; fold %.1f us per sample-step "
           "(fold / lanes per sample: %.2f)\n",
           name, C, n, lanes * 1e6, lanes / L * 1e6, fold * 1e6, fold / (lanes / L));
  }
  for (int stages : {2, 3, 4, 8, 16}) {
    double fold = time_steps<true>(C, n, steps, -stages);
    printf("rkc s = %d, %d x %d: fold %.1f us per sample-step = %.2f us per evaluation\n", stages, C, n, fold * 1e6,
           fold * 1e6 / stages);
  }
  // tangents (the engine's forward mode): cost of a step with 1 and 3 directions over one without
  for (int solver : {int(RK4), -2, -4, -8}) {
    double r1 = FOLD_TAN(1), r3 = FOLD_TAN(3);
    printf("%s: a step with 1 tangent direction costs %.2fx, with 3: %.2fx the step without\n",
           solver == RK4 ? "rk4" : ("rkc s = " + std::to_string(-solver)).c_str(), r1, r3);
  }
}
