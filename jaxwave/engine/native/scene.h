// The custom call's arrays as the kernels read them.
#pragma once

#include <cstdint>

namespace jaxwave {
namespace {

// The call's arrays (null where absent). N particles: n grains, then M members.
template <typename T>
struct Scene {
  const T *position, *velocity, *angular_velocity, *radius, *inverse_mass, *member_inverse_mass;
  const int32_t *idx, *body_idx;   // (n, K) and (M, Kb), padded with n
  const T *history, *wall_history, *body_history;
  int64_t n, k, m, kb;
  bool wall, energy;
};

template <typename T>
struct Outputs {
  T *force, *torque, *history, *wall_history, *body_history, *pair_energy, *wall_energy, *virial;
};

template <typename T>
inline void Spin(const Scene<T>& s, int64_t i, T* out) {
  for (int c = 0; c < 3; ++c) out[c] = s.radius[i] * s.angular_velocity[3 * i + c];
}

}  // namespace
}  // namespace jaxwave
