// The shear-lag stress field's relaxation compiled for the CPU, called from XLA through its FFI
// (jaxfilm.native builds and loads it; jaxfilm.stress.relax calls it).
//
// One call runs a step's Jacobi sweeps, with or without the Chebyshev weights, in the
// arithmetic and order of jaxfilm.stress._sweep and relax: the field as (p, q1, q2), three
// (F,) arrays; each sweep reads one copy and writes the other, face after face (the faces'
// loop is vectorised; the neighbours are gathered).
#include <algorithm>
#include <cstdint>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// One sweep of x = (p, q1, q2) into y: y <- new (Blend false: y is not read), or
// y <- y + omega (new - y) (Blend true: the Chebyshev step from the previous iterate y holds).
template <bool Blend, typename T>
void sweep(int64_t F, const T* __restrict p, const T* __restrict q1, const T* __restrict q2,
           const int32_t* __restrict nb, const T* __restrict turn, const T* __restrict edge,
           const T* __restrict coupling, const T* __restrict area, const T* __restrict fr,
           T relief2, T omega, T* __restrict yp, T* __restrict yq1, T* __restrict yq2) {
  const T *tc = turn, *ts = turn + 3 * F, *ec = edge, *es = edge + 3 * F;
  const int32_t last = static_cast<int32_t>(F - 1);
#pragma omp simd
  for (int64_t f = 0; f < F; ++f) {
    const T pf = p[f], q1f = q1[f], q2f = q2[f];
    T sw[3], sa[3], sb[3], sc[3];
    // the face's three half-edges (entries f, F + f, 2 F + f of the (3, F) arrays)
    for (int k = 0; k < 3; ++k) {
      const int64_t i = f + k * F;
      // as jnp indexing reads p[nb]: a negative index counts from the end, then it is clamped
      const int32_t n = std::min(std::max(nb[i] < 0 ? nb[i] + last + 1 : nb[i], 0), last);
      const T c = tc[i], s = ts[i];
      const T nq1 = q1[n], nq2 = q2[n];
      const T ia = p[n], ib = c * nq1 - s * nq2, ic = s * nq1 + c * nq2;
      const T ce = ec[i], se = es[i];
      const T e1 = ce * q1f + se * q2f;
      const T e2 = ce * q2f - se * q1f;
      const T ra = -e1, rb = -ce * pf - se * e2, rc = -se * pf + ce * e2;
      const T w = relief2 * coupling[i];
      const T wi = w * (T(1) - fr[i]), wf = w * fr[i];
      sw[k] = w;
      sa[k] = wi * ia + wf * ra;
      sb[k] = wi * ib + wf * rb;
      sc[k] = wi * ic + wf * rc;
    }
    const T den = area[f] + (sw[0] + sw[1] + sw[2]);
    const T np_ = (area[f] + (sa[0] + sa[1] + sa[2])) / den;
    const T nq1 = (sb[0] + sb[1] + sb[2]) / den, nq2 = (sc[0] + sc[1] + sc[2]) / den;
    if constexpr (Blend) {
      yp[f] += omega * (np_ - yp[f]);
      yq1[f] += omega * (nq1 - yq1[f]);
      yq2[f] += omega * (nq2 - yq2[f]);
    } else {
      yp[f] = np_; yq1[f] = nq1; yq2[f] = nq2;
    }
  }
}

