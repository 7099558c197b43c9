// Stand-alone timing of the jaxfrac kernel's group step (no JAX, one thread).
// Build: c++ -O3 -march=native -ffp-contract=off -std=c++17 -DJAXFRAC_NO_FFI \
//          benchmarks/csrc/kernel_bench.cc -o kernel_bench
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "../../jaxfrac/csrc/kernel.cc"

int main(int argc, char** argv) {
  int C = argc > 1 ? atoi(argv[1]) : 51, n = argc > 2 ? atoi(argv[2]) : 50;
  int steps = argc > 3 ? atoi(argv[3]) : 2000;
  Geo G{C, n};
  int64_t plane = int64_t(C) * n * L;
  std::vector<double> u0(2 * plane, 0.0), v0(2 * plane, 0.0), k(3 * plane, 0.0), u1(2 * plane), v1(2 * plane);
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> U(0, 1);
  for (int f = 0; f < 3; f++)
    for (int c = 0; c < C; c++)
      for (int j = 0; j < n; j++) {
        bool valid = f == 0 ? j < n - (c & 1) - 1 : (c < C - 1 && j < n - 1);
        for (int l = 0; l < L; l++) k[((f * C + c) * n + j) * L + l] = valid ? (U(rng) < 0.1 ? 1.0 : 10.0) : 0.0;
      }
  Field<const double> fu0{u0.data(), L, plane, n}, fv0{v0.data(), L, plane, n}, fk{k.data(), L, plane, n};
  Field<double> fu1{u1.data(), L, plane, n}, fv1{v1.data(), L, plane, n};
  V<double> h = splat<double>(0.01), vs = splat<double>(1e-3), thr = splat<double>(1.0);
  GroupOut<double> out;
  for (int solver = 0; solver < 2; solver++) {
    auto t0 = std::chrono::steady_clock::now();
    for (int s = 0; s < steps; s++) {
      step_group<double>(G, fu0, fv0, fk, fu1, fv1, h, vs, thr, solver, 0, 0, out);
      std::swap(u0, u1), std::swap(v0, v1);
      fu0.base = u0.data(), fv0.base = v0.data(), fu1.base = u1.data(), fv1.base = v1.data();
    }
    double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    printf("%s: %.2f us per group step, %.2f us per sample-step (one core), sigma %.3g\n",
           solver ? "rk4" : "euler", dt / steps * 1e6, dt / steps / L * 1e6, out.sig_l[0]);
  }
  GroupOut<double> o2;
  std::vector<double> sbuf(3 * plane);
  Field<double> fs{sbuf.data(), L, plane, n};
  auto t0 = std::chrono::steady_clock::now();
  for (int s = 0; s < steps; s++) eval_group<double>(G, fu0, fk, fv1, fs, vs, 0, 0, o2);
  double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  printf("full eval: %.2f us per sample\n", dt / steps / L * 1e6);
}
