// Stand-alone timing of the jaxfrac kernel's group step (no JAX, one thread), in both layouts:
// lanes (8 samples per group) and fold (one sample spread over the 8 lanes).
// Build (the kernel includes contract.h, generated from jaxfrac/_contract.py):
//   python -c "import jaxfrac._contract as c; c.write_header('build'); c.write_rkc_table('build', 16)" && \
//   c++ -O3 -march=native -ffp-contract=off -std=c++17 -DJAXFRAC_NO_FFI -I build benchmarks/csrc/kernel_bench.cc \
//          -o build/kernel_bench
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "../../jaxfrac/csrc/kernel.cc"
#include "rkc_table.h"  // RKC_MAX_STAGES and RKC_TABLE: jaxfrac.RKC(max_stages=16).table()

// Storage in whole vectors, 64-byte aligned as the engine's XLA buffers and the kernel's own
// scratch are (a std::vector<double> is only 16-byte aligned: every 512-bit access would
// straddle two cache lines).
using Buf = std::vector<V<double>>;
inline double* data(Buf& b) { return reinterpret_cast<double*>(b.data()); }

// solver < 0: RKC with -solver stages (fold layout)
template <bool FOLD>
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
  std::vector<double> ts;
  for (int rep = 0; rep < 9; rep++) {
    auto t0 = std::chrono::steady_clock::now();
    for (int s = 0; s < steps; s++) {
      if (solver >= 0)
        step_group<double, FOLD>(G, fu0, fv0, fk, fu1, fv1, h, vs, thr, solver, FREE, Crit{FORCE, 0.0}, out);
      else
        rkc_step_group<double, FOLD>(G, fu0, fv0, fk, fu1, fv1, 0.01, -solver, RKC_TABLE + size_t(-solver) * (RKC_MAX_STAGES + 1) * RKC_TABLE_COLS,
                                     1e-9, 1e-9, 2525, vs, thr, FREE, Crit{FORCE, 0.0}, out);
      std::swap(u0, u1), std::swap(v0, v1);
      fu0.base = data(u0), fv0.base = data(v0), fu1.base = data(u1), fv1.base = data(v1);
    }
    ts.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / steps);
  }
  std::sort(ts.begin(), ts.end());
  return ts[ts.size() / 2];
}

int main(int argc, char** argv) {
  int C = argc > 1 ? atoi(argv[1]) : 51, n = argc > 2 ? atoi(argv[2]) : 50;
  int steps = argc > 3 ? atoi(argv[3]) : 200;
  // the Solver codes of contract.h (generated from jaxfrac/_contract.py), never literals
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
}
