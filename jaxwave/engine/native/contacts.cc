// The contact forces of jaxwave.engine.forces.contact_forces, written for the
// CPU as one XLA custom call: grain rows, the floor and the rigid-body member
// rows.
//
// A grain pair (i, j) sits in both grains' rows, and each row evaluates it
// from its own side, as the XLA kernel does: the arithmetic is antisymmetric
// term by term, so the two evaluations are exact opposites and so are the
// two history copies. A row needs no other row's results: rows are split
// into blocks over XLA's intra-op threads, each summed in slot order, so the
// result does not depend on the threads. The contact law (law.h) follows
// jaxwave/engine/contact_law.py term by term; its derivatives are the
// tangent and adjoint calls (tangent.h, adjoint.h).

#include <algorithm>
#include <cstdint>
#include <vector>

#include "blocks.h"
#include "law.h"
#include "scene.h"
#include "adjoint.h"
#include "tangent.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace jaxwave {
namespace {

// The grain pairs a block of rows evaluates: filled by the scan (slot,
// displacement, radii), then the gathered inputs, the normal part and,
// with friction, the tangential part.
template <typename T>
struct Candidates {
  std::vector<int64_t> slot, row;
  std::vector<T> dx, dy, dz, ri, rj, inverse_mi, inverse_mj, vx, vy, vz;   // inputs
  std::vector<T> nx, ny, nz, overlap, r_eff, a, f_n, eta, energy;       // the normal part
  std::vector<T> spin[3], history[3];                                    // friction's inputs
  std::vector<T> f_t[3], moment[3], new_history[3];                      // the tangential part
  void reserve(int64_t n, bool frictional) {
    for (auto* v : {&slot, &row}) v->resize(n);
    for (auto* v : {&dx, &dy, &dz, &ri, &rj, &inverse_mi, &inverse_mj, &vx, &vy, &vz, &nx, &ny, &nz, &overlap,
                    &r_eff, &a, &f_n, &eta, &energy})
      v->resize(n);
    if (frictional)
      for (int c = 0; c < 3; ++c)
        for (auto* v : {&spin[c], &history[c], &f_t[c], &moment[c], &new_history[c]}) v->resize(n);
  }
};

// contact_law.normal_force (and the Hertz energy) of candidates [0, count),
// elementwise in one loop without branches, which the compiler vectorises
// (one instance per damping model and energy flag). A candidate whose
// overlap rounds to <= 0 gets overlap 0 and no force.
template <typename T, int64_t kDamping, bool kEnergy>
void NormalLoop(const Law<T>& law, int64_t count, Candidates<T>& c) {
  const T *__restrict dx = c.dx.data(), *__restrict dy = c.dy.data(), *__restrict dz = c.dz.data();
  const T *__restrict ri = c.ri.data(), *__restrict rj = c.rj.data();
  const T *__restrict imi = c.inverse_mi.data(), *__restrict imj = c.inverse_mj.data();
  const T *__restrict vx = c.vx.data(), *__restrict vy = c.vy.data(), *__restrict vz = c.vz.data();
  T *__restrict nx = c.nx.data(), *__restrict ny = c.ny.data(), *__restrict nz = c.nz.data();
  T *__restrict ov = c.overlap.data(), *__restrict re = c.r_eff.data(), *__restrict ca = c.a.data();
  T *__restrict fn = c.f_n.data(), *__restrict eta = c.eta.data(), *__restrict u = c.energy.data();
  const T stiffness = (T(4) / T(3)) * law.e_eff, energy_scale = (T(8) / T(15)) * law.e_eff;
#pragma GCC ivdep   // the arrays are distinct (GCC does not read restrict on locals)
  for (int64_t t = 0; t < count; ++t) {
    T dist = std::sqrt(dx[t] * dx[t] + dy[t] * dy[t] + dz[t] * dz[t]);
    T inv_dist = T(1) / dist;
    T n0 = dx[t] * inv_dist, n1 = dy[t] * inv_dist, n2 = dz[t] * inv_dist;
    T overlap = (ri[t] + rj[t]) - dist;
    overlap = overlap > 0 ? overlap : T(0);
    T r_eff = ri[t] * rj[t] / (ri[t] + rj[t]);
    T a = std::sqrt(r_eff * overlap);
    T f = stiffness * a * overlap;
    T e = 0;
    if constexpr (kDamping != kUndamped) {
      e = DashpotOf<T, kDamping>(law, a, T(1) / (imi[t] + imj[t]));
      f -= e * (vx[t] * n0 + vy[t] * n1 + vz[t] * n2);
    }
    nx[t] = n0;
    ny[t] = n1;
    nz[t] = n2;
    ov[t] = overlap;
    re[t] = r_eff;
    ca[t] = a;
    fn[t] = f;
    eta[t] = e;
    if constexpr (kEnergy) u[t] = energy_scale * std::sqrt(r_eff) * overlap * overlap * std::sqrt(overlap);
  }
}

template <typename T, int64_t kDamping>
void NormalParts(const Law<T>& law, bool energy, int64_t count, Candidates<T>& c) {
  if (energy) NormalLoop<T, kDamping, true>(law, count, c);
  else NormalLoop<T, kDamping, false>(law, count, c);
}

template <typename T>
void NormalParts(const Law<T>& law, bool energy, int64_t count, Candidates<T>& c) {
  switch (law.damping) {
    case kViscoelastic: return NormalParts<T, kViscoelastic>(law, energy, count, c);
    case kTsuji: return NormalParts<T, kTsuji>(law, energy, count, c);
    case kRestitution: return NormalParts<T, kRestitution>(law, energy, count, c);
    default: return NormalParts<T, kUndamped>(law, energy, count, c);
  }
}

// contact_law.mindlin_force of candidates [0, count) (their normal parts
// known), elementwise in one loop, which the compiler vectorises.
template <typename T, bool kDamped>
void TangentialLoop(const Law<T>& law, int64_t count, Candidates<T>& c) {
#pragma GCC ivdep   // the arrays are distinct
  for (int64_t t = 0; t < count; ++t) {
    const T normal[3] = {c.nx[t], c.ny[t], c.nz[t]}, v_rel[3] = {c.vx[t], c.vy[t], c.vz[t]};
    const T spin[3] = {c.spin[0][t], c.spin[1][t], c.spin[2][t]};
    const T history[3] = {c.history[0][t], c.history[1][t], c.history[2][t]};
    T f_t[3], moment[3], xi[3];
    Tangential<T, kDamped>(law, normal, c.a[t], c.f_n[t], c.eta[t], v_rel, spin, history, f_t, moment, xi);
    for (int k = 0; k < 3; ++k) {
      c.f_t[k][t] = f_t[k];
      c.moment[k][t] = moment[k];
      c.new_history[k][t] = xi[k];
    }
  }
}

// The floor y = 0 on grain i (R_eff = R_i, m_eff = m_i): adds its force and
// torque to the row's sums; returns its normal force.
template <typename T>
T Wall(const Law<T>& law, const Scene<T>& s, const Outputs<T>& out, int64_t i, T* sums, T* strain) {
  T* history = law.frictional ? out.wall_history + 3 * i : nullptr;
  if (history != nullptr) std::fill(history, history + 3, T(0));
  if (out.wall_energy != nullptr) out.wall_energy[i] = 0;
  T overlap = s.radius[i] - s.position[3 * i + 1];
  if (!(overlap > 0)) return 0;
  const T normal[3] = {0, 1, 0}, zero[3] = {0, 0, 0};
  T spin[3] = {0, 0, 0};
  if (law.frictional) Spin(s, i, spin);
  const T* v = s.velocity != nullptr ? s.velocity + 3 * i : zero;
  Result<T> r{};
  Evaluate(law, normal, overlap, s.radius[i], T(1) / s.inverse_mass[i], v, spin,
           law.frictional ? s.wall_history + 3 * i : zero, r);
  for (int c = 0; c < 3; ++c) {
    sums[c] += r.force[c];
    sums[3 + c] -= s.radius[i] * r.moment[c];
  }
  if (history != nullptr) std::copy(r.history, r.history + 3, history);
  if (out.wall_energy != nullptr) {
    out.wall_energy[i] = HertzEnergy(law, overlap, s.radius[i]);
    *strain = std::max(*strain, overlap / s.radius[i]);
  }
  return r.normal_force;
}

// The touching partners of rows [begin, end), in row and slot order, into
// c (slot, row, displacement, radii, masses, relative velocity, and with
// friction the spins and histories): found without branches. Zeroes the
// rows' histories; returns how many.
template <typename T>
int64_t Touching(const Law<T>& law, const Scene<T>& s, const Outputs<T>& out, int64_t begin, int64_t end,
                 Candidates<T>& c) {
  c.reserve((end - begin) * s.k, law.frictional);
  int64_t count = 0;
  for (int64_t i = begin; i < end; ++i) {
    const T* xi = s.position + 3 * i;
    for (int64_t slot = i * s.k; slot < (i + 1) * s.k; ++slot) {
      int64_t j = s.idx[slot];
      if (j >= s.n) break;   // a row holds its partners first, then pads
      const T* xj = s.position + 3 * j;
      T dx = MinimumImage(xi[0] - xj[0], law.width, law.inverse_width), dy = xi[1] - xj[1];
      T dz = MinimumImage(xi[2] - xj[2], law.width, law.inverse_width);
      T reach = s.radius[i] + s.radius[j];
      c.slot[count] = slot;
      c.row[count] = i;
      c.dx[count] = dx;
      c.dy[count] = dy;
      c.dz[count] = dz;
      c.ri[count] = s.radius[i];
      c.rj[count] = s.radius[j];
      count += (j != i) & (dx * dx + dy * dy + dz * dz < reach * reach);
    }
  }
  bool damped = law.damping != kUndamped;
  for (int64_t t = 0; t < count; ++t) {
    int64_t i = c.row[t], j = s.idx[c.slot[t]];
    if (damped) {
      c.inverse_mi[t] = s.inverse_mass[i];
      c.inverse_mj[t] = s.inverse_mass[j];
    }
    if (s.velocity != nullptr) {
      c.vx[t] = s.velocity[3 * i] - s.velocity[3 * j];
      c.vy[t] = s.velocity[3 * i + 1] - s.velocity[3 * j + 1];
      c.vz[t] = s.velocity[3 * i + 2] - s.velocity[3 * j + 2];
    }
    if (law.frictional) {
      T spin_i[3], spin_j[3];
      Spin(s, i, spin_i);
      Spin(s, j, spin_j);
      for (int k = 0; k < 3; ++k) {
        c.spin[k][t] = spin_i[k] + spin_j[k];
        c.history[k][t] = s.history[3 * c.slot[t] + k];
      }
    }
  }
  // Only now: the new history may be the old one's buffer (aliased by the call).
  if (law.frictional) std::fill(out.history + 3 * begin * s.k, out.history + 3 * end * s.k, T(0));
  return count;
}

// Rows [begin, end): every touching partner's contact (normal part
// vectorised over the block, then the tangential part), summed in slot
// order, then the floor. Returns the largest strain.
template <typename T>
T Rows(const Law<T>& law, const Scene<T>& s, const Outputs<T>& out, T* wall_normal, int64_t begin, int64_t end) {
  thread_local Candidates<T> c;
  int64_t count = Touching(law, s, out, begin, end, c);
  NormalParts(law, s.energy, count, c);
  if (law.frictional && law.damping != kUndamped) TangentialLoop<T, true>(law, count, c);
  else if (law.frictional) TangentialLoop<T, false>(law, count, c);
  T strain = 0;
  int64_t t = 0;
  for (int64_t i = begin; i < end; ++i) {
    T sums[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (; t < count && c.row[t] == i; ++t) {
      if (!(c.overlap[t] > 0)) continue;
      T force[3] = {c.f_n[t] * c.nx[t], c.f_n[t] * c.ny[t], c.f_n[t] * c.nz[t]};
      if (law.frictional) {
        T lever = s.radius[i] - T(0.5) * c.overlap[t];
        T* history = out.history + 3 * c.slot[t];
        for (int k = 0; k < 3; ++k) {
          force[k] += c.f_t[k][t];
          sums[3 + k] -= lever * c.moment[k][t];
          history[k] = c.new_history[k][t];
        }
      }
      for (int k = 0; k < 3; ++k) sums[k] += force[k];
      if (s.energy) {
        sums[6] += T(0.5) * c.energy[t];
        sums[7] += T(0.5) * force[1] * c.dy[t];
        strain = std::max(strain, c.overlap[t] / c.r_eff[t]);
      }
    }
    wall_normal[i] = s.wall ? Wall(law, s, out, i, sums, &strain) : T(0);
    for (int k = 0; k < 3; ++k) out.force[3 * i + k] = sums[k];
    if (law.frictional)
      for (int k = 0; k < 3; ++k) out.torque[3 * i + k] = sums[3 + k];
    if (s.energy) {
      out.pair_energy[i] = sums[6];
      out.virial[i] = sums[7];
    }
  }
  return strain;
}

// The member rows, in order: grain body_idx[m, k] against member m (members
// do not spin); returns their largest strain.
template <typename T>
T Members(const Law<T>& law, const Scene<T>& s, const Outputs<T>& out) {
  T strain = 0;
  const T zero[3] = {0, 0, 0};
  for (int64_t m = 0; m < s.m; ++m) {
    int64_t member = s.n + m;
    T* member_force = out.force + 3 * member;
    std::fill(member_force, member_force + 3, T(0));
    if (law.frictional) std::fill(out.torque + 3 * member, out.torque + 3 * member + 3, T(0));
    if (s.energy) out.pair_energy[member] = out.virial[member] = 0;
    for (int64_t slot = m * s.kb; slot < (m + 1) * s.kb; ++slot) {
      int64_t g = s.body_idx[slot];
      T* history = law.frictional ? out.body_history + 3 * slot : nullptr;
      if (history != nullptr) std::fill(history, history + 3, T(0));
      if (g >= s.n) continue;   // pads (the nearest grains come first, but the fill above must reach every slot)
      const T *xg = s.position + 3 * g, *xm = s.position + 3 * member;
      T dr[3] = {MinimumImage(xg[0] - xm[0], law.width, law.inverse_width), xg[1] - xm[1],
                 MinimumImage(xg[2] - xm[2], law.width, law.inverse_width)};
      T reach = s.radius[g] + s.radius[member], dist2 = Dot(dr, dr);
      if (!(dist2 < reach * reach)) continue;
      T dist = std::sqrt(dist2);
      T overlap = reach - dist;
      if (!(overlap > 0)) continue;
      T inv_dist = T(1) / dist;
      T normal[3] = {dr[0] * inv_dist, dr[1] * inv_dist, dr[2] * inv_dist};
      T r_eff = s.radius[g] * s.radius[member] / (s.radius[g] + s.radius[member]);
      T m_eff = s.member_inverse_mass != nullptr ? T(1) / (s.inverse_mass[g] + s.member_inverse_mass[m]) : T(0);
      T v_rel[3] = {0, 0, 0}, spin[3] = {0, 0, 0};
      if (s.velocity != nullptr)
        for (int c = 0; c < 3; ++c) v_rel[c] = s.velocity[3 * g + c] - s.velocity[3 * member + c];
      if (law.frictional) Spin(s, g, spin);
      Result<T> r{};
      Evaluate(law, normal, overlap, r_eff, m_eff, v_rel, spin, law.frictional ? s.body_history + 3 * slot : zero,
               r);
      T lever = s.radius[g] - T(0.5) * overlap;
      for (int c = 0; c < 3; ++c) {
        out.force[3 * g + c] += r.force[c];
        member_force[c] -= r.force[c];
        if (law.frictional) out.torque[3 * g + c] -= lever * r.moment[c];
      }
      if (history != nullptr) std::copy(r.history, r.history + 3, history);
      if (s.energy) {
        T half_u = T(0.5) * HertzEnergy(law, overlap, r_eff), half_virial = T(0.5) * r.force[1] * dr[1];
        out.pair_energy[g] += half_u;
        out.pair_energy[member] += half_u;
        out.virial[g] += half_virial;
        out.virial[member] += half_virial;
        strain = std::max(strain, overlap / r_eff);
      }
    }
  }
  return strain;
}

struct Buffers {
  ffi::AnyBuffer params, position, velocity, angular_velocity, radius, inverse_mass, member_inverse_mass;
  ffi::BufferR2<ffi::S32> idx, body_idx;
  ffi::AnyBuffer history, wall_history, body_history;
};

struct Results {
  ffi::Result<ffi::AnyBuffer> force, torque, history, wall_history, body_history, pair_energy, wall_energy, virial,
      wall_force, strain;
};

template <typename T>
ffi::Error Typed(ffi::ThreadPool& pool, int64_t damping, int64_t frictional, int64_t wall, int64_t energy,
                 Buffers& in, Results& res) {
  const T* q = In<T>(in.params);
  Law<T> law{q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[6] > 0 ? T(1) / q[6] : T(0), damping, frictional != 0,
             DampingFactor(damping, q[3])};
  auto rows = in.idx.dimensions(), body_rows = in.body_idx.dimensions();
  Scene<T> s{In<T>(in.position), In<T>(in.velocity), In<T>(in.angular_velocity), In<T>(in.radius),
             In<T>(in.inverse_mass), In<T>(in.member_inverse_mass), in.idx.typed_data(), in.body_idx.typed_data(),
             In<T>(in.history), In<T>(in.wall_history), In<T>(in.body_history), rows[0], rows[1], body_rows[0],
             body_rows[1], wall != 0, energy != 0};
  if (law.frictional && (s.angular_velocity == nullptr || s.history == nullptr))
    return ffi::Error::InvalidArgument("contacts: friction needs angular velocities and a history");
  if ((law.frictional || damping != kUndamped) && s.velocity == nullptr)
    return ffi::Error::InvalidArgument("contacts: friction or damping needs velocities");
  Outputs<T> out{Out<T>(res.force), Out<T>(res.torque), Out<T>(res.history), Out<T>(res.wall_history),
                 Out<T>(res.body_history), Out<T>(res.pair_energy), Out<T>(res.wall_energy), Out<T>(res.virial)};
  thread_local std::vector<T> wall_normals;
  wall_normals.resize(s.n);
  T* wall_normal = wall_normals.data();   // this thread's: the pool's threads have their own thread_locals
  T strain = InBlocks<T>(pool, s.n, [&](int64_t b, int64_t e) { return Rows(law, s, out, wall_normal, b, e); });
  T wall_force = 0;
  for (int64_t i = 0; i < s.n; ++i) wall_force += wall_normal[i];
  strain = std::max(strain, Members(law, s, out));
  *Out<T>(res.wall_force) = wall_force;
  if (T* max_strain = Out<T>(res.strain)) *max_strain = strain;
  return ffi::Error::Success();
}

ffi::Error Contacts(ffi::ThreadPool pool, int64_t damping, int64_t frictional, int64_t wall, int64_t energy,
                    ffi::AnyBuffer params, ffi::AnyBuffer position, ffi::AnyBuffer velocity,
                    ffi::AnyBuffer angular_velocity, ffi::AnyBuffer radius, ffi::AnyBuffer inverse_mass,
                    ffi::AnyBuffer member_inverse_mass, ffi::BufferR2<ffi::S32> idx, ffi::BufferR2<ffi::S32> body_idx,
                    ffi::AnyBuffer history, ffi::AnyBuffer wall_history, ffi::AnyBuffer body_history,
                    ffi::Result<ffi::AnyBuffer> force, ffi::Result<ffi::AnyBuffer> torque,
                    ffi::Result<ffi::AnyBuffer> new_history, ffi::Result<ffi::AnyBuffer> new_wall_history,
                    ffi::Result<ffi::AnyBuffer> new_body_history, ffi::Result<ffi::AnyBuffer> pair_energy,
                    ffi::Result<ffi::AnyBuffer> wall_energy, ffi::Result<ffi::AnyBuffer> virial,
                    ffi::Result<ffi::AnyBuffer> wall_force, ffi::Result<ffi::AnyBuffer> strain) {
  if (damping < kUndamped || damping > kRestitution)
    return ffi::Error::InvalidArgument("contacts: damping must be 0-3");
  Buffers in{params, position, velocity, angular_velocity, radius, inverse_mass, member_inverse_mass,
             idx, body_idx, history, wall_history, body_history};
  Results res{force, torque, new_history, new_wall_history, new_body_history, pair_energy, wall_energy, virial,
              wall_force, strain};
  if (position.element_type() == ffi::F64) return Typed<double>(pool, damping, frictional, wall, energy, in, res);
  if (position.element_type() == ffi::F32) return Typed<float>(pool, damping, frictional, wall, energy, in, res);
  return ffi::Error::InvalidArgument("contacts: positions must be f32 or f64");
}

}  // namespace
}  // namespace jaxwave

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxwaveContacts, jaxwave::Contacts,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::ThreadPool>()
                                  .Attr<int64_t>("damping")
                                  .Attr<int64_t>("frictional")
                                  .Attr<int64_t>("wall")
                                  .Attr<int64_t>("energy")
                                  .Arg<ffi::AnyBuffer>()   // params (7,)
                                  .Arg<ffi::AnyBuffer>()   // position (N, 3)
                                  .Arg<ffi::AnyBuffer>()   // velocity (N, 3)
                                  .Arg<ffi::AnyBuffer>()   // angular velocity (N, 3) or (0,)
                                  .Arg<ffi::AnyBuffer>()   // radius (N,)
                                  .Arg<ffi::AnyBuffer>()   // inverse mass (N,)
                                  .Arg<ffi::AnyBuffer>()   // member inverse mass (M,) or (0,)
                                  .Arg<ffi::BufferR2<ffi::S32>>()   // grain rows (n, K)
                                  .Arg<ffi::BufferR2<ffi::S32>>()   // member rows (M, Kb), (0, 0) without bodies
                                  .Arg<ffi::AnyBuffer>()   // history (n, K, 3) or (0,)
                                  .Arg<ffi::AnyBuffer>()   // wall history (n, 3) or (0,)
                                  .Arg<ffi::AnyBuffer>()   // body history (M, Kb, 3) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // force (N, 3)
                                  .Ret<ffi::AnyBuffer>()   // torque (N, 3) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // history (n, K, 3) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // wall history (n, 3) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // body history (M, Kb, 3) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // pair energy (N,) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // wall energy (n,) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // virial (N,) or (0,)
                                  .Ret<ffi::AnyBuffer>()   // wall force ()
                                  .Ret<ffi::AnyBuffer>()); // largest strain () or (0,)

// The tangent and adjoint calls take the same attributes, then their
// arguments and results as native/derivatives.py names them in order.
static auto DerivativeCall() {
  return ffi::Ffi::Bind()
      .Ctx<ffi::ThreadPool>()
      .Attr<int64_t>("damping")
      .Attr<int64_t>("frictional")
      .Attr<int64_t>("wall")
      .Attr<int64_t>("energy")
      .RemainingArgs()
      .RemainingRets();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxwaveContactsTangent, jaxwave::ContactsTangent, DerivativeCall());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxwaveContactsAdjoint, jaxwave::ContactsAdjoint, DerivativeCall());
