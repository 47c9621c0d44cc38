// The transpose of the tangent call (tangent.h): from the cotangents of the
// contact call's outputs, the cotangents of its inputs (positions,
// velocities, angular velocities, radii, inverse masses, histories and the
// law's parameters): reverse mode at the kernel's speed. Each contact's
// adjoint is the contact law of law.h differentiated by hand
// (ContactAdjoint); tests/test_native.py checks it against the tangent
// call by <w, J v> = <J^T w, v>.
//
// A grain pair sits in both its grains' rows. Pass 1 takes each row's own
// side: what a contact sends to its own grain is summed in the row, what
// it sends to the partner is kept in the slot. Pass 2 adds to each grain,
// in slot order, what its partners' slots kept for it. The member rows
// follow, in order, and the parameters' cotangents are summed block by
// block in block order: the result does not depend on the threads.
#pragma once

#include <cstdint>
#include <vector>

#include "blocks.h"
#include "dual.h"
#include "law.h"
#include "scene.h"
#include "tangent.h"

namespace jaxwave {
namespace {

// The cotangents of the call's outputs (null: zero).
template <typename T>
struct OutputBars {
  const T *force, *torque, *history, *wall_history, *body_history, *pair_energy, *wall_energy, *virial;
  T wall_force;
};

// The cotangents of the call's inputs (null: not asked for).
template <typename T>
struct InputBars {
  T *params, *position, *velocity, *angular_velocity, *radius, *inverse_mass, *member_inverse_mass, *history,
      *wall_history, *body_history;
};

// The law's parameters' cotangents: E_eff, G_eff, mu, the damping
// coefficient, x_gamma_t.
template <typename T>
struct LawBars {
  T e = 0, g = 0, mu = 0, c = 0, x_gamma_t = 0;
  void Add(const LawBars& o) {
    e += o.e, g += o.g, mu += o.mu, c += o.c, x_gamma_t += o.x_gamma_t;
  }
};

// One touching contact's inputs seen from i (as Evaluate takes them) and
// what its adjoint gives back.
template <typename T>
struct ContactBars {
  T normal[3] = {0, 0, 0}, overlap = 0, r_eff = 0, m_eff = 0, v_rel[3] = {0, 0, 0}, spin[3] = {0, 0, 0},
    history[3] = {0, 0, 0};
};

// The cotangents a contact's outputs receive: its force on i, its moment
// n x F_t, its new history, its normal force and its Hertz energy.
template <typename T>
struct ContactCotangents {
  T force[3], moment[3], history[3], normal_force, energy;
};

template <typename T>
inline void AddScaled(T* out, T s, const T* v) {
  for (int c = 0; c < 3; ++c) out[c] += s * v[c];
}

template <typename T>
inline void AddCross(T* out, const T* a, const T* b) {
  T x[3];
  Cross(a, b, x);
  for (int c = 0; c < 3; ++c) out[c] += x[c];
}

// d DampingFactor / d c: the damping coefficient's share of eta_n.
template <typename T>
T DampingFactorSlope(int64_t damping, T c) {
  Dual<T, 1> x(c);
  x.d[0] = T(1);
  return DampingFactor(damping, x).d[0];
}

// The intermediates of Tangential (law.h) on one touching contact, which
// its adjoint reads: its force F_t and moment n x F_t among them.
template <typename T>
struct Mindlin {
  T rot[3], cv[3], vt[3], p[3], xi[3], raw[3], f_t[3], moment[3];
  T cvn, old_len2, h_n, new_len2, scale, k_t, eta_t, f_len2, cap, ratio;
  bool keep, sliding;
};

template <typename T>
void MindlinForward(const Law<T>& law, const T* normal, T a, T f_n, T eta, const T* v_rel, const T* spin,
                    const T* history, Mindlin<T>& m) {
  bool damped = law.damping != kUndamped;
  Cross(spin, normal, m.rot);
  for (int c = 0; c < 3; ++c) m.cv[c] = v_rel[c] - m.rot[c];
  m.cvn = Dot(m.cv, normal);
  for (int c = 0; c < 3; ++c) m.vt[c] = m.cv[c] - m.cvn * normal[c];
  m.old_len2 = Dot(history, history), m.h_n = Dot(history, normal);
  for (int c = 0; c < 3; ++c) m.p[c] = history[c] - m.h_n * normal[c];
  m.new_len2 = Dot(m.p, m.p);
  m.keep = m.new_len2 > 0;
  m.scale = m.keep ? std::sqrt(m.old_len2 / m.new_len2) : T(0);
  for (int c = 0; c < 3; ++c) m.xi[c] = m.scale * m.p[c] + law.dt * m.vt[c];
  m.k_t = T(8) * law.g_eff * a, m.eta_t = law.x_gamma_t * eta;
  for (int c = 0; c < 3; ++c) m.raw[c] = damped ? -m.k_t * m.xi[c] - m.eta_t * m.vt[c] : -m.k_t * m.xi[c];
  m.f_len2 = Dot(m.raw, m.raw), m.cap = law.mu * std::abs(f_n);
  m.sliding = m.f_len2 > m.cap * m.cap;
  m.ratio = m.sliding ? m.cap / std::sqrt(m.f_len2) : T(1);
  for (int c = 0; c < 3; ++c) m.f_t[c] = m.sliding ? m.raw[c] * m.ratio : m.raw[c];
  Cross(normal, m.f_t, m.moment);
}

// Mindlin's adjoint: adds to the contact's bars and returns the bars of a
// (contact radius), eta_n and f_n through it; ft_bar: F_t's cotangent.
template <typename T>
void TangentialAdjoint(const Law<T>& law, const Mindlin<T>& m, const T* normal, T a, T f_n, T eta, const T* spin,
                       const T* history, T* ft_bar, const T* xi_out_bar, ContactBars<T>& bar, LawBars<T>& lb,
                       T& a_bar, T& eta_bar, T& fn_bar) {
  bool damped = law.damping != kUndamped;
  T kt_bar = 0, etat_bar = 0, vt_bar[3] = {0, 0, 0}, xi_bar[3] = {0, 0, 0}, raw_bar[3];
  if (m.sliding) {
    T slip[3];
    for (int c = 0; c < 3; ++c) {
      slip[c] = -(damped ? m.f_t[c] + m.eta_t * m.vt[c] : m.f_t[c]) / m.k_t;
      ft_bar[c] -= xi_out_bar[c] / m.k_t;
    }
    kt_bar -= Dot(xi_out_bar, slip) / m.k_t;
    if (damped) {
      etat_bar -= Dot(xi_out_bar, m.vt) / m.k_t;
      AddScaled(vt_bar, -m.eta_t / m.k_t, xi_out_bar);
    }
    T ratio_bar = Dot(ft_bar, m.raw);
    T cap_bar = ratio_bar / std::sqrt(m.f_len2), f_len2_bar = T(-0.5) * ratio_bar * m.ratio / m.f_len2;
    for (int c = 0; c < 3; ++c) raw_bar[c] = m.ratio * ft_bar[c] + T(2) * f_len2_bar * m.raw[c];
    lb.mu += cap_bar * std::abs(f_n);
    fn_bar += cap_bar * law.mu * (f_n > 0 ? T(1) : (f_n < 0 ? T(-1) : T(0)));
  } else {
    for (int c = 0; c < 3; ++c) {
      raw_bar[c] = ft_bar[c];
      xi_bar[c] = xi_out_bar[c];
    }
  }
  kt_bar -= Dot(raw_bar, m.xi);
  AddScaled(xi_bar, -m.k_t, raw_bar);
  if (damped) {
    etat_bar -= Dot(raw_bar, m.vt);
    AddScaled(vt_bar, -m.eta_t, raw_bar);
  }
  lb.x_gamma_t += etat_bar * eta;
  eta_bar += etat_bar * law.x_gamma_t;
  lb.g += T(8) * a * kt_bar;
  a_bar += T(8) * law.g_eff * kt_bar;
  T scale_bar = Dot(xi_bar, m.p), p_bar[3];
  for (int c = 0; c < 3; ++c) p_bar[c] = m.scale * xi_bar[c];
  AddScaled(vt_bar, law.dt, xi_bar);
  if (m.keep) {
    T old_bar = scale_bar / (T(2) * m.scale * m.new_len2), new_bar = -scale_bar * m.scale / (T(2) * m.new_len2);
    AddScaled(p_bar, T(2) * new_bar, m.p);
    AddScaled(bar.history, T(2) * old_bar, history);
  }
  T hn_bar = -Dot(p_bar, normal);
  AddScaled(bar.history, T(1), p_bar);
  AddScaled(bar.normal, -m.h_n, p_bar);
  AddScaled(bar.history, hn_bar, normal);
  AddScaled(bar.normal, hn_bar, history);
  T cvn_bar = -Dot(vt_bar, normal), cv_bar[3];
  AddScaled(bar.normal, -m.cvn, vt_bar);
  for (int c = 0; c < 3; ++c) cv_bar[c] = vt_bar[c] + cvn_bar * normal[c];
  AddScaled(bar.normal, cvn_bar, m.cv);
  AddScaled(bar.v_rel, T(1), cv_bar);
  T rot_bar[3] = {-cv_bar[0], -cv_bar[1], -cv_bar[2]};
  AddCross(bar.spin, normal, rot_bar);
  AddCross(bar.normal, rot_bar, spin);
}

// Evaluate's adjoint: the contact's bars from its outputs' cotangents w.
// Returns its force and moment (the caller's lever and virial need them).
template <typename T>
void ContactAdjoint(const Law<T>& law, T damping_slope, const T* normal, T overlap, T r_eff, T m_eff,
                    const T* v_rel, const T* spin, const T* history, const ContactCotangents<T>& w,
                    ContactBars<T>& bar, LawBars<T>& lb, T* force, T* moment) {
  bool damped = law.damping != kUndamped;
  T a = std::sqrt(r_eff * overlap), k_n = (T(4) / T(3)) * law.e_eff * a;
  T eta = damped ? NormalDamping(law, a, m_eff) : T(0), v_n = Dot(v_rel, normal);
  T f_n = k_n * overlap - (damped ? eta * v_n : T(0));
  Mindlin<T> m;
  T f_t[3] = {0, 0, 0};
  for (int c = 0; c < 3; ++c) moment[c] = 0;
  if (law.frictional) {
    MindlinForward(law, normal, a, f_n, eta, v_rel, spin, history, m);
    for (int c = 0; c < 3; ++c) f_t[c] = m.f_t[c], moment[c] = m.moment[c];
  }
  for (int c = 0; c < 3; ++c) force[c] = f_n * normal[c] + f_t[c];
  T fn_bar = Dot(w.force, normal) + w.normal_force, a_bar = 0, eta_bar = 0;
  AddScaled(bar.normal, f_n, w.force);
  if (law.frictional) {
    T ft_bar[3] = {w.force[0], w.force[1], w.force[2]};
    AddCross(ft_bar, w.moment, normal);   // moment = n x F_t
    AddCross(bar.normal, f_t, w.moment);
    TangentialAdjoint(law, m, normal, a, f_n, eta, spin, history, ft_bar, w.history, bar, lb, a_bar, eta_bar,
                      fn_bar);
  }
  if (damped) {
    eta_bar -= fn_bar * v_n;
    AddScaled(bar.v_rel, -fn_bar * eta, normal);
    AddScaled(bar.normal, -fn_bar * eta, v_rel);
    if (law.damping == kViscoelastic) {
      lb.c += eta_bar * a * m_eff;
      a_bar += eta_bar * law.c * m_eff;
      bar.m_eff += eta_bar * law.c * a;
    } else {   // eta = f(c) sqrt(s k_n m_eff), s = 1 (tsuji) or 1.5
      T s = law.damping == kTsuji ? T(1) : T(1.5), root = std::sqrt(s * k_n * m_eff);
      lb.c += eta_bar * root * damping_slope;
      T product_bar = eta_bar * law.damping_factor / (T(2) * root);
      bar.m_eff += product_bar * s * k_n;
      T kn_bar = product_bar * s * m_eff;
      lb.e += kn_bar * (T(4) / T(3)) * a;
      a_bar += kn_bar * (T(4) / T(3)) * law.e_eff;
    }
  }
  lb.e += fn_bar * (T(4) / T(3)) * a * overlap;
  a_bar += fn_bar * (T(4) / T(3)) * law.e_eff * overlap;
  bar.overlap += fn_bar * k_n;
  if (w.energy != 0) {
    T u = HertzEnergy(law, overlap, r_eff);
    lb.e += w.energy * u / law.e_eff;
    bar.r_eff += w.energy * u / (T(2) * r_eff);
    bar.overlap += w.energy * T(2.5) * u / overlap;
  }
  T q_bar = a_bar / (T(2) * a);
  bar.r_eff += q_bar * overlap;
  bar.overlap += q_bar * r_eff;
}

// A grain pair's geometry (dr = x_i - x_j, its length, the radii): the
// bars of dr and the radii from the contact's bars.
template <typename T>
void PairGeometryAdjoint(const T* dr, T dist, T r_i, T r_j, const ContactBars<T>& b, T* dr_bar, T& ri_bar,
                         T& rj_bar) {
  T inverse = T(1) / dist;
  T dist_bar = -b.overlap - Dot(b.normal, dr) * inverse * inverse;
  for (int c = 0; c < 3; ++c) dr_bar[c] = b.normal[c] * inverse + dist_bar * dr[c] * inverse;
  T sum2 = (r_i + r_j) * (r_i + r_j);
  ri_bar += b.overlap + b.r_eff * r_j * r_j / sum2;
  rj_bar += b.overlap + b.r_eff * r_i * r_i / sum2;
}

constexpr int kPartner = 11;   // what a slot keeps for its partner: x, v, omega (3 each), R, 1/m

// One particle's accumulated bars: position, velocity, angular velocity, radius, inverse mass.
template <typename T>
struct ParticleBars {
  T x[3] = {0, 0, 0}, v[3] = {0, 0, 0}, w[3] = {0, 0, 0}, r = 0, inverse_mass = 0;
  void Add(const T* kept) {
    for (int c = 0; c < 3; ++c) x[c] += kept[c], v[c] += kept[3 + c], w[c] += kept[6 + c];
    r += kept[9], inverse_mass += kept[10];
  }
};

template <typename T>
void Write(const ParticleBars<T>& p, const InputBars<T>& bars, int64_t i) {
  for (int c = 0; c < 3; ++c) {
    if (bars.position) bars.position[3 * i + c] = p.x[c];
    if (bars.velocity) bars.velocity[3 * i + c] = p.v[c];
    if (bars.angular_velocity) bars.angular_velocity[3 * i + c] = p.w[c];
  }
  if (bars.radius) bars.radius[i] = p.r;
  if (bars.inverse_mass) bars.inverse_mass[i] = p.inverse_mass;
}

template <typename T>
inline const T* Row3(const T* a, int64_t i) { return a != nullptr ? a + 3 * i : nullptr; }

template <typename T>
inline void Copy3(const T* a, T* out) {
  for (int c = 0; c < 3; ++c) out[c] = a != nullptr ? a[c] : T(0);
}

// The floor's adjoint on grain i, added to its bars.
template <typename T>
void WallAdjoint(const Law<T>& law, T slope, const Scene<T>& s, const OutputBars<T>& w, const InputBars<T>& bars,
                 int64_t i, ParticleBars<T>& own, LawBars<T>& lb) {
  if (law.frictional && bars.wall_history) std::fill(bars.wall_history + 3 * i, bars.wall_history + 3 * i + 3, T(0));
  T r_i = s.radius[i], overlap = r_i - s.position[3 * i + 1];
  if (!(overlap > 0)) return;
  const T normal[3] = {0, 1, 0};
  T v[3], spin[3] = {0, 0, 0}, history[3], omega[3] = {0, 0, 0};
  Copy3(Row3(s.velocity, i), v);
  if (law.frictional) {
    Copy3(Row3(s.angular_velocity, i), omega);
    for (int c = 0; c < 3; ++c) spin[c] = r_i * omega[c];
  }
  Copy3(law.frictional ? Row3(s.wall_history, i) : nullptr, history);
  ContactCotangents<T> wc;
  T w_torque[3];
  Copy3(Row3(w.force, i), wc.force);
  Copy3(law.frictional ? Row3(w.torque, i) : nullptr, w_torque);
  for (int c = 0; c < 3; ++c) wc.moment[c] = -r_i * w_torque[c];
  Copy3(law.frictional ? Row3(w.wall_history, i) : nullptr, wc.history);
  wc.normal_force = w.wall_force;
  wc.energy = w.wall_energy != nullptr ? w.wall_energy[i] : T(0);
  ContactBars<T> b;
  T m_eff = T(1) / s.inverse_mass[i], force[3], moment[3];
  ContactAdjoint(law, slope, normal, overlap, r_i, m_eff, v, spin, history, wc, b, lb, force, moment);
  own.r += -Dot(w_torque, moment) + b.overlap + b.r_eff + Dot(omega, b.spin);
  own.x[1] -= b.overlap;
  AddScaled(own.v, T(1), b.v_rel);
  AddScaled(own.w, r_i, b.spin);
  own.inverse_mass -= m_eff * m_eff * b.m_eff;
  if (law.frictional && bars.wall_history) std::copy(b.history, b.history + 3, bars.wall_history + 3 * i);
}

// What one pass-1 contact needs from the call: the scene, the cotangents and the bars.
template <typename T>
struct AdjointCall {
  const Law<T>& law;
  T slope;   // DampingFactorSlope
  const Scene<T>& s;
  const OutputBars<T>& w;
  const InputBars<T>& bars;
  T* kept;            // (n K, kPartner)
  uint8_t* touched;   // (n K,)
};

// Pass 1 on the grain pair (i, slot): its own side into own, its partner's into the slot.
template <typename T>
void PairAdjoint(const AdjointCall<T>& call, int64_t i, int64_t slot, int64_t j, const T* dr, T dist,
                 ParticleBars<T>& own, LawBars<T>& lb) {
  const Law<T>& law = call.law;
  const Scene<T>& s = call.s;
  T r_i = s.radius[i], r_j = s.radius[j], overlap = (r_i + r_j) - dist, inverse = T(1) / dist;
  T normal[3] = {dr[0] * inverse, dr[1] * inverse, dr[2] * inverse}, r_eff = r_i * r_j / (r_i + r_j);
  bool damped = law.damping != kUndamped;
  T m_eff = damped ? T(1) / (s.inverse_mass[i] + s.inverse_mass[j]) : T(0);
  T v_rel[3] = {0, 0, 0}, spin[3] = {0, 0, 0}, omega_i[3] = {0, 0, 0}, omega_j[3] = {0, 0, 0}, history[3];
  if (s.velocity != nullptr)
    for (int c = 0; c < 3; ++c) v_rel[c] = s.velocity[3 * i + c] - s.velocity[3 * j + c];
  if (law.frictional) {
    Copy3(Row3(s.angular_velocity, i), omega_i);
    Copy3(Row3(s.angular_velocity, j), omega_j);
    for (int c = 0; c < 3; ++c) spin[c] = r_i * omega_i[c] + r_j * omega_j[c];
  }
  Copy3(law.frictional ? Row3(s.history, slot) : nullptr, history);
  const OutputBars<T>& w = call.w;
  T lever = r_i - T(0.5) * overlap, w_torque[3], w_virial = w.virial != nullptr ? w.virial[i] : T(0);
  ContactCotangents<T> wc;
  Copy3(Row3(w.force, i), wc.force);
  wc.force[1] += T(0.5) * w_virial * dr[1];
  Copy3(law.frictional ? Row3(w.torque, i) : nullptr, w_torque);
  for (int c = 0; c < 3; ++c) wc.moment[c] = -lever * w_torque[c];
  Copy3(law.frictional ? Row3(w.history, slot) : nullptr, wc.history);
  wc.normal_force = 0;
  wc.energy = w.pair_energy != nullptr ? T(0.5) * w.pair_energy[i] : T(0);
  ContactBars<T> b;
  T force[3], moment[3];
  ContactAdjoint(law, call.slope, normal, overlap, r_eff, m_eff, v_rel, spin, history, wc, b, lb, force, moment);
  T lever_bar = -Dot(w_torque, moment);
  b.overlap -= T(0.5) * lever_bar;
  T dr_bar[3], ri_bar = lever_bar, rj_bar = 0;
  PairGeometryAdjoint(dr, dist, r_i, r_j, b, dr_bar, ri_bar, rj_bar);
  dr_bar[1] += T(0.5) * w_virial * force[1];
  T im_bar = -m_eff * m_eff * b.m_eff, *kept = call.kept + kPartner * slot;
  for (int c = 0; c < 3; ++c) {
    own.x[c] += dr_bar[c], own.v[c] += b.v_rel[c], own.w[c] += r_i * b.spin[c];
    kept[c] = -dr_bar[c], kept[3 + c] = -b.v_rel[c], kept[6 + c] = r_j * b.spin[c];
  }
  own.r += ri_bar + Dot(omega_i, b.spin);
  own.inverse_mass += im_bar;
  kept[9] = rj_bar + Dot(omega_j, b.spin);
  kept[10] = im_bar;
  if (law.frictional && call.bars.history) std::copy(b.history, b.history + 3, call.bars.history + 3 * slot);
}

// Pass 1 on rows [begin, end): each row's own side of its contacts and the floor.
template <typename T>
void RowAdjoints(const AdjointCall<T>& call, LawBars<T>& lb, int64_t begin, int64_t end) {
  const Law<T>& law = call.law;
  const Scene<T>& s = call.s;
  for (int64_t i = begin; i < end; ++i) {
    ParticleBars<T> own;
    const T* xi = s.position + 3 * i;
    for (int64_t slot = i * s.k; slot < (i + 1) * s.k; ++slot) {
      call.touched[slot] = 0;
      if (law.frictional && call.bars.history) std::fill(call.bars.history + 3 * slot, call.bars.history + 3 * slot + 3, T(0));
      int64_t j = s.idx[slot];
      if (j >= s.n) continue;
      const T* xj = s.position + 3 * j;
      T dr[3] = {MinimumImage(xi[0] - xj[0], law.width, law.inverse_width), xi[1] - xj[1],
                 MinimumImage(xi[2] - xj[2], law.width, law.inverse_width)};
      T reach = s.radius[i] + s.radius[j], dist2 = dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2];
      if (j == i || !(dist2 < reach * reach)) continue;
      T dist = std::sqrt(dist2);
      if (!(reach - dist > 0)) continue;
      call.touched[slot] = 1;
      PairAdjoint(call, i, slot, j, dr, dist, own, lb);
    }
    if (s.wall) WallAdjoint(law, call.slope, s, call.w, call.bars, i, own, lb);
    Write(own, call.bars, i);
  }
}

// Pass 2 on rows [begin, end): each grain's share of its partners' contacts, in slot order.
template <typename T>
void PartnerAdjoints(const AdjointCall<T>& call, int64_t begin, int64_t end) {
  const Scene<T>& s = call.s;
  for (int64_t j = begin; j < end; ++j) {
    ParticleBars<T> got;
    bool any = false;
    for (int64_t slot = j * s.k; slot < (j + 1) * s.k; ++slot) {
      if (!call.touched[slot]) continue;
      int64_t i = s.idx[slot];
      for (int64_t mirror = i * s.k; mirror < (i + 1) * s.k; ++mirror)
        if (s.idx[mirror] == j && call.touched[mirror]) {
          got.Add(call.kept + kPartner * mirror);
          any = true;
          break;
        }
    }
    if (!any) continue;
    const InputBars<T>& bars = call.bars;
    for (int c = 0; c < 3; ++c) {
      if (bars.position) bars.position[3 * j + c] += got.x[c];
      if (bars.velocity) bars.velocity[3 * j + c] += got.v[c];
      if (bars.angular_velocity) bars.angular_velocity[3 * j + c] += got.w[c];
    }
    if (bars.radius) bars.radius[j] += got.r;
    if (bars.inverse_mass) bars.inverse_mass[j] += got.inverse_mass;
  }
}

// The member rows' adjoint, in order (members do not spin).
template <typename T>
void MemberAdjoints(const AdjointCall<T>& call, LawBars<T>& lb) {
  const Law<T>& law = call.law;
  const Scene<T>& s = call.s;
  const OutputBars<T>& w = call.w;
  const InputBars<T>& bars = call.bars;
  for (int64_t m = 0; m < s.m; ++m) {
    int64_t member = s.n + m;
    Write(ParticleBars<T>{}, bars, member);
    if (bars.member_inverse_mass) bars.member_inverse_mass[m] = 0;
  }
  for (int64_t m = 0; m < s.m; ++m) {
    int64_t member = s.n + m;
    for (int64_t slot = m * s.kb; slot < (m + 1) * s.kb; ++slot) {
      if (law.frictional && bars.body_history) std::fill(bars.body_history + 3 * slot, bars.body_history + 3 * slot + 3, T(0));
      int64_t g = s.body_idx[slot];
      if (g >= s.n) continue;
      const T *xg = s.position + 3 * g, *xm = s.position + 3 * member;
      T dr[3] = {MinimumImage(xg[0] - xm[0], law.width, law.inverse_width), xg[1] - xm[1],
                 MinimumImage(xg[2] - xm[2], law.width, law.inverse_width)};
      T r_g = s.radius[g], r_m = s.radius[member], reach = r_g + r_m, dist2 = Dot(dr, dr);
      if (!(dist2 < reach * reach)) continue;
      T dist = std::sqrt(dist2), overlap = reach - dist;
      if (!(overlap > 0)) continue;
      T inverse = T(1) / dist, normal[3] = {dr[0] * inverse, dr[1] * inverse, dr[2] * inverse};
      T r_eff = r_g * r_m / (r_g + r_m);
      T m_eff = s.member_inverse_mass != nullptr ? T(1) / (s.inverse_mass[g] + s.member_inverse_mass[m]) : T(0);
      T v_rel[3] = {0, 0, 0}, spin[3] = {0, 0, 0}, omega[3] = {0, 0, 0}, history[3];
      if (s.velocity != nullptr)
        for (int c = 0; c < 3; ++c) v_rel[c] = s.velocity[3 * g + c] - s.velocity[3 * member + c];
      if (law.frictional) {
        Copy3(Row3(s.angular_velocity, g), omega);
        for (int c = 0; c < 3; ++c) spin[c] = r_g * omega[c];
      }
      Copy3(law.frictional ? Row3(s.body_history, slot) : nullptr, history);
      T lever = r_g - T(0.5) * overlap, w_torque[3], w_force_m[3];
      T w_virial = w.virial != nullptr ? w.virial[g] + w.virial[member] : T(0);
      ContactCotangents<T> wc;
      Copy3(Row3(w.force, g), wc.force);
      Copy3(Row3(w.force, member), w_force_m);
      for (int c = 0; c < 3; ++c) wc.force[c] -= w_force_m[c];
      wc.force[1] += T(0.5) * w_virial * dr[1];
      Copy3(law.frictional ? Row3(w.torque, g) : nullptr, w_torque);
      for (int c = 0; c < 3; ++c) wc.moment[c] = -lever * w_torque[c];
      Copy3(law.frictional ? Row3(w.body_history, slot) : nullptr, wc.history);
      wc.normal_force = 0;
      wc.energy = w.pair_energy != nullptr ? T(0.5) * (w.pair_energy[g] + w.pair_energy[member]) : T(0);
      ContactBars<T> b;
      T force[3], moment[3];
      ContactAdjoint(law, call.slope, normal, overlap, r_eff, m_eff, v_rel, spin, history, wc, b, lb, force, moment);
      T lever_bar = -Dot(w_torque, moment);
      b.overlap -= T(0.5) * lever_bar;
      T dr_bar[3], rg_bar = lever_bar, rm_bar = 0;
      PairGeometryAdjoint(dr, dist, r_g, r_m, b, dr_bar, rg_bar, rm_bar);
      dr_bar[1] += T(0.5) * w_virial * force[1];
      T im_bar = -m_eff * m_eff * b.m_eff;
      for (int c = 0; c < 3; ++c) {
        if (bars.position) bars.position[3 * g + c] += dr_bar[c], bars.position[3 * member + c] -= dr_bar[c];
        if (bars.velocity) bars.velocity[3 * g + c] += b.v_rel[c], bars.velocity[3 * member + c] -= b.v_rel[c];
        if (bars.angular_velocity) bars.angular_velocity[3 * g + c] += r_g * b.spin[c];
      }
      if (bars.radius) bars.radius[g] += rg_bar + Dot(omega, b.spin), bars.radius[member] += rm_bar;
      if (s.member_inverse_mass != nullptr) {
        if (bars.inverse_mass) bars.inverse_mass[g] += im_bar;
        if (bars.member_inverse_mass) bars.member_inverse_mass[m] += im_bar;
      }
      if (law.frictional && bars.body_history) std::copy(b.history, b.history + 3, bars.body_history + 3 * slot);
    }
  }
}

// Every input's cotangent from the outputs' (the three passes).
template <typename T>
void AdjointsOf(ffi::ThreadPool& pool, const Law<T>& law, const Scene<T>& s, const OutputBars<T>& w,
                const InputBars<T>& bars) {
  thread_local std::vector<T> kept;
  thread_local std::vector<uint8_t> touched;
  kept.resize(static_cast<size_t>(s.n * s.k * kPartner));
  touched.resize(static_cast<size_t>(s.n * s.k));
  AdjointCall<T> call{law, DampingFactorSlope(law.damping, law.c), s, w, bars, kept.data(), touched.data()};
  std::vector<LawBars<T>> blocks(static_cast<size_t>((s.n + kRowBlock - 1) / kRowBlock));
  InBlocks<T>(pool, s.n, [&](int64_t b, int64_t e) {
    RowAdjoints(call, blocks[b / kRowBlock], b, e);
    return T(0);
  });
  InBlocks<T>(pool, s.n, [&](int64_t b, int64_t e) {
    PartnerAdjoints(call, b, e);
    return T(0);
  });
  LawBars<T> total;
  for (const auto& block : blocks) total.Add(block);
  LawBars<T> members;
  MemberAdjoints(call, members);
  total.Add(members);
  if (bars.params) {
    const T values[7] = {total.e, total.g, total.mu, total.c, total.x_gamma_t, T(0), T(0)};
    std::copy(values, values + 7, bars.params);
  }
}

// The adjoint call's arguments and results, in order (native/__init__.py:
// ADJOINT_ARGS, ADJOINT_RESULTS): the primal's arguments, then the
// cotangents of the tangent call's results; the cotangents of its tangents.
enum AdjointArg : size_t {
  kWForce = kBodyHistory + 1, kWTorque, kWHistory, kWWallHistory, kWBodyHistory, kWPairEnergy, kWWallEnergy,
  kWVirial, kWWallForce, kAdjointArgs
};

template <typename T>
ffi::Error AdjointTyped(ffi::ThreadPool& pool, int64_t damping, bool frictional, bool wall, bool energy,
                        ffi::RemainingArgs& args, ffi::RemainingRets& results) {
  std::vector<const T*> in;
  std::vector<std::vector<int64_t>> dims;
  for (size_t a = 0; a < kAdjointArgs; ++a) {
    auto b = args.get<ffi::AnyBuffer>(a);
    if (!b.has_value()) return b.error();
    in.push_back(b->element_count() ? static_cast<const T*>(b->untyped_data()) : nullptr);
    auto d = b->dimensions();
    dims.emplace_back(d.begin(), d.end());
  }
  std::vector<T*> out;
  for (size_t r = 0; r < kDBodyHistory - kDParams + 1; ++r) {
    auto b = results.get<ffi::AnyBuffer>(r);
    if (!b.has_value()) return b.error();
    out.push_back((*b)->element_count() ? static_cast<T*>((*b)->untyped_data()) : nullptr);
  }
  const T* q = in[kParams];
  Law<T> law{q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[6] > 0 ? T(1) / q[6] : T(0), damping, frictional,
             DampingFactor(damping, q[3])};
  auto idx = static_cast<const int32_t*>(static_cast<const void*>(in[kIdx]));
  auto body_idx = static_cast<const int32_t*>(static_cast<const void*>(in[kBodyIdx]));
  Scene<T> s{in[kPosition], in[kVelocity], in[kAngularVelocity], in[kRadius], in[kInverseMass],
             in[kMemberInverseMass], idx, body_idx, in[kHistory], in[kWallHistory], in[kBodyHistory],
             dims[kIdx][0], dims[kIdx][1], dims[kBodyIdx][0], dims[kBodyIdx][1], wall, energy};
  OutputBars<T> w{in[kWForce], in[kWTorque], in[kWHistory], in[kWWallHistory], in[kWBodyHistory],
                  in[kWPairEnergy], in[kWWallEnergy], in[kWVirial],
                  in[kWWallForce] != nullptr ? *in[kWWallForce] : T(0)};
  InputBars<T> bars{out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], out[9]};
  AdjointsOf(pool, law, s, w, bars);
  return ffi::Error::Success();
}

ffi::Error ContactsAdjoint(ffi::ThreadPool pool, int64_t damping, int64_t frictional, int64_t wall, int64_t energy,
                           ffi::RemainingArgs args, ffi::RemainingRets results) {
  if (args.size() != kAdjointArgs || results.size() != kDBodyHistory - kDParams + 1)
    return ffi::Error::InvalidArgument("contacts adjoint: wrong number of arguments or results");
  auto position = args.get<ffi::AnyBuffer>(kPosition);
  if (!position.has_value()) return position.error();
  if (position->element_type() == ffi::F64)
    return AdjointTyped<double>(pool, damping, frictional != 0, wall != 0, energy != 0, args, results);
  if (position->element_type() == ffi::F32)
    return AdjointTyped<float>(pool, damping, frictional != 0, wall != 0, energy != 0, args, results);
  return ffi::Error::InvalidArgument("contacts adjoint: positions must be f32 or f64");
}

}  // namespace
}  // namespace jaxwave
