// The Gauss-Seidel bend solver compiled for the CPU, called from XLA through its FFI
// (jaxfilm.native builds and loads it; jaxfilm.pbd.native calls it).
//
// One call runs a substep's iterations, as jaxfilm.pbd.gauss_seidel and
// jaxfilm.pbd.solve.project do: it finds the active constraints (jaxfilm.pbd.activity) and
// packs each colour's in sweep order (the plan: kept from the last call, and rebuilt only where
// its inputs changed), then per iteration sweeps the length colours, the bend colours and the
// substrate projection. The arithmetic is jaxfilm.pbd.constraints',
// in its order; XLA contracts multiply-adds and approximates 1 / sqrt, so the two agree to
// rounding, not bit for bit. Constraints of one colour share no vertex, so a colour runs in
// batches of L: gathered, computed lane by lane (vectorised) and scattered, which gives what
// one after another would.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <utility>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int L = 8;     // constraints per batch
constexpr int ATAN = 9;  // coefficients of the float32 arctan polynomial (cpu.ATAN)

template <typename T> struct Vec { T x, y, z; };

// jaxfilm.pbd.cpu.atan2: the float32 polynomial in a^2 with its coefficients c (cpu.ATAN,
// passed in by the caller); float64 uses std::atan2 as jnp.arctan2 does.
inline float atan2_(float y, float x, const float* c) {
  float ax = std::fabs(x), ay = std::fabs(y);
  bool swap = ay > ax;
  float num = swap ? ax : ay, den = swap ? ay : ax;
  bool ok = den > 0.0f;
  float a = num / (ok ? den : 1.0f);
  a = ok ? a : 0.0f;
  float s = a * a;
  float p = c[ATAN - 1];
  for (int i = ATAN - 2; i >= 0; --i) p = p * s + c[i];
  float r = a * p;
  r = swap ? static_cast<float>(M_PI / 2) - r : r;
  r = std::signbit(x) ? static_cast<float>(M_PI) - r : r;
  return std::signbit(y) ? -r : r;
}
inline double atan2_(double y, double x, const double*) { return std::atan2(y, x); }

// A length constraint (origin, target) with its rest length and activity (the user mask).
template <typename T> struct Length { int32_t o, t; T rest, on; };
// A bending pair: h's edge (o, t), tips q (h's face) and r (the twin's), the pair's phi0 and
// its stiffness factor (k for one active half, 1 - (1 - k)^2 for two).
template <typename T> struct Pair { int32_t o, t, q, r; T phi0, gain; };

// The active constraints of each colour, in a region of its own padded to whole batches with
// inert entries (the scratch vertex S, weight 0), so that no batch spans two colours. Kept
// between calls (per thread), with the inputs it was built from, so that a step allocates
// nothing once the mesh's size has been seen and rebuilds only the constraints whose inputs
// changed: the result is the same bits a plan built anew gives.
template <typename T> struct Plan {
  std::vector<T> w;                             // (S + 1,) inverse masses
  // every colour member's constraint at its place in the colours (C M,), then a spare entry
  // that half-edges in no colour write
  std::vector<Length<T>> all_lengths;
  std::vector<Pair<T>> all_pairs;
  std::vector<int32_t> length_at, pair_at;      // (H,) each half-edge's first place there
  // (later place, first place) of half-edges a colouring names more than once
  std::vector<std::pair<int32_t, int32_t>> length_again, pair_again;
  std::vector<Length<T>> lengths;               // the active, colour by colour
  std::vector<Pair<T>> pairs;
  std::vector<size_t> length_spans, pair_spans;  // (2 C,) each colour's start and end
  // the last call's inputs: a half-edge's constraints are rebuilt only where they changed
  int64_t S = -1, H = -1;
  T k_bend = T(0);
  std::vector<int32_t> faces, twin;
  std::vector<uint8_t> alive, free;
  std::vector<T> length_mask, bend_mask, rest, phi0;
  std::vector<int32_t> length_ids, bend_ids;
  std::vector<uint8_t> moved, dirty, redo;  // (S,) free changed, (F,) face changed, rebuild
};

