// Forward-mode numbers: a value and K tangents carried together, so that the
// contact law of law.h, written once over its number type, evaluates its
// own JVP along K directions at once. Comparisons look at the value only,
// as jnp.where's predicate does; Abs has the tangent of jnp.abs.
#pragma once

#include <cmath>

#include "inline.h"

namespace jaxwave {
namespace {   // internal linkage: inlined, never called through the PLT

template <typename T, int K>
struct Dual {
  using Scalar = T;
  T v;
  T d[K];
  Dual() = default;
  Dual(T value) : v(value) {   // a constant: no tangent
    for (int k = 0; k < K; ++k) d[k] = T(0);
  }
};

template <typename T, int K>
using ScalarOf = typename Dual<T, K>::Scalar;   // a non-deduced scalar operand

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator+(const Dual<T, K>& a, const Dual<T, K>& b) {
  Dual<T, K> r;
  r.v = a.v + b.v;
  for (int k = 0; k < K; ++k) r.d[k] = a.d[k] + b.d[k];
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator-(const Dual<T, K>& a, const Dual<T, K>& b) {
  Dual<T, K> r;
  r.v = a.v - b.v;
  for (int k = 0; k < K; ++k) r.d[k] = a.d[k] - b.d[k];
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator-(const Dual<T, K>& a) {
  Dual<T, K> r;
  r.v = -a.v;
  for (int k = 0; k < K; ++k) r.d[k] = -a.d[k];
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator*(const Dual<T, K>& a, const Dual<T, K>& b) {
  Dual<T, K> r;
  r.v = a.v * b.v;
  for (int k = 0; k < K; ++k) r.d[k] = a.d[k] * b.v + a.v * b.d[k];
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator/(const Dual<T, K>& a, const Dual<T, K>& b) {
  Dual<T, K> r;
  r.v = a.v / b.v;
  for (int k = 0; k < K; ++k) r.d[k] = (a.d[k] - r.v * b.d[k]) / b.v;
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator+(const Dual<T, K>& a, ScalarOf<T, K> b) { return a + Dual<T, K>(b); }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator+(ScalarOf<T, K> a, const Dual<T, K>& b) { return Dual<T, K>(a) + b; }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator-(const Dual<T, K>& a, ScalarOf<T, K> b) { return a - Dual<T, K>(b); }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator-(ScalarOf<T, K> a, const Dual<T, K>& b) { return Dual<T, K>(a) - b; }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator*(const Dual<T, K>& a, ScalarOf<T, K> b) { return a * Dual<T, K>(b); }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator*(ScalarOf<T, K> a, const Dual<T, K>& b) { return Dual<T, K>(a) * b; }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator/(const Dual<T, K>& a, ScalarOf<T, K> b) { return a / Dual<T, K>(b); }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> operator/(ScalarOf<T, K> a, const Dual<T, K>& b) { return Dual<T, K>(a) / b; }

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K>& operator+=(Dual<T, K>& a, const Dual<T, K>& b) { return a = a + b; }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K>& operator-=(Dual<T, K>& a, const Dual<T, K>& b) { return a = a - b; }
template <typename T, int K>
JAXWAVE_INLINE Dual<T, K>& operator*=(Dual<T, K>& a, const Dual<T, K>& b) { return a = a * b; }

template <typename T, int K>
JAXWAVE_INLINE bool operator>(const Dual<T, K>& a, const Dual<T, K>& b) { return a.v > b.v; }
template <typename T, int K>
JAXWAVE_INLINE bool operator>(const Dual<T, K>& a, ScalarOf<T, K> b) { return a.v > b; }
template <typename T, int K>
JAXWAVE_INLINE bool operator<(const Dual<T, K>& a, ScalarOf<T, K> b) { return a.v < b; }

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> Sqrt(const Dual<T, K>& a) {
  Dual<T, K> r;
  r.v = std::sqrt(a.v);
  T half_inverse = T(0.5) / r.v;
  for (int k = 0; k < K; ++k) r.d[k] = a.d[k] * half_inverse;
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> Log(const Dual<T, K>& a) {
  Dual<T, K> r;
  r.v = std::log(a.v);
  for (int k = 0; k < K; ++k) r.d[k] = a.d[k] / a.v;
  return r;
}

template <typename T, int K>
JAXWAVE_INLINE Dual<T, K> Abs(const Dual<T, K>& a) {
  T sign = a.v > 0 ? T(1) : (a.v < 0 ? T(-1) : T(0));
  Dual<T, K> r;
  r.v = std::abs(a.v);
  for (int k = 0; k < K; ++k) r.d[k] = sign * a.d[k];
  return r;
}

}  // namespace
}  // namespace jaxwave
