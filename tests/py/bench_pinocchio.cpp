// Pinocchio's rnea / crba / computeGeneralizedGravity timed in C++ on the model Pinocchio built
// from the URDF exported by `modrob urdf` (saved by pin.Model.saveToText in Python, because the
// wheel does not ship urdfdom's model headers), with the same method as `modrob bench dynamics`: 256 pre-generated random states,
// warm-up, 41 batches of >= ~2 ms, median of ns per call. Built by bench_pinocchio.py against the
// headers and libraries shipped in the `pin` wheel (plus `cmeel-eigen`), with -O3 -DNDEBUG.
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <random>
#include <vector>

namespace pin = pinocchio;
using Clock = std::chrono::steady_clock;

struct Figure { double median, best; };

template <class F> Figure time_it(F f, int states) {
  const int batches = 41;
  auto t0 = Clock::now();
  for (int k = 0; k < states; ++k) f(k);
  double one = std::chrono::duration<double>(Clock::now() - t0).count();
  int passes = std::max(1, std::min(10000, int(2e-3 / std::max(one, 1e-9)) + 1));
  std::vector<double> v;
  for (int b = 0; b < batches; ++b) {
    auto t = Clock::now();
    for (int p = 0; p < passes; ++p)
      for (int k = 0; k < states; ++k) f(k);
    v.push_back(std::chrono::duration<double, std::nano>(Clock::now() - t).count() / (passes * states));
  }
  std::sort(v.begin(), v.end());
  return {v[batches / 2], v[0]};
}

int main(int argc, char **argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s MODEL.txt (pin.Model.saveToText)\n", argv[0]);
    return 2;
  }
  pin::Model model;
  model.loadFromText(argv[1]);
  pin::Data data(model);
  const int n = model.nv, states = 256;
  std::mt19937_64 rng(0x5EED);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Eigen::VectorXd> q(states), v(states), a(states);
  for (int k = 0; k < states; ++k) {
    q[k] = Eigen::VectorXd(n); v[k] = Eigen::VectorXd(n); a[k] = Eigen::VectorXd(n);
    for (int i = 0; i < n; ++i) { q[k][i] = 3.1 * u(rng); v[k][i] = 3.1 * u(rng); a[k][i] = 6.2 * u(rng); }
  }
  volatile double sink = 0;
  Figure rnea = time_it([&](int k) { sink = sink + pin::rnea(model, data, q[k], v[k], a[k])[0]; }, states);
  Figure grav = time_it([&](int k) { sink = sink + pin::computeGeneralizedGravity(model, data, q[k])[0]; }, states);
  Figure crba = time_it([&](int k) { sink = sink + pin::crba(model, data, q[k])(0, 0); }, states);
  Figure fk = time_it([&](int k) { pin::forwardKinematics(model, data, q[k]); sink = sink + data.oMi[n].translation()[0]; }, states);
  std::printf("{\"joints\": %d, \"rnea_ns\": %.1f, \"gravity_ns\": %.1f, \"crba_ns\": %.1f, "
              "\"forward_kinematics_ns\": %.1f, \"best_batch_ns\": [%.1f, %.1f, %.1f, %.1f]}\n",
              n, rnea.median, grav.median, crba.median, fk.median, rnea.best, grav.best, crba.best, fk.best);
  return 0;
}
