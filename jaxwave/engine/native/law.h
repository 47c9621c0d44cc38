// The contact law of jaxwave/engine/contact_law.py, term by term, for one
// contact: generic over the number type T (a float, or a Dual carrying
// tangents), so that the values and the tangent kernel share one formula.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>

#include "inline.h"

namespace jaxwave {
namespace {   // internal linkage: nothing called through the PLT

template <typename T>
JAXWAVE_INLINE T Sqrt(T x) { return std::sqrt(x); }
template <typename T>
JAXWAVE_INLINE T Abs(T x) { return std::abs(x); }
template <typename T>
JAXWAVE_INLINE T Log(T x) { return std::log(x); }

enum Damping : int64_t { kUndamped = 0, kViscoelastic = 1, kTsuji = 2, kRestitution = 3 };

// The material and step: E_eff, G_eff (Pa), mu, the damping coefficient (c
// or e), x_gamma_t, dt (s), lateral width L (m; 0: not periodic).
template <typename T>
struct Law {
  T e_eff, g_eff, mu, c, x_gamma_t, dt, width, inverse_width;   // 1 / L as space.minimum_image takes it
  int64_t damping;
  bool frictional;
  T damping_factor;   // of sqrt(m_eff k_n) (tsuji) or sqrt(1.5 k_n m_eff) (coeff_restitution)
};

template <typename T>
JAXWAVE_INLINE T Dot(const T* a, const T* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

template <typename T>
JAXWAVE_INLINE void Cross(const T* a, const T* b, T* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

// q rounded to the nearest integer, halves to even (jnp.round), without a
// branch or a library call: exact for |q| < 2^(digits - 2).
template <typename T>
JAXWAVE_INLINE T RoundHalfEven(T q) {
  constexpr T big = T(1.5) * T(int64_t{1} << (std::numeric_limits<T>::digits - 1));
  return (q + big) - big;   // IEEE arithmetic: not folded without -ffast-math
}

// space.minimum_image: d - L round(d / L) (width 0: not periodic).
template <typename T>
JAXWAVE_INLINE T MinimumImage(T d, T width, T inverse_width) {
  return width > 0 ? d - width * RoundHalfEven(d * inverse_width) : d;
}

template <typename T>
JAXWAVE_INLINE T TsujiAlpha(T e) {
  const T c[7] = {T(1.2728), T(-4.2783), T(11.087), T(-22.348), T(27.467), T(-18.022), T(4.8218)};
  T power = 1, sum = 0;
  for (int k = 0; k < 7; ++k, power *= e) sum += c[k] * power;
  return sum;
}

template <typename T>
T DampingFactor(int64_t damping, T c) {
  if (damping == kTsuji) return Sqrt(T(2)) * TsujiAlpha(c);
  if (damping != kRestitution) return 0;
  T log_e = Log(c);
  return -T(2) * Sqrt(T(5) / T(6)) * log_e / Sqrt(T(M_PI) * T(M_PI) + log_e * log_e);
}

// eta_n (kg/s) of a touching contact (contact_law.normal_damping_coefficient)
// for one damping model.
template <typename T, int64_t kDamping>
JAXWAVE_INLINE T DashpotOf(const Law<T>& law, T a, T m_eff) {
  T k_n = (T(4) / T(3)) * law.e_eff * a;
  if constexpr (kDamping == kViscoelastic) return law.c * a * m_eff;
  if constexpr (kDamping == kTsuji) return law.damping_factor * Sqrt(m_eff * k_n);
  if constexpr (kDamping == kRestitution) return law.damping_factor * Sqrt(T(1.5) * k_n * m_eff);
  return T(0);
}

template <typename T>
JAXWAVE_INLINE T NormalDamping(const Law<T>& law, T a, T m_eff) {
  if (law.damping == kViscoelastic) return DashpotOf<T, kViscoelastic>(law, a, m_eff);
  if (law.damping == kTsuji) return DashpotOf<T, kTsuji>(law, a, m_eff);
  return DashpotOf<T, kRestitution>(law, a, m_eff);
}

// One touching contact seen from i's side: the force on i (N), n x F_t
// (N; the torque on either partner is -lever times it) and the new history (m).
template <typename T>
struct Result {
  T force[3], moment[3], history[3], normal_force;
};

// contact_law.mindlin_force on a touching contact whose normal force f_n,
// contact radius a and dashpot eta_n are known: writes F_t, n x F_t and the
// new history (m). normal: unit, from the partner to i; v_rel = v_i - v_j;
// spin = R_i w_i + R_j w_j. Without branches (the sliding case is a
// select), so that a loop of it vectorises; kDamped: a tangential dashpot.
template <typename T, bool kDamped>
JAXWAVE_INLINE void Tangential(const Law<T>& law, const T* normal, T a, T f_n, T eta, const T* v_rel, const T* spin,
                       const T* history, T* f_t, T* moment, T* xi) {
  T rot[3], v_t[3], projected[3];
  Cross(spin, normal, rot);
  T cv[3] = {v_rel[0] - rot[0], v_rel[1] - rot[1], v_rel[2] - rot[2]};
  T cv_n = Dot(cv, normal);
  for (int c = 0; c < 3; ++c) v_t[c] = cv[c] - cv_n * normal[c];
  T old_len2 = Dot(history, history);
  T h_n = Dot(history, normal);
  for (int c = 0; c < 3; ++c) projected[c] = history[c] - h_n * normal[c];
  T new_len2 = Dot(projected, projected);
  T scale = Sqrt(old_len2 / new_len2);   // computed either way, then selected: no branch
  scale = new_len2 > 0 ? scale : T(0);
  for (int c = 0; c < 3; ++c) xi[c] = scale * projected[c] + law.dt * v_t[c];
  T k_t = T(8) * law.g_eff * a;
  T eta_t = law.x_gamma_t * eta;
  for (int c = 0; c < 3; ++c) f_t[c] = kDamped ? -k_t * xi[c] - eta_t * v_t[c] : -k_t * xi[c];
  T f_len2 = Dot(f_t, f_t);
  T cap = law.mu * Abs(f_n);
  bool sliding = f_len2 > cap * cap;
  T ratio = cap / Sqrt(f_len2), minus_compliance = T(-1) / k_t;   // used only when sliding
  for (int c = 0; c < 3; ++c) {
    T capped = f_t[c] * ratio;
    T slip = minus_compliance * (kDamped ? capped + eta_t * v_t[c] : capped);
    f_t[c] = sliding ? capped : f_t[c];
    xi[c] = sliding ? slip : xi[c];
  }
  Cross(normal, f_t, moment);
}

// contact_law.normal_force, then contact_law.mindlin_force with friction.
template <typename T>
inline void Evaluate(const Law<T>& law, const T* normal, T overlap, T r_eff, T m_eff, const T* v_rel,
                     const T* spin, const T* history, Result<T>& out) {
  T a = Sqrt(r_eff * overlap);
  T f_n = (T(4) / T(3)) * law.e_eff * a * overlap;
  T eta = 0;
  if (law.damping != kUndamped) {
    eta = NormalDamping(law, a, m_eff);
    f_n -= eta * Dot(v_rel, normal);
  }
  out.normal_force = f_n;
  for (int c = 0; c < 3; ++c) out.force[c] = f_n * normal[c];
  if (!law.frictional) return;
  T f_t[3];
  if (law.damping != kUndamped)
    Tangential<T, true>(law, normal, a, f_n, eta, v_rel, spin, history, f_t, out.moment, out.history);
  else
    Tangential<T, false>(law, normal, a, f_n, eta, v_rel, spin, history, f_t, out.moment, out.history);
  for (int c = 0; c < 3; ++c) out.force[c] += f_t[c];
}

template <typename T>
JAXWAVE_INLINE T HertzEnergy(const Law<T>& law, T overlap, T r_eff) {
  return (T(8) / T(15)) * law.e_eff * Sqrt(r_eff) * overlap * overlap * Sqrt(overlap);
}

}  // namespace
}  // namespace jaxwave