template <typename T>
void length_batch(Vec<T>* x, const T* w, const Length<T>* c, T k, T tiny2) {
  T ex[L], ey[L], ez[L], wo[L], wt[L], s[L];
  for (int l = 0; l < L; ++l) {
    const Vec<T>& po = x[c[l].o];
    const Vec<T>& pt = x[c[l].t];
    ex[l] = pt.x - po.x; ey[l] = pt.y - po.y; ez[l] = pt.z - po.z;
    wo[l] = w[c[l].o]; wt[l] = w[c[l].t];
  }
#pragma omp simd
  for (int l = 0; l < L; ++l) {
    T n2 = ex[l] * ex[l] + ey[l] * ey[l] + ez[l] * ez[l];
    T wsum = wo[l] + wt[l];
    bool ok = (n2 > tiny2) & (wsum > T(0));
    T length = std::sqrt(n2 > tiny2 ? n2 : T(1));
    T q = k * (length - c[l].rest) / (ok ? wsum * length : T(1));
    s[l] = ok ? q : T(0);
  }
  for (int l = 0; l < L; ++l) {
    T a = s[l] * wo[l] * c[l].on, b = -(s[l] * wt[l]) * c[l].on;
    Vec<T>& po = x[c[l].o];
    po.x += ex[l] * a; po.y += ey[l] * a; po.z += ez[l] * a;
    Vec<T>& pt = x[c[l].t];
    pt.x += ex[l] * b; pt.y += ey[l] * b; pt.z += ez[l] * b;
  }
}

