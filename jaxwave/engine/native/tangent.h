// The JVP of the contact call: the tangents of everything it returns
// (forces, torques, new histories, energies, virial, wall force) along K
// directions at once, from the tangents of the positions, velocities,
// spins, radii, inverse masses, histories and the law's parameters. The
// same rows, blocks and summation order as the values; every contact
// evaluated by law.h on Dual numbers. Contacts that do not touch have no
// tangent, as jnp.where gives them none.
#pragma once

#include <cstdint>
#include <vector>

#include "blocks.h"
#include "dual.h"
#include "law.h"
#include "scene.h"

namespace jaxwave {
namespace {

// Lane k's pointer into each tangent array (null: a zero tangent), each
// shaped as its primal array.
template <typename T, int K>
struct Tangents {
  const T *params[K], *position[K], *velocity[K], *angular_velocity[K], *radius[K], *inverse_mass[K],
      *member_inverse_mass[K], *history[K], *wall_history[K], *body_history[K];
};

template <typename T, int K>
struct TangentOutputs {
  T *force[K], *torque[K], *history[K], *wall_history[K], *body_history[K], *pair_energy[K], *wall_energy[K],
      *virial[K], *wall_force[K];
};

// value[i] with lane k's tangent lanes[k][i] (0 where the array is absent).
template <typename T, int K>
inline Dual<T, K> Load(const T* value, const T* const* lanes, int64_t i) {
  Dual<T, K> r(value != nullptr ? value[i] : T(0));
  if (lanes[0] != nullptr)
    for (int k = 0; k < K; ++k) r.d[k] = lanes[k][i];
  return r;
}

template <typename T, int K>
inline void Store(const Dual<T, K>& x, T* const* lanes, int64_t i) {
  for (int k = 0; k < K; ++k) lanes[k][i] = x.d[k];
}

template <typename T, int K>
inline void Fill(T* const* lanes, int64_t begin, int64_t end) {
  for (int k = 0; k < K; ++k) std::fill(lanes[k] + begin, lanes[k] + end, T(0));
}

// The scene and its tangents, read as Dual numbers.
template <typename T, int K>
struct DualScene {
  using D = Dual<T, K>;
  const Scene<T>& s;
  const Tangents<T, K>& t;
  void Vector(const T* value, const T* const* lanes, int64_t i, D* out) const {
    for (int c = 0; c < 3; ++c) out[c] = Load<T, K>(value, lanes, 3 * i + c);
  }
  D Radius(int64_t i) const { return Load<T, K>(s.radius, t.radius, i); }
  D InverseMass(int64_t i) const { return Load<T, K>(s.inverse_mass, t.inverse_mass, i); }
  void Velocity(int64_t i, D* out) const { Vector(s.velocity, t.velocity, i, out); }
  void Spin(int64_t i, D* out) const {   // R_i w_i
    D r = Radius(i), w[3];
    Vector(s.angular_velocity, t.angular_velocity, i, w);
    for (int c = 0; c < 3; ++c) out[c] = r * w[c];
  }
  // x_i - x_j: the value through the minimum image (the values alone: the
  // tangents are read only for pairs that touch, by Tangent).
  void Displacement(const Law<D>& law, int64_t i, int64_t j, D* dr) const {
    const T *xi = s.position + 3 * i, *xj = s.position + 3 * j;
    for (int c = 0; c < 3; ++c) {
      T d = xi[c] - xj[c];
      dr[c] = D(c == 1 ? d : MinimumImage(d, law.width.v, law.inverse_width.v));
    }
  }
  // dr's tangent: the difference's.
  void Tangent(int64_t i, int64_t j, D* dr) const {
    if (t.position[0] == nullptr) return;
    for (int c = 0; c < 3; ++c)
      for (int k = 0; k < K; ++k) dr[c].d[k] = t.position[k][3 * i + c] - t.position[k][3 * j + c];
  }
};

// A grain or member pair seen from i, dr = x_i - x_j, if it touches (the
// values' test, as the primal kernel's): its result, overlap and dr.
template <typename T, int K>
struct PairTangent {
  using D = Dual<T, K>;
  Result<D> r;
  D overlap, r_eff, dr[3], normal[3], r_i;
};

template <typename T, int K>
bool Touches(const Law<Dual<T, K>>& law, const DualScene<T, K>& ds, int64_t i, int64_t j, PairTangent<T, K>& p) {
  using D = Dual<T, K>;
  ds.Displacement(law, i, j, p.dr);
  T reach = ds.s.radius[i] + ds.s.radius[j];
  if (!(p.dr[0].v * p.dr[0].v + p.dr[1].v * p.dr[1].v + p.dr[2].v * p.dr[2].v < reach * reach)) return false;
  ds.Tangent(i, j, p.dr);
  p.r_i = ds.Radius(i);
  D r_j = ds.Radius(j);
  D dist = Sqrt(Dot(p.dr, p.dr));
  p.overlap = (p.r_i + r_j) - dist;
  if (!(p.overlap > T(0))) return false;
  p.r_eff = p.r_i * r_j / (p.r_i + r_j);
  D inverse = D(T(1)) / dist;
  for (int c = 0; c < 3; ++c) p.normal[c] = p.dr[c] * inverse;
  return true;
}

// Evaluates a touching pair (Touches) with its m_eff, relative velocity,
// summed spin and history.
template <typename T, int K>
void EvaluateTouching(const Law<Dual<T, K>>& law, PairTangent<T, K>& p, const Dual<T, K>& m_eff,
                      const Dual<T, K>* v_rel, const Dual<T, K>* spin, const Dual<T, K>* history) {
  Evaluate(law, p.normal, p.overlap, p.r_eff, m_eff, v_rel, spin, history, p.r);
}

// The floor on grain i (R_eff = R_i, m_eff = m_i): adds its force and
// torque tangents to the row's sums, writes its history and energy
// tangents; returns its normal force.
template <typename T, int K>
Dual<T, K> WallTangent(const Law<Dual<T, K>>& law, const DualScene<T, K>& ds, const TangentOutputs<T, K>& out,
                       int64_t i, const Dual<T, K>* v, const Dual<T, K>* spin, Dual<T, K>* sums) {
  using D = Dual<T, K>;
  const Scene<T>& s = ds.s;
  if (law.frictional) Fill<T, K>(out.wall_history, 3 * i, 3 * i + 3);
  if (s.energy) Fill<T, K>(out.wall_energy, i, i + 1);
  D r_i = ds.Radius(i), overlap = r_i - Load<T, K>(s.position, ds.t.position, 3 * i + 1);
  if (!(overlap > T(0))) return D(T(0));
  const D normal[3] = {D(T(0)), D(T(1)), D(T(0))};
  D history[3] = {D(T(0)), D(T(0)), D(T(0))};
  if (law.frictional) ds.Vector(s.wall_history, ds.t.wall_history, i, history);
  Result<D> r;
  Evaluate(law, normal, overlap, r_i, D(T(1)) / ds.InverseMass(i), v, spin, history, r);
  for (int c = 0; c < 3; ++c) {
    sums[c] += r.force[c];
    if (law.frictional) {
      sums[3 + c] -= r_i * r.moment[c];
      Store<T, K>(r.history[c], out.wall_history, 3 * i + c);
    }
  }
  if (s.energy) Store<T, K>(HertzEnergy(law, overlap, r_i), out.wall_energy, i);
  return r.normal_force;
}

// The tangents of rows [begin, end): each touching partner in slot order,
// then the floor; the wall's normal force tangent into wall_normal[i].
template <typename T, int K>
void RowTangents(const Law<Dual<T, K>>& law, const DualScene<T, K>& ds, const TangentOutputs<T, K>& out,
                 Dual<T, K>* wall_normal, int64_t begin, int64_t end) {
  using D = Dual<T, K>;
  const Scene<T>& s = ds.s;
  bool damped = law.damping != kUndamped;
  for (int64_t i = begin; i < end; ++i) {
    D sums[8];
    for (auto& x : sums) x = D(T(0));
    if (law.frictional) Fill<T, K>(out.history, 3 * i * s.k, 3 * (i + 1) * s.k);
    D v_i[3], spin_i[3];
    for (auto* v : {v_i, spin_i})
      for (int c = 0; c < 3; ++c) v[c] = D(T(0));
    if (s.velocity != nullptr) ds.Velocity(i, v_i);
    if (law.frictional) ds.Spin(i, spin_i);
    for (int64_t slot = i * s.k; slot < (i + 1) * s.k; ++slot) {
      int64_t j = s.idx[slot];
      if (j >= s.n) break;
      PairTangent<T, K> p;
      if (j == i || !Touches(law, ds, i, j, p)) continue;
      D m_eff = damped ? D(T(1)) / (ds.InverseMass(i) + ds.InverseMass(j)) : D(T(0));
      D v_rel[3], spin[3], history[3];
      for (int c = 0; c < 3; ++c) v_rel[c] = spin[c] = history[c] = D(T(0));
      if (s.velocity != nullptr) {
        ds.Velocity(j, v_rel);
        for (int c = 0; c < 3; ++c) v_rel[c] = v_i[c] - v_rel[c];
      }
      if (law.frictional) {
        ds.Spin(j, spin);
        for (int c = 0; c < 3; ++c) spin[c] = spin_i[c] + spin[c];
        ds.Vector(s.history, ds.t.history, slot, history);
      }
      EvaluateTouching(law, p, m_eff, v_rel, spin, history);
      for (int c = 0; c < 3; ++c) sums[c] += p.r.force[c];
      if (law.frictional) {
        D lever = p.r_i - T(0.5) * p.overlap;
        for (int c = 0; c < 3; ++c) {
          sums[3 + c] -= lever * p.r.moment[c];
          Store<T, K>(p.r.history[c], out.history, 3 * slot + c);
        }
      }
      if (s.energy) {
        sums[6] += T(0.5) * HertzEnergy(law, p.overlap, p.r_eff);
        sums[7] += T(0.5) * p.r.force[1] * p.dr[1];
      }
    }
    wall_normal[i] = s.wall ? WallTangent(law, ds, out, i, v_i, spin_i, sums) : D(T(0));
    for (int c = 0; c < 3; ++c) Store<T, K>(sums[c], out.force, 3 * i + c);
    if (law.frictional)
      for (int c = 0; c < 3; ++c) Store<T, K>(sums[3 + c], out.torque, 3 * i + c);
    if (s.energy) {
      Store<T, K>(sums[6], out.pair_energy, i);
      Store<T, K>(sums[7], out.virial, i);
    }
  }
}

// The member rows' tangents, in order: grain body_idx[m, k] against member
// m (members do not spin), added onto the grains' force and torque.
template <typename T, int K>
void MemberTangents(const Law<Dual<T, K>>& law, const DualScene<T, K>& ds, const TangentOutputs<T, K>& out) {
  using D = Dual<T, K>;
  const Scene<T>& s = ds.s;
  for (int64_t m = 0; m < s.m; ++m) {
    int64_t member = s.n + m;
    Fill<T, K>(out.force, 3 * member, 3 * member + 3);
    if (law.frictional) Fill<T, K>(out.torque, 3 * member, 3 * member + 3);
    if (s.energy) {
      Fill<T, K>(out.pair_energy, member, member + 1);
      Fill<T, K>(out.virial, member, member + 1);
    }
    for (int64_t slot = m * s.kb; slot < (m + 1) * s.kb; ++slot) {
      int64_t g = s.body_idx[slot];
      if (law.frictional) Fill<T, K>(out.body_history, 3 * slot, 3 * slot + 3);
      PairTangent<T, K> p;
      if (g >= s.n || !Touches(law, ds, g, member, p)) continue;
      D m_eff = s.member_inverse_mass != nullptr
                    ? D(T(1)) / (ds.InverseMass(g) + Load<T, K>(s.member_inverse_mass, ds.t.member_inverse_mass, m))
                    : D(T(0));
      D v_rel[3], v_m[3], spin[3], history[3];
      for (int c = 0; c < 3; ++c) v_rel[c] = v_m[c] = spin[c] = history[c] = D(T(0));
      if (s.velocity != nullptr) {
        ds.Velocity(g, v_rel);
        ds.Velocity(member, v_m);
        for (int c = 0; c < 3; ++c) v_rel[c] = v_rel[c] - v_m[c];
      }
      if (law.frictional) {
        ds.Spin(g, spin);
        ds.Vector(s.body_history, ds.t.body_history, slot, history);
      }
      EvaluateTouching(law, p, m_eff, v_rel, spin, history);
      D lever = p.r_i - T(0.5) * p.overlap;
      for (int c = 0; c < 3; ++c)
        for (int k = 0; k < K; ++k) {
          out.force[k][3 * g + c] += p.r.force[c].d[k];
          out.force[k][3 * member + c] -= p.r.force[c].d[k];
          if (law.frictional) {
            out.torque[k][3 * g + c] -= (lever * p.r.moment[c]).d[k];
            out.body_history[k][3 * slot + c] = p.r.history[c].d[k];
          }
        }
      if (s.energy) {
        D half_u = T(0.5) * HertzEnergy(law, p.overlap, p.r_eff), half_virial = T(0.5) * p.r.force[1] * p.dr[1];
        for (int k = 0; k < K; ++k) {
          out.pair_energy[k][g] += half_u.d[k];
          out.pair_energy[k][member] += half_u.d[k];
          out.virial[k][g] += half_virial.d[k];
          out.virial[k][member] += half_virial.d[k];
        }
      }
    }
  }
}

// The law's parameters (7,) with their tangents; dt and L have none.
template <typename T, int K>
Law<Dual<T, K>> DualLaw(const T* q, const T* const* lanes, int64_t damping, bool frictional) {
  using D = Dual<T, K>;
  D p[7];
  for (int c = 0; c < 7; ++c) p[c] = Load<T, K>(q, lanes, c);
  for (int c = 5; c < 7; ++c)
    for (int k = 0; k < K; ++k) p[c].d[k] = T(0);
  return Law<D>{p[0], p[1], p[2], p[3], p[4], p[5], p[6], D(q[6] > 0 ? T(1) / q[6] : T(0)), damping, frictional,
                DampingFactor(damping, p[3])};
}

// Every tangent output of one scene along K directions.
template <typename T, int K>
void TangentsOf(ffi::ThreadPool& pool, const Law<Dual<T, K>>& law, const Scene<T>& s, const Tangents<T, K>& t,
                const TangentOutputs<T, K>& out) {
  using D = Dual<T, K>;
  DualScene<T, K> ds{s, t};
  thread_local std::vector<D> wall_normals;
  wall_normals.resize(s.n);
  D* wall_normal = wall_normals.data();
  InBlocks<T>(pool, s.n, [&](int64_t b, int64_t e) {
    RowTangents(law, ds, out, wall_normal, b, e);
    return T(0);
  });
  D wall_force(T(0));
  for (int64_t i = 0; i < s.n; ++i) wall_force += wall_normal[i];
  MemberTangents(law, ds, out);
  for (int k = 0; k < K; ++k) *out.wall_force[k] = wall_force.d[k];
}

// The tangent call's arguments and results, in order (native/__init__.py
// names them in the same order: TANGENT_ARGS, TANGENT_RESULTS).
enum TangentArg : size_t {
  kParams, kPosition, kVelocity, kAngularVelocity, kRadius, kInverseMass, kMemberInverseMass, kIdx, kBodyIdx,
  kHistory, kWallHistory, kBodyHistory, kDParams, kDPosition, kDVelocity, kDAngularVelocity, kDRadius,
  kDInverseMass, kDMemberInverseMass, kDHistory, kDWallHistory, kDBodyHistory, kTangentArgs
};
enum TangentResult : size_t {
  kTForce, kTTorque, kTHistory, kTWallHistory, kTBodyHistory, kTPairEnergy, kTWallEnergy, kTVirial, kTWallForce,
  kTangentResults
};

// A buffer under vmap: its leading nb dimensions are batch dimensions
// (size 1: broadcast, as vmap_method="expand_dims" passes unbatched ones).
struct Batched {
  char* data = nullptr;
  int64_t bytes = 0, count = 1;            // element size; elements of one batch member
  std::vector<int64_t> dims, base;         // the nb batch dimensions; the rest
  template <typename B>
  static Batched Of(const B& b, size_t nb, void* data) {
    Batched r;
    auto d = b.dimensions();
    r.data = static_cast<char*>(data);
    r.bytes = static_cast<int64_t>(ffi::ByteWidth(b.element_type()));
    for (size_t c = 0; c < d.size(); ++c) {
      (c < nb ? r.dims : r.base).push_back(d[c]);
      if (c >= nb) r.count *= d[c];
    }
    return r;
  }
  void* At(const std::vector<int64_t>& coord) const {   // null for an empty array
    if (count == 0) return nullptr;
    int64_t offset = 0, stride = count;
    for (size_t c = dims.size(); c-- > 0;) {
      if (dims[c] > 1) offset += coord[c] * stride;
      stride *= dims[c];
    }
    return data + offset * bytes;
  }
  bool LaneBroadcast() const { return dims.empty() || dims.back() == 1; }
};

// One scene's tangents along lanes [coord.back(), + K) of the last batch
// dimension (all lanes share the primal at coord when grouped).
template <typename T, int K>
void TangentLanes(ffi::ThreadPool& pool, int64_t damping, bool frictional, bool wall, bool energy,
                  const std::vector<Batched>& args, const std::vector<Batched>& results, std::vector<int64_t> coord) {
  auto in = [&](size_t a) { return static_cast<const T*>(args[a].At(coord)); };
  const Batched &rows = args[kIdx], &body_rows = args[kBodyIdx];
  Scene<T> s{in(kPosition), in(kVelocity), in(kAngularVelocity), in(kRadius), in(kInverseMass),
             in(kMemberInverseMass), static_cast<const int32_t*>(rows.At(coord)),
             static_cast<const int32_t*>(body_rows.At(coord)), in(kHistory), in(kWallHistory), in(kBodyHistory),
             rows.base[0], rows.base[1], body_rows.base[0], body_rows.base[1], wall, energy};
  Tangents<T, K> t;
  TangentOutputs<T, K> out;
  const T** lanes[] = {t.params, t.position, t.velocity, t.angular_velocity, t.radius, t.inverse_mass,
                       t.member_inverse_mass, t.history, t.wall_history, t.body_history};
  T** outs[] = {out.force, out.torque, out.history, out.wall_history, out.body_history, out.pair_energy,
                out.wall_energy, out.virial, out.wall_force};
  int64_t first = coord.empty() ? 0 : coord.back();
  for (int k = 0; k < K; ++k) {
    if (!coord.empty()) coord.back() = first + k;
    for (size_t a = 0; a < kDBodyHistory - kDParams + 1; ++a)
      lanes[a][k] = static_cast<const T*>(args[kDParams + a].At(coord));
    for (size_t r = 0; r < kTangentResults; ++r) outs[r][k] = static_cast<T*>(results[r].At(coord));
  }
  TangentsOf<T, K>(pool, DualLaw<T, K>(in(kParams), t.params, damping, frictional), s, t, out);
}

// Every batch member of the call: the last batch dimension's lanes in
// pairs when they share their primal, else one by one (wider groups
// compile for longer than they save: a pair already shares the primal's
// loads and roundings).
template <typename T>
void TangentBatch(ffi::ThreadPool& pool, int64_t damping, bool frictional, bool wall, bool energy,
                  const std::vector<Batched>& args, const std::vector<Batched>& results) {
  const std::vector<int64_t>& shape = results[kTForce].dims;
  bool grouped = true;
  for (size_t a = 0; a < kDParams; ++a) grouped = grouped && args[a].LaneBroadcast();
  int64_t lanes = shape.empty() ? 1 : shape.back(), outer = 1;
  for (size_t c = 0; c + 1 < shape.size(); ++c) outer *= shape[c];
  std::vector<int64_t> coord(shape.size(), 0);
  for (int64_t o = 0; o < outer; ++o) {
    for (int64_t rest = o, c = static_cast<int64_t>(shape.size()) - 2; c >= 0; --c) {
      coord[c] = rest % shape[c];
      rest /= shape[c];
    }
    for (int64_t l = 0; l < lanes;) {
      if (!coord.empty()) coord.back() = l;
      int64_t left = grouped ? lanes - l : 1;
      if (left >= 2) TangentLanes<T, 2>(pool, damping, frictional, wall, energy, args, results, coord), l += 2;
      else TangentLanes<T, 1>(pool, damping, frictional, wall, energy, args, results, coord), l += 1;
    }
  }
}

ffi::Error ContactsTangent(ffi::ThreadPool pool, int64_t damping, int64_t frictional, int64_t wall, int64_t energy,
                           ffi::RemainingArgs args, ffi::RemainingRets results) {
  if (args.size() != kTangentArgs || results.size() != kTangentResults)
    return ffi::Error::InvalidArgument("contacts tangent: wrong number of arguments or results");
  auto position = args.get<ffi::AnyBuffer>(kPosition);
  if (!position.has_value()) return position.error();
  if (position->dimensions().size() < 2) return ffi::Error::InvalidArgument("contacts tangent: positions (..., N, 3)");
  size_t nb = position->dimensions().size() - 2;
  std::vector<Batched> in, out;
  for (size_t a = 0; a < kTangentArgs; ++a) {
    auto b = args.get<ffi::AnyBuffer>(a);
    if (!b.has_value()) return b.error();
    in.push_back(Batched::Of(*b, nb, b->untyped_data()));
  }
  for (size_t r = 0; r < kTangentResults; ++r) {
    auto b = results.get<ffi::AnyBuffer>(r);
    if (!b.has_value()) return b.error();
    out.push_back(Batched::Of(**b, nb, (*b)->untyped_data()));
  }
  if (position->element_type() == ffi::F64)
    TangentBatch<double>(pool, damping, frictional != 0, wall != 0, energy != 0, in, out);
  else if (position->element_type() == ffi::F32)
    TangentBatch<float>(pool, damping, frictional != 0, wall != 0, energy != 0, in, out);
  else
    return ffi::Error::InvalidArgument("contacts tangent: positions must be f32 or f64");
  return ffi::Error::Success();
}

}  // namespace
}  // namespace jaxwave