template <ffi::DataType D>
ffi::Error relax(ffi::Buffer<D> stress, ffi::Buffer<ffi::S32> neighbour, ffi::Buffer<D> turn,
                 ffi::Buffer<D> edge, ffi::Buffer<D> coupling, ffi::Buffer<D> area,
                 ffi::Buffer<D> free, ffi::Buffer<ffi::PRED> boundary, ffi::Buffer<D> scalars,
                 ffi::Buffer<ffi::S32> count,
                 int64_t sweeps, bool chebyshev, ffi::ResultBuffer<D> out) {
  using T = ffi::NativeType<D>;
  auto dims = stress.dimensions();
  const int64_t F = dims.size() == 2 ? dims[0] : -1;
  const size_t H = 3 * static_cast<size_t>(F);
  if (F < 0 || dims[1] != 3 || neighbour.element_count() != H || turn.element_count() != 2 * H ||
      edge.element_count() != 2 * H || coupling.element_count() != H ||
      area.element_count() != size_t(F) || free.element_count() != H ||
      boundary.element_count() != H)
    return ffi::Error::InvalidArgument("stress must be (F, 3), the model's arrays (.., 3, F)");
  if (scalars.element_count() != 2 || count.element_count() != 1)
    return ffi::Error::InvalidArgument("scalars must be (relief, rho^2), count ()");
  const T relief = scalars.typed_data()[0], rho2 = scalars.typed_data()[1];
  const T relief2 = relief * relief;
  // jaxfilm.stress.relax's count: the first sweep always runs with the Chebyshev weights
  const int64_t n = std::min<int64_t>(
      sweeps, std::max<int64_t>(count.typed_data()[0], chebyshev ? 1 : 0));

  static thread_local std::vector<T> buf, fr;
  // the free degrees (H,), face after face, into the (3, F) layout of the model's arrays, 1 on
  // the boundary whatever was passed (jaxfilm.stress._free)
  fr.resize(H);
  const T* FR = free.typed_data();
  const bool* B = boundary.typed_data();
  for (int k = 0; k < 3; ++k)
    for (int64_t f = 0; f < F; ++f) fr[k * F + f] = B[k * F + f] ? T(1) : FR[3 * f + k];
  buf.resize(6 * F);
  T *a = buf.data(), *b = a + 3 * F;  // two copies of (p, q1, q2)
  const T* S = stress.typed_data();
  for (int64_t f = 0; f < F; ++f) {
    const T xx = S[3 * f], yy = S[3 * f + 1], xy = S[3 * f + 2];
    a[f] = (xx + yy) / T(2); a[F + f] = (xx - yy) / T(2); a[2 * F + f] = xy;
  }
  auto run = [&](const T* x, T* y, T omega, bool blend) {
    auto go = blend ? sweep<true, T> : sweep<false, T>;
    go(F, x, x + F, x + 2 * F, neighbour.typed_data(), turn.typed_data(), edge.typed_data(),
       coupling.typed_data(), area.typed_data(), fr.data(), relief2, omega, y, y + F,
       y + 2 * F);
  };
  const T* x = a;
  if (sweeps > 0) {
    if (!chebyshev) {
      T *cur = a, *next = b;
      for (int64_t k = 0; k < n; ++k) {
        run(cur, next, T(1), false);
        std::swap(cur, next);
      }
      x = cur;
    } else {
      // x1 = sweep(x0); then x_k+1 = x_k-1 + omega (sweep(x_k) - x_k-1)
      run(a, b, T(1), false);   // a: x0 (prev), b: x1
      T *prev = a, *cur = b;
      T omega = T(1);
      for (int64_t k = 1; k < n; ++k) {
        omega = k == 1 ? T(2) / (T(2) - rho2) : T(1) / (T(1) - T(0.25) * rho2 * omega);
        run(cur, prev, omega, true);   // prev becomes x_k+1
        std::swap(prev, cur);
      }
      x = cur;
    }
  }
  T* o = out->typed_data();
  for (int64_t f = 0; f < F; ++f) {
    const T p = x[f], q1 = x[F + f], q2 = x[2 * F + f];
    o[3 * f] = p + q1; o[3 * f + 1] = p - q1; o[3 * f + 2] = q2;
  }
  return ffi::Error::Success();
}

template <ffi::DataType D>
auto binding() {
  using F = ffi::Buffer<D>;
  using I = ffi::Buffer<ffi::S32>;
  return ffi::Ffi::Bind()
      .template Arg<F>()                                       // stress (F, 3)
      .template Arg<I>()                                       // neighbour (3, F)
      .template Arg<F>().template Arg<F>()                     // turn, edge (2, 3, F)
      .template Arg<F>().template Arg<F>()                     // coupling (3, F), area (F,)
      .template Arg<F>()                                       // free (H,)
      .template Arg<ffi::Buffer<ffi::PRED>>()                  // boundary (3, F)
      .template Arg<F>()                                       // relief, rho^2
      .template Arg<I>()                                       // count ()
      .template Attr<int64_t>("sweeps")
      .template Attr<bool>("chebyshev")
      .template Ret<F>();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_stress_f32, relax<ffi::F32>, binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxfilm_stress_f64, relax<ffi::F64>, binding<ffi::F64>());