template <typename T>
void pair_batch(Vec<T>* x, const T* w, const Pair<T>* c, T tiny2, T folded, const T* atan) {
  T coef[ATAN];  // a local copy: the lanes' loop then reads nothing it might write
  for (int i = 0; i < ATAN; ++i) coef[i] = atan[i];
  const T half_pi = static_cast<T>(0.5 * M_PI), pi = static_cast<T>(M_PI);
  T P[9][L], W[4][L], ph[L], gn[L];  // e, q, r by component; weights; phi0; gain
  for (int l = 0; l < L; ++l) {
    const Vec<T>& po = x[c[l].o];
    const Vec<T>& pt = x[c[l].t];
    const Vec<T>& pq = x[c[l].q];
    const Vec<T>& pr = x[c[l].r];
    P[0][l] = pt.x - po.x; P[1][l] = pt.y - po.y; P[2][l] = pt.z - po.z;
    P[3][l] = pq.x - po.x; P[4][l] = pq.y - po.y; P[5][l] = pq.z - po.z;
    P[6][l] = pr.x - pt.x; P[7][l] = pr.y - pt.y; P[8][l] = pr.z - pt.z;
    W[0][l] = w[c[l].o]; W[1][l] = w[c[l].t]; W[2][l] = w[c[l].q]; W[3][l] = w[c[l].r];
    ph[l] = c[l].phi0; gn[l] = c[l].gain;
  }
  T N[6][L], G[6][L];  // nf, nf2 by component; the corrections' scalars along them
#pragma omp simd
  for (int l = 0; l < L; ++l) {
    T e0 = P[0][l], e1 = P[1][l], e2 = P[2][l];
    T q0 = P[3][l], q1 = P[4][l], q2 = P[5][l];
    T r0 = P[6][l], r1 = P[7][l], r2 = P[8][l];
    T l2 = e0 * e0 + e1 * e1 + e2 * e2;
    T m0 = e1 * q2 - e2 * q1, m1 = e2 * q0 - e0 * q2, m2 = e0 * q1 - e1 * q0;  // e x q
    T k0 = r1 * e2 - r2 * e1, k1 = r2 * e0 - r0 * e2, k2 = r0 * e1 - r1 * e0;  // r x e
    T nn1 = m0 * m0 + m1 * m1 + m2 * m2, nn2 = k0 * k0 + k1 * k1 + k2 * k2;
    bool okl = l2 > tiny2;
    bool ok = okl & (nn1 > tiny2 * l2) & (nn2 > tiny2 * l2);  // both heights exceed tiny
    T le = std::sqrt(okl ? l2 : T(1));
    T inv1 = T(1) / std::sqrt(ok ? nn1 : T(1));
    T inv2 = T(1) / std::sqrt(ok ? nn2 : T(1));
    T f0 = m0 * inv1, f1 = m1 * inv1, f2 = m2 * inv1;  // nf
    T g0 = k0 * inv2, g1 = k1 * inv2, g2 = k2 * inv2;  // nf2
    T ih = ok ? T(0.5) * le * inv1 : T(0);             // 0.5 / height
    T ih2 = ok ? T(0.5) * le * inv2 : T(0);
    T inv_l2 = T(1) / (okl ? l2 : T(1));
    inv_l2 = okl ? inv_l2 : T(0);
    T s = (q0 * e0 + q1 * e1 + q2 * e2) * inv_l2;      // feet of q along o -> t, r along t -> o
    T s2 = -(r0 * e0 + r1 * e1 + r2 * e2) * inv_l2;
    T a0 = f0 + g0, a1 = f1 + g1, a2 = f2 + g2;        // the neutral axis, unnormalised
    T tip = (T(2) * ih) * ((g0 * q0 + g1 * q1 + g2 * q2) - s * (g0 * e0 + g1 * e1 + g2 * e2));
    T y = T(0.5) * (a0 * a0 + a1 * a1 + a2 * a2);
    ok = ok & (y > folded);
    T phi = atan2_(ok ? y : T(1), ok ? tip : T(0), coef);
    T a = (T(1) - s) * ih, b = s2 * ih2, at = s * ih, bt = (T(1) - s2) * ih2;
    T go0 = a * f0 + b * g0, go1 = a * f1 + b * g1, go2 = a * f2 + b * g2;
    T gt0 = at * f0 + bt * g0, gt1 = at * f1 + bt * g1, gt2 = at * f2 + bt * g2;
    T wsum = W[0][l] * (go0 * go0 + go1 * go1 + go2 * go2) +
             W[1][l] * (gt0 * gt0 + gt1 * gt1 + gt2 * gt2) + W[2][l] * ih * ih +
             W[3][l] * ih2 * ih2;
    ok = ok & (wsum > T(0));
    T cc = phi - T(0.5) * ph[l];  // bend_error: the short way round
    cc = cc > half_pi ? cc - pi : (cc < -half_pi ? cc + pi : cc);
    T lam = cc / (ok ? wsum : T(1));
    lam = (ok ? lam : T(0)) * gn[l];
    T lo = lam * W[0][l], lt = lam * W[1][l];
    N[0][l] = f0; N[1][l] = f1; N[2][l] = f2;
    N[3][l] = g0; N[4][l] = g1; N[5][l] = g2;
    G[0][l] = -(lo * a); G[1][l] = -(lo * b); G[2][l] = -(lt * at); G[3][l] = -(lt * bt);
    G[4][l] = lam * W[2][l] * ih; G[5][l] = lam * W[3][l] * ih2;
  }
  for (int l = 0; l < L; ++l) {
    Vec<T>& po = x[c[l].o];
    po.x += G[0][l] * N[0][l] + G[1][l] * N[3][l];
    po.y += G[0][l] * N[1][l] + G[1][l] * N[4][l];
    po.z += G[0][l] * N[2][l] + G[1][l] * N[5][l];
    Vec<T>& pt = x[c[l].t];
    pt.x += G[2][l] * N[0][l] + G[3][l] * N[3][l];
    pt.y += G[2][l] * N[1][l] + G[3][l] * N[4][l];
    pt.z += G[2][l] * N[2][l] + G[3][l] * N[5][l];
    Vec<T>& pq = x[c[l].q];
    pq.x += G[4][l] * N[0][l]; pq.y += G[4][l] * N[1][l]; pq.z += G[4][l] * N[2][l];
    Vec<T>& pr = x[c[l].r];
    pr.x += G[5][l] * N[3][l]; pr.y += G[5][l] * N[4][l]; pr.z += G[5][l] * N[5][l];
  }
}

