// One tearing round of the hard model under the shear-lag law compiled for the CPU, called
// from XLA through its FFI (jaxfilm.native builds and loads it; jaxfilm.tearing.advance calls
// it).
//
// The round decides which edges tear, as jaxfilm.tearing._advance does: an interior edge,
// not torn, with both ends separated, whose load (jaxfilm.tearing.load) beats its bond and
// whose drive leads every touching edge's (jaxfilm.tearing.lead). The XLA program computes
// the load of every edge; this loop computes it only for the edges that could tear (both
// ends separated; the rest cannot, whatever their load), and the tip terms only for those at
// a tip, in the same arithmetic and order. The degrees are 0 or 1, so the free counts are
// integers here.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// index i into an array of n entries, as a jnp gather reads it (clamped)
inline int64_t clamp(int64_t i, int64_t n) { return std::min(std::max<int64_t>(i, 0), n - 1); }
inline int64_t next_he(int64_t h) { return h - h % 3 + (h % 3 + 1) % 3; }
inline int64_t prev_he(int64_t h) { return h - h % 3 + (h % 3 + 2) % 3; }

template <typename T> struct Vec { T x, y, z; };
template <typename T> inline T dot(const Vec<T>& u, const Vec<T>& v) {
  return u.x * v.x + u.y * v.y + u.z * v.z;
}

template <typename T> struct Round {
  int64_t F, E, V, S, walk;
  const T *stress, *edge, *frame, *x, *bond_scale, *length;
  const bool *torn, *removed, *separated, *interior, *defect;
  const int32_t *faces, *edge_he, *twin0, *he_edge, *ev;
  T far, bond_t, defect_bond, kappa, join_bond, relief;

  Vec<T> at(int64_t v) const { return {x[3 * v], x[3 * v + 1], x[3 * v + 2]}; }
  // jaxfilm.tearing.hoop_factor
  static T hoop(const Vec<T>& d, const Vec<T>& toward) {
    const T n2 = dot(d, d) * dot(toward, toward);
    const T cos = n2 > T(0) ? dot(d, toward) / std::sqrt(n2) : T(1);
    return std::pow(std::min(std::max(T(0.5) * (T(1) + cos), T(0)), T(1)), T(1.5));
  }
  // jaxfilm.tearing.opening_stress at face f
  T opening(int64_t f, const Vec<T>& d) const {
    const T* e = frame + 6 * f;
    const T dx = d.x * e[0] + d.y * e[1] + d.z * e[2];
    const T dy = d.x * e[3] + d.y * e[4] + d.z * e[5];
    const T n2 = dx * dx + dy * dy;
    const T inv = n2 > T(0) ? T(1) / std::sqrt(n2) : T(0);
    const T mx = -dy * inv, my = dx * inv;
    const T* s = stress + 3 * f;
    return s[0] * mx * mx + s[1] * my * my + T(2) * s[2] * mx * my;
  }
};