// A constraint and its activity for every half-edge, at its place in the colours
// (jaxfilm.pbd.activity: a length constraint on a live face's canonical half-edge with a free
// end; a bending half on a live face whose twin's face lives and whose tip is free). Every
// entry is written whatever its activity, which is as good as random. Only the faces `redo`
// marks (F,) where it is given. A function of its own: inlined into the plan, the same loop
// ran 1.2x slower.
template <typename T>
__attribute__((noinline)) void constraints(
    const int32_t* faces, const int32_t* twin, const bool* alive, const T* length_mask,
    const T* bend_mask, const T* rest, const T* phi0, const T* w, int64_t S, int64_t H,
    T k_bend, const uint8_t* redo, const int32_t* length_at, const int32_t* pair_at,
    Length<T>* al, Pair<T>* ap) {
  const int32_t pad = static_cast<int32_t>(S);
  // after a split that overflowed the vertex slots, faces name slots past S until the host
  // grows the capacity and reruns the step (jaxfilm.core.slots): such constraints are inactive
  // here (the XLA sweep's gathers clamp and its scatters drop them; the step is discarded)
  auto in_range = [S](int32_t v) { return (v >= 0) & (v < S); };
  // face and corner of a half-edge without a division (it would not be strength-reduced here)
  auto face = [](int32_t h) { return static_cast<int32_t>((uint64_t(h) * 0xAAAAAAABull) >> 33); };
  auto opp = [&](int32_t h) {
    int32_t f = face(h), k = h - 3 * f;
    return faces[3 * f + (k == 0 ? 2 : k - 1)];
  };
  for (int32_t f = 0; f < H / 3; ++f) {
    if (redo && !redo[f]) continue;
    const int32_t* v = faces + 3 * f;
    const bool live = alive[f];
    for (int k = 0; k < 3; ++k) {
      const int32_t h = 3 * f + k, t = twin[h] < H ? twin[h] : -1, u = t >= 0 ? t : h;
      int32_t o = v[k], g = v[k == 2 ? 0 : k + 1], q = v[k == 0 ? 2 : k - 1], r = opp(u);
      bool in = in_range(o) & in_range(g);
      o = in ? o : pad;
      g = in ? g : pad;
      bool on = in & live & ((t < 0) | (h < t)) & ((w[o] > T(0)) | (w[g] > T(0)));
      al[length_at[h]] = {o, g, rest[h], on ? length_mask[h] : T(0)};
      // the pair: this half and its twin's (whose own twin is h on a whole edge)
      in = in & in_range(q) & in_range(r);
      q = in ? q : pad;
      r = in ? r : pad;
      const bool both = in & live & (t >= 0) & alive[face(u)];
      T own = both & (w[q] > T(0)) ? bend_mask[h] : T(0);
      T other = both & (w[r] > T(0)) ? bend_mask[u] : T(0);
      T sum = own + other;
      T target = (own * phi0[h] + other * phi0[u]) / (sum > T(0) ? sum : T(1));
      T gain = k_bend * (sum - std::max(sum - T(1), T(0)) * k_bend);
      ap[pair_at[h]] = {o, g, q, r, sum > T(0) ? target : phi0[h], sum > T(0) ? gain : T(0)};
    }
  }
}

// Each colour's active constraints, in its order, into its own region (the end moves on only
// for an active one), padded to whole batches with `inert`: spans[2 c] and spans[2 c + 1] are
// colour c's start and end. `all` (C M,) holds each colour's members in place (inert for its
// padding), so this reads it in order.
template <typename E, typename Active>
void keep(int64_t C, int64_t M, const E* all, E inert, std::vector<E>& out,
          std::vector<size_t>& spans, Active active) {
  const int64_t R = (M + L - 1) / L * L;  // a colour's region, whole batches
  out.resize(C * R);
  spans.resize(2 * C);
  for (int64_t c = 0; c < C; ++c) {
    size_t n = c * R;
    for (const E* e = all + c * M; e < all + (c + 1) * M; ++e) {
      out[n] = *e;
      n += active(*e);
    }
    spans[2 * c] = c * R;
    for (; n % L; ++n) out[n] = inert;
    spans[2 * c + 1] = n;
  }
}

// The first place of each half-edge in colours `ids` (n,) (at (H,), n for none), and the
// later places of any named again (as (later, first); the sweep runs such a constraint once
// per place, as the XLA sweep does).
inline void places(const int32_t* ids, int64_t n, int64_t H, std::vector<int32_t>& at,
                   std::vector<std::pair<int32_t, int32_t>>& again) {
  at.assign(H, static_cast<int32_t>(n));
  again.clear();
  for (int64_t j = 0; j < n; ++j) {
    const int32_t h = ids[j];
    if ((h < 0) | (h >= H)) continue;  // the padding
    if (at[h] != n) again.emplace_back(static_cast<int32_t>(j), at[h]);
    else at[h] = static_cast<int32_t>(j);
  }
}

// The constraints of half-edges named again, copied from their first place to the others.
template <typename E>
void copy_again(const std::vector<std::pair<int32_t, int32_t>>& again, E* all) {
  for (const auto& [later, first] : again) all[later] = all[first];
}

template <typename A> bool same(const std::vector<A>& seen, const A* now, size_t n) {
  return seen.size() == n && std::memcmp(seen.data(), now, n * sizeof(A)) == 0;
}
template <typename A, typename B> void remember(std::vector<A>& seen, const B* now, size_t n) {
  seen.assign(now, now + n);
}

// Which faces' constraints the inputs changed since the plan's last call (p.redo (F,)), or
// false where they all must be built: another mesh, colours, masks, rest lengths, phi0 or
// stiffness. A half-edge's constraints read its face's corners and life, its twin, its twin
// face's corners and life, and the corners' freedom: a face is redone where any of these
// changed (in a bunny run, about one face in a hundred per step).
template <typename T>
bool changes(const int32_t* faces, const int32_t* twin, const bool* free, const bool* alive,
             const T* length_mask, const T* bend_mask, const T* rest, const T* phi0,
             const int32_t* length_ids, int64_t nl, const int32_t* bend_ids, int64_t nb,
             int64_t S, int64_t H, T k_bend, Plan<T>& p) {
  const int64_t F = H / 3;
  if (p.S != S || p.H != H || std::memcmp(&p.k_bend, &k_bend, sizeof(T)) ||
      !same(p.length_mask, length_mask, H) || !same(p.bend_mask, bend_mask, H) ||
      !same(p.rest, rest, H) || !same(p.phi0, phi0, H) || !same(p.length_ids, length_ids, nl) ||
      !same(p.bend_ids, bend_ids, nb) || p.faces.size() != size_t(H) ||
      p.free.size() != size_t(S) || p.alive.size() != size_t(F))
    return false;
  p.moved.resize(S + 1);
  p.dirty.resize(F);
  p.redo.resize(F);
  // raw pointers: stores through uint8_t may alias anything, the vectors' own fields too
  uint8_t* __restrict moved = p.moved.data();
  uint8_t* __restrict dirty = p.dirty.data();
  uint8_t* __restrict redo = p.redo.data();
  const uint8_t* __restrict was_free = p.free.data();
  const uint8_t* __restrict was_alive = p.alive.data();
  const int32_t* __restrict was_faces = p.faces.data();
  const int32_t* __restrict was_twin = p.twin.data();
  for (int64_t v = 0; v < S; ++v) moved[v] = was_free[v] != uint8_t(free[v]);
  moved[S] = 0;
  const uint32_t out = static_cast<uint32_t>(S);  // out-of-range corners read moved[S]
  for (int64_t f = 0; f < F; ++f) {
    const int32_t *v = faces + 3 * f, *was = was_faces + 3 * f;
    uint8_t d = (v[0] != was[0]) | (v[1] != was[1]) | (v[2] != was[2]) |
                (was_alive[f] != uint8_t(alive[f]));
    for (int k = 0; k < 3; ++k) d |= moved[std::min(static_cast<uint32_t>(v[k]), out)];
    dirty[f] = d;
  }
  for (int64_t f = 0; f < F; ++f) {
    uint8_t r = dirty[f];
    for (int k = 0; k < 3; ++k) {
      const int32_t t = twin[3 * f + k];
      r |= (t != was_twin[3 * f + k]) | ((t >= 0) & (t < H) ? dirty[t / 3] : uint8_t(0));
    }
    redo[f] = r;
  }
  return true;
}