template <ffi::DataType D>
ffi::Error advance(ffi::Buffer<D> stress, ffi::Buffer<ffi::PRED> torn,
                   ffi::Buffer<ffi::PRED> removed, ffi::Buffer<ffi::S32> faces,
                   ffi::Buffer<ffi::PRED> separated, ffi::Buffer<ffi::S32> edge_he,
                   ffi::Buffer<ffi::S32> twin0, ffi::Buffer<ffi::S32> he_edge,
                   ffi::Buffer<ffi::S32> edge_v, ffi::Buffer<ffi::PRED> interior,
                   ffi::Buffer<ffi::PRED> defect, ffi::Buffer<D> bond_scale,
                   ffi::Buffer<D> edge_length, ffi::Buffer<D> mesh_x, ffi::Buffer<D> frame,
                   ffi::Buffer<D> edge, ffi::Buffer<D> scalars, int64_t walk,
                   ffi::ResultBuffer<ffi::PRED> out, ffi::ResultBuffer<ffi::PRED> any) {
  using T = ffi::NativeType<D>;
  Round<T> r;
  r.F = removed.element_count();
  r.E = torn.element_count();
  r.V = mesh_x.element_count() / 3;
  r.S = separated.element_count();
  r.walk = walk;
  const size_t F = r.F, E = r.E, H = 3 * F;
  if (stress.element_count() != 3 * F || faces.element_count() != H ||
      twin0.element_count() != H || he_edge.element_count() != H ||
      edge_he.element_count() != E || edge_v.element_count() != 2 * E ||
      interior.element_count() != E || defect.element_count() != E ||
      bond_scale.element_count() != E || edge_length.element_count() != E ||
      mesh_x.element_count() != 3 * size_t(r.V) || frame.element_count() != 6 * F ||
      edge.element_count() != 2 * H || out->element_count() != E || r.V < 1 || r.S < 1 ||
      F < 1 || E < 1)
    return ffi::Error::InvalidArgument("tear: the state's and the model's shapes disagree");
  if (scalars.element_count() != 6)
    return ffi::Error::InvalidArgument(
        "tear: scalars must be (far field, bond, defect bond, kappa, join bond, relief)");
  const T* sc = scalars.typed_data();
  r.far = sc[0]; r.bond_t = sc[1]; r.defect_bond = sc[2]; r.kappa = sc[3];
  r.join_bond = sc[4]; r.relief = sc[5];
  r.stress = stress.typed_data(); r.edge = edge.typed_data(); r.frame = frame.typed_data();
  r.x = mesh_x.typed_data(); r.bond_scale = bond_scale.typed_data();
  r.length = edge_length.typed_data();
  r.torn = torn.typed_data(); r.removed = removed.typed_data();
  r.separated = separated.typed_data(); r.interior = interior.typed_data();
  r.defect = defect.typed_data();
  r.faces = faces.typed_data(); r.edge_he = edge_he.typed_data(); r.twin0 = twin0.typed_data();
  r.he_edge = he_edge.typed_data(); r.ev = edge_v.typed_data();
  const int64_t V = r.V;
  const int32_t *A = r.ev, *B = r.ev + E;

  bool* tears = out->typed_data();
  std::fill(tears, tears + E, false);
  *any->typed_data() = false;

  // per edge: whether it could tear (interior, not torn, both corner slots of its canonical
  // half-edge separated) and whether it is free (torn, boundary or beside a flaked face;
  // jaxfilm.tearing.free_edges); no branch on the data (it is random: mispredicted branches
  // would cost more than the loads they skip).
  static thread_local std::vector<int32_t> free_, cand;
  free_.resize(E); cand.resize(E);
  size_t n_cand = 0;
  for (size_t e = 0; e < E; ++e) {
    const int64_t he = clamp(r.edge_he[e], H);
    const int64_t o = clamp(r.faces[he], r.S), tt = clamp(r.faces[next_he(he)], r.S);
    const int64_t f2 = clamp(std::max<int32_t>(r.twin0[he], 0) / 3, F);
    cand[n_cand] = static_cast<int32_t>(e);
    n_cand += r.interior[e] & !r.torn[e] & r.separated[o] & r.separated[tt];
    free_[e] = !r.interior[e] | r.torn[e] | r.removed[he / 3] | r.removed[f2];
  }
  if (n_cand == 0) return ffi::Error::Success();
  cand.resize(n_cand);

  // the free edges counted at each vertex, the sum of each vertex's free neighbours
  // (jaxfilm.tearing.running_direction), and the vertices on a free edge next to each vertex
  // (jaxfilm.tearing.load's `around`)
  static thread_local std::vector<int32_t> count_, ids_, around_;
  count_.assign(V, 0); ids_.assign(V, 0); around_.assign(V, 0);
  int32_t *count = count_.data(), *ids = ids_.data(), *around = around_.data();
  for (size_t e = 0; e < E; ++e) {
    const int32_t cut = free_[e];
    const int64_t a = clamp(A[e], V), b = clamp(B[e], V);
    count[a] += cut; count[b] += cut;
    ids[a] += cut * int32_t(b); ids[b] += cut * int32_t(a);
  }
  for (size_t e = 0; e < E; ++e) {
    const int64_t a = clamp(A[e], V), b = clamp(B[e], V);
    around[a] += count[b] > 0; around[b] += count[a] > 0;
  }
  // the running direction at a tip: from the vertex walk - 1 edges back along its crack
  auto direction = [&](int64_t v) -> Vec<T> {
    if (count[v] != 1) return {T(0), T(0), T(0)};
    int64_t prev = v, cur = clamp(ids[v], V);
    for (int64_t i = 0; i + 1 < r.walk && count[cur] == 2; ++i) {
      const int64_t n = clamp(ids[cur] - prev, V);
      prev = cur; cur = n;
    }
    const Vec<T> p = r.at(v), q = r.at(cur);
    return {p.x - q.x, p.y - q.y, p.z - q.z};
  };

  // load and bond of each candidate (jaxfilm.tearing.load, hard degrees), over-bond ones kept
  static thread_local std::vector<int32_t> over;
  static thread_local std::vector<T> drive;
  over.clear(); drive.clear();
  // the normal stress across every half-edge, from its own face (jaxfilm.stress.normal_stress;
  // a vectorised pass over the faces costs less than computing it for each candidate's two)
  static thread_local std::vector<T> normal_;
  normal_.resize(H);
  {
    T* SN = normal_.data();
    const T *S = r.stress, *EC = r.edge, *ES = r.edge + H;
    for (int k = 0; k < 3; ++k) {
#pragma omp simd
      for (int64_t f = 0; f < int64_t(F); ++f) {
        const T xx = S[3 * f], yy = S[3 * f + 1], xy = S[3 * f + 2];
        const T p = (xx + yy) / T(2), q1 = (xx - yy) / T(2);
        SN[3 * f + k] = p + EC[k * F + f] * q1 + ES[k * F + f] * xy;
      }
    }
  }
  for (int32_t e : cand) {
    const int64_t he = clamp(r.edge_he[e], H), tw = clamp(std::max<int32_t>(r.twin0[he], 0), H);
    const T sigma = T(0.5) * (normal_[he] + normal_[tw]);
    const T base = r.defect[e] ? r.defect_bond : r.bond_t * r.bond_scale[e];
    const int64_t a = clamp(A[e], V), b = clamp(B[e], V);
    const T tip_a = count[a] == 1, tip_b = count[b] == 1;
    T s, bond;
    if (tip_a == T(0) && tip_b == T(0)) {
      s = r.far * sigma;
      bond = base;
    } else {
      // jaxfilm.tearing._at_tips for this edge
      auto is_torn = [&](int64_t h) -> T { return r.torn[clamp(r.he_edge[h], E)]; };
      const T own_a = std::max(is_torn(prev_he(he)), is_torn(next_he(tw)));
      const T own_b = std::max(is_torn(next_he(he)), is_torn(prev_he(tw)));
      const T on_a = count[a] > 0, on_b = count[b] > 0;
      const T reach_a =
          std::max(on_a, std::min(std::max(T(around[a]) - on_b, T(0)), T(1)));
      const T reach_b =
          std::max(on_b, std::min(std::max(T(around[b]) - on_a, T(0)), T(1)));
      const T join = std::max(tip_a * reach_b * (T(1) - own_a), tip_b * reach_a * (T(1) - own_b));
      const Vec<T> xa = r.at(a), xb = r.at(b);
      const Vec<T> ab = {xb.x - xa.x, xb.y - xa.y, xb.z - xa.z}, ba = {-ab.x, -ab.y, -ab.z};
      const Vec<T> da = direction(a), db = direction(b);
      const T hoop_a = Round<T>::hoop(da, ab), hoop_b = Round<T>::hoop(db, ba);
      const bool from_a = tip_a * hoop_a >= tip_b * hoop_b;
      const T hoop = from_a ? hoop_a : hoop_b;
      const T at_tip = std::max(tip_a, tip_b);
      const Vec<T> run = from_a ? da : db;
      const T opening = dot(run, run) > T(0)
                            ? T(0.5) * (r.opening(he / 3, run) + r.opening(tw / 3, run))
                            : sigma;
      const T singular = r.kappa * std::sqrt(r.relief / std::max(r.length[e], T(0.1)));
      s = r.far * ((T(1) - at_tip) * sigma + at_tip * opening * (T(1) + singular * hoop));
      bond = base * (T(1) - (T(1) - r.join_bond) * join);
    }
    if (s > bond) {
      over.push_back(e);
      drive.push_back(s - bond);
    }
  }
  if (over.empty()) return ffi::Error::Success();

  // jaxfilm.tearing.lead over the over-bond edges (every other edge's drive is -inf): the
  // best and runner-up drive at each of their vertices
  const T lo = -std::numeric_limits<T>::infinity();
  static thread_local std::vector<T> first, second;
  static thread_local std::vector<int32_t> top;
  first.resize(V); second.resize(V); top.resize(V);
  for (int32_t e : over) {
    for (int64_t v : {clamp(A[e], V), clamp(B[e], V)}) {
      first[v] = lo; second[v] = lo; top[v] = 0;
    }
  }
  for (size_t i = 0; i < over.size(); ++i) {
    const int64_t a = clamp(A[over[i]], V), b = clamp(B[over[i]], V);
    first[a] = std::max(first[a], drive[i]); first[b] = std::max(first[b], drive[i]);
  }
  for (size_t i = 0; i < over.size(); ++i) {
    const int64_t a = clamp(A[over[i]], V), b = clamp(B[over[i]], V);
    const T d = drive[i];
    const bool is_a = d >= first[a], is_b = d >= first[b];
    top[a] += is_a; top[b] += is_b;
    second[a] = std::max(second[a], is_a ? lo : d);
    second[b] = std::max(second[b], is_b ? lo : d);
  }
  bool tore = false;
  for (size_t i = 0; i < over.size(); ++i) {
    const int64_t a = clamp(A[over[i]], V), b = clamp(B[over[i]], V);
    const T d = drive[i];
    auto runner = [&](int64_t v) { return top[v] > 1 ? first[v] : second[v]; };
    const T other_a = d >= first[a] ? runner(a) : first[a];
    const T other_b = d >= first[b] ? runner(b) : first[b];
    const T others = std::max(other_a, other_b);
    if (others == lo || d - others > T(0)) tears[over[i]] = tore = true;
  }
  *any->typed_data() = tore;
  return ffi::Error::Success();
}