// The plan of a state: every colour member's constraints (constraints; only those whose inputs
// changed since the last call, when it was the same mesh), then each colour's active ones
// (keep).
template <typename T>
void plan(const int32_t* faces, const int32_t* twin, const bool* free, const bool* alive,
          const T* length_mask, const T* bend_mask, const T* rest, const T* phi0,
          const int32_t* length_ids, int64_t lc, int64_t lm, const int32_t* bend_ids,
          int64_t bc, int64_t bm, int64_t S, int64_t H, T k_bend, Plan<T>& p) {
  const int64_t nl = lc * lm, nb = bc * bm;
  const int32_t pad = static_cast<int32_t>(S);
  const Length<T> inert_length{pad, pad, T(0), T(0)};
  const Pair<T> inert_pair{pad, pad, pad, pad, T(0), T(0)};
  const bool some = changes(faces, twin, free, alive, length_mask, bend_mask, rest, phi0,
                            length_ids, nl, bend_ids, nb, S, H, k_bend, p);
  if (!some) {  // everything anew: the colours' places, then every constraint
    places(length_ids, nl, H, p.length_at, p.length_again);
    places(bend_ids, nb, H, p.pair_at, p.pair_again);
    p.all_lengths.assign(nl + 1, inert_length);
    p.all_pairs.assign(nb + 1, inert_pair);
  }
  p.w.resize(S + 1);
  for (int64_t v = 0; v < S; ++v) p.w[v] = free[v] ? T(1) : T(0);
  p.w[S] = T(0);
  constraints<T>(faces, twin, alive, length_mask, bend_mask, rest, phi0, p.w.data(), S, H,
                 k_bend, some ? p.redo.data() : nullptr, p.length_at.data(), p.pair_at.data(),
                 p.all_lengths.data(), p.all_pairs.data());
  copy_again(p.length_again, p.all_lengths.data());
  copy_again(p.pair_again, p.all_pairs.data());
  if (!some) {
    p.S = S;
    p.H = H;
    p.k_bend = k_bend;
    remember(p.length_mask, length_mask, H);
    remember(p.bend_mask, bend_mask, H);
    remember(p.rest, rest, H);
    remember(p.phi0, phi0, H);
    remember(p.length_ids, length_ids, nl);
    remember(p.bend_ids, bend_ids, nb);
  }
  remember(p.faces, faces, H);
  remember(p.twin, twin, H);
  remember(p.alive, alive, H / 3);
  remember(p.free, free, S);
  keep(lc, lm, p.all_lengths.data(), inert_length, p.lengths, p.length_spans,
       [](const Length<T>& e) { return e.on != T(0); });
  keep(bc, bm, p.all_pairs.data(), inert_pair, p.pairs, p.pair_spans,
       [](const Pair<T>& e) { return e.gain != T(0); });
}

template <ffi::DataType D>
ffi::Error solve(ffi::Buffer<D> x_in, ffi::Buffer<D> rest_x, ffi::Buffer<D> rest_normal,
                 ffi::Buffer<ffi::PRED> free, ffi::Buffer<ffi::S32> faces,
                 ffi::Buffer<ffi::S32> twin, ffi::Buffer<ffi::PRED> face_alive,
                 ffi::Buffer<D> length_mask, ffi::Buffer<D> bend_mask, ffi::Buffer<D> rest,
                 ffi::Buffer<D> phi0, ffi::Buffer<ffi::S32> length_ids,
                 ffi::Buffer<ffi::S32> bend_ids, ffi::Buffer<D> scalars, int64_t iterations,
                 bool substrate, ffi::ResultBuffer<D> out) {
  using T = ffi::NativeType<D>;
  auto dims = x_in.dimensions();
  auto ld = length_ids.dimensions(), bd = bend_ids.dimensions();
  const int64_t S = dims.size() == 2 ? dims[0] : 0;
  const size_t H = twin.element_count();
  if (dims.size() != 2 || dims[1] != 3 || rest_x.element_count() != size_t(3 * S) ||
      rest_normal.element_count() != size_t(3 * S) || free.element_count() != size_t(S))
    return ffi::Error::InvalidArgument("positions must be (S, 3), free (S,)");
  if (H % 3 || faces.element_count() != H || face_alive.element_count() != H / 3 ||
      length_mask.element_count() != H || bend_mask.element_count() != H ||
      rest.element_count() != H || phi0.element_count() != H)
    return ffi::Error::InvalidArgument("faces must be (F, 3), per-half-edge arrays (3 F,)");
  if (ld.size() != 2 || bd.size() != 2 || scalars.element_count() != 4 + ATAN)
    return ffi::Error::InvalidArgument("colours must be (C, M), scalars (4 + ATAN,)");
  // k_len, k_bend, tiny, folded (constraints.FOLDED), then cpu.ATAN
  const T k_len = scalars.typed_data()[0], k_bend = scalars.typed_data()[1];
  const T tiny = scalars.typed_data()[2], folded = scalars.typed_data()[3];
  const T* atan = scalars.typed_data() + 4;
  const T tiny2 = tiny * tiny;

  static thread_local Plan<T> p;
  static thread_local std::vector<Vec<T>> xs;
  plan<T>(faces.typed_data(), twin.typed_data(), free.typed_data(), face_alive.typed_data(),
          length_mask.typed_data(), bend_mask.typed_data(), rest.typed_data(),
          phi0.typed_data(), length_ids.typed_data(), ld[0], ld[1], bend_ids.typed_data(),
          bd[0], bd[1], S, static_cast<int64_t>(H), k_bend, p);

  const T* X = x_in.typed_data();
  xs.resize(S + 1);
  Vec<T>* x = xs.data();
  for (int64_t i = 0; i < S; ++i) x[i] = {X[3 * i], X[3 * i + 1], X[3 * i + 2]};
  x[S] = {T(0), T(0), T(0)};
  const T *RX = rest_x.typed_data(), *RN = rest_normal.typed_data();
  const bool* F = free.typed_data();
  const T* w = p.w.data();
  const Length<T>* lengths = p.lengths.data();
  const Pair<T>* pairs = p.pairs.data();
  for (int64_t it = 0; it < iterations; ++it) {
    // colours one after another; a batch never spans two (each colour is padded to whole ones)
    for (size_t c = 0; c < p.length_spans.size(); c += 2)
      for (size_t b = p.length_spans[c]; b < p.length_spans[c + 1]; b += L)
        length_batch(x, w, lengths + b, k_len, tiny2);
    for (size_t c = 0; c < p.pair_spans.size(); c += 2)
      for (size_t b = p.pair_spans[c]; b < p.pair_spans[c + 1]; b += L)
        pair_batch(x, w, pairs + b, tiny2, folded, atan);
    if (substrate) {  // jaxfilm.pbd.solve.substrate_body
      for (int64_t i = 0; i < S; ++i) {
        if (!F[i]) continue;
        const T* r = RX + 3 * i;
        const T* n = RN + 3 * i;
        T depth = (x[i].x - r[0]) * n[0] + (x[i].y - r[1]) * n[1] + (x[i].z - r[2]) * n[2];
        T m = std::min(depth, T(0));
        x[i].x -= m * n[0]; x[i].y -= m * n[1]; x[i].z -= m * n[2];
      }
    }
  }
  T* o = out->typed_data();
  for (int64_t i = 0; i < S; ++i) {
    o[3 * i] = x[i].x; o[3 * i + 1] = x[i].y; o[3 * i + 2] = x[i].z;
  }
  return ffi::Error::Success();
}

template <ffi::DataType D>
auto binding() {
  using F = ffi::Buffer<D>;
  using I = ffi::Buffer<ffi::S32>;
  using B = ffi::Buffer<ffi::PRED>;
  return ffi::Ffi::Bind()
      .template Arg<F>().template Arg<F>().template Arg<F>()   // x, rest_x, rest_normal (S, 3)
      .template Arg<B>()                                       // free (S,)
      .template Arg<I>().template Arg<I>().template Arg<B>()   // faces (F, 3), twin, face_alive
      .template Arg<F>().template Arg<F>()                     // length_mask, bend_mask (H,)
      .template Arg<F>().template Arg<F>()                     // rest_length, phi0 (H,)
      .template Arg<I>().template Arg<I>()                     // length, bend colours (C, M)
      .template Arg<F>()                                       // k_len, k_bend, tiny, ...
      .template Attr<int64_t>("iterations")
      .template Attr<bool>("substrate")
      .template Ret<F>();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_gauss_seidel_f32, solve<ffi::F32>, binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_gauss_seidel_f64, solve<ffi::F64>, binding<ffi::F64>());