template <ffi::DataType D>
auto binding() {
  using F = ffi::Buffer<D>;
  using I = ffi::Buffer<ffi::S32>;
  using P = ffi::Buffer<ffi::PRED>;
  return ffi::Ffi::Bind()
      .template Arg<F>()                                       // stress (F, 3)
      .template Arg<P>().template Arg<P>()                     // torn (E,), removed (F,)
      .template Arg<I>()                                       // faces (F, 3) slots
      .template Arg<P>()                                       // separated (S,)
      .template Arg<I>().template Arg<I>().template Arg<I>()   // edge_he (E,), twin0, he_edge (H,)
      .template Arg<I>()                                       // edge_v (2, E)
      .template Arg<P>().template Arg<P>()                     // interior, defect (E,)
      .template Arg<F>().template Arg<F>()                     // bond_scale, edge_length (E,)
      .template Arg<F>()                                       // mesh_x (V, 3)
      .template Arg<F>()                                       // frame (F, 2, 3)
      .template Arg<F>()                                       // edge (2, 3, F)
      .template Arg<F>()                                       // the scalars
      .template Attr<int64_t>("walk")
      .template Ret<P>()                                       // tears (E,)
      .template Ret<P>();                                      // any ()
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_tear_f32, advance<ffi::F32>, binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_tear_f64, advance<ffi::F64>, binding<ffi::F64>());
