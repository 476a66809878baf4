// Training composite through water on the CPU: nvsaug.render.renderer.composite's medium branch, the lamp that
// lights the colours before it included, with its gradients: one pass per ray forward and two backward (OpenMP
// over rays; each pass's exponentials in vectorised loops). The torch expression stays the reference:
// tests/render/test_composite_train.py holds the two equal.
//
// Per ray, s0_i = t0_i·scale, s1_i = t1_i·scale (metres), δ_i = max(s1_i − s0_i, 0), s̄_i = (s0_i + s1_i)/2:
//   sd_i = σ_i δ_i / scale,  T_i = exp(−Σ_{j<i} sd_j),  w_i = T_i (1 − e^{−sd_i}),  acc = Σ w_i
//   c_i ← c_i ⊙ L_i^{1/γ}   (the lamp, LampTerms below)
//   C = Σ w_i e^{−σ_attn s̄_i} c_i + c_bs ⊙ [(1 − e^{−σ_bs s0_0}) + Σ B_i + T_K e^{−σ_bs s1_{K−1}}]
//   B_i = T_i e^{−σ_bs s0_i} σ_bs q_i,  q_i = (1 − e^{−a_i δ_i}) / a_i,  a_i = max(σ_i/scale + σ_bs, 1e-12)
// Backward, with G_i = ∂L/∂w_i + ∂L/∂acc + Σ_c ∂L/∂C_c e^{−σ_attn s̄_i} c_i and g_c = ∂L/∂C_c · c_bs:
//   ∂L/∂sd_j = G_j T_{j+1} − Σ_{i>j} G_i w_i − Σ_c g_c (Σ_{i>j} B_i + T_K e^{−σ_bs s1_{K−1}})   (suffix sums)
//   ∂L/∂σ_j = ∂L/∂sd_j δ_j/scale + Σ_c g_c T_j e^{−σ_bs s0_j} σ_bs ∂q_j/∂a / scale,  ∂q/∂a = (δ e^{−aδ} − q)/a
// and the lamp's chain from ∂L/∂c_i = ∂L/∂C w_i e^{−σ_attn s̄_i}. The parameters' gradients are summed per thread
// in double, then over the threads in their order (deterministic for a given thread count).
#include <torch/extension.h>
#include <omp.h>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

// e^x in float32 from arithmetic only (Cephes' expf: x = n ln2 + r, a degree-7 polynomial in r, 2^n from the
// exponent bits), so that loops of it vectorise (std::floor would not, without -fno-trapping-math). Within a few ulp
// of expf over [−87, 88] (the tests hold the composite to torch's). Below −87 it returns e^−87 ≈ 1.6e-38, not a
// denormal or 0: a transmittance that small counts for nothing in float32 sums.
inline float exp_simd(float x) {
  x = std::min(88.0f, std::max(-87.0f, x));
  constexpr float kRound = 12582912.0f;            // 1.5·2^23: adding and subtracting it rounds to an integer
  const float n = (x * 1.44269504088896341f + kRound) - kRound;
  const float r = (x - n * 0.693359375f) + n * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

// ln x in float32 for normal x > 0 (Cephes' logf: x = 2^e·f with f in [√½, √2), a degree-9 polynomial in f − 1)
inline float log_simd(float x) {
  int32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  float e = static_cast<float>(((bits >> 23) & 0xff) - 127);
  const int32_t mbits = (bits & 0x007fffff) | 0x3f800000;     // the mantissa as a float in [1, 2)
  float f;
  std::memcpy(&f, &mbits, sizeof f);
  const bool big = f > 1.41421356237f;
  f = big ? 0.5f * f : f;
  e = big ? e + 1.0f : e;
  const float u = f - 1.0f, u2 = u * u;
  float p = 7.0376836292e-2f;
  p = p * u - 1.1514610310e-1f;
  p = p * u + 1.1676998740e-1f;
  p = p * u - 1.2420140846e-1f;
  p = p * u + 1.4249322787e-1f;
  p = p * u - 1.6668057665e-1f;
  p = p * u + 2.0000714765e-1f;
  p = p * u - 2.4999993993e-1f;
  p = p * u + 3.3333331174e-1f;
  float z = p * u * u2;
  z += e * -2.12194440e-4f;
  z += -0.5f * u2;
  return (u + z) + e * 0.693359375f;
}

inline float exp_t(float x) { return exp_simd(x); }
inline double exp_t(double x) { return std::exp(x); }   // float64 (tests, gradcheck): the library's
inline float log_t(float x) { return log_simd(x); }
inline double log_t(double x) { return std::log(x); }

// f(y) = (1 − e^{−y})/y and f'(y) for y ≥ 0: a Taylor series below 1/16 (where 1 − e^{−y} would cancel), else direct;
// both computed and one selected, so that a loop of it vectorises
template <typename T>
struct FdF { T f, df; };

template <typename T>
inline FdF<T> one_minus_exp_over(T y) {
  const T fs = T(1) + y * (T(-1) / 2 + y * (T(1) / 6 + y * (T(-1) / 24 + y * (T(1) / 120 + y * (T(-1) / 720)))));
  const T dfs = T(-1) / 2 + y * (T(1) / 3 + y * (T(-1) / 8 + y * (T(1) / 30 + y * (T(-1) / 144 + y * (T(1) / 840)))));
  const T ys = std::max(y, T(0.0625));
  const T e = exp_t(-ys);
  const T fd = (T(1) - e) / ys;
  const T dfd = (e - fd) / ys;
  const bool small = y < T(0.0625);
  return {small ? fs : fd, small ? dfs : dfd};
}

// The lamp (nvsaug.render.lamp), lighting the colours before the composite: for a sample at range s̄ on a ray with
// beam profile sp (Lamp.spot(cos φ), per ray), g = sp·fE, fE = (s_ref / max(s̄, s_min))²·e^{−σ_attn (s̄ − s_ref)};
// global L = a + b·g, per-point L = max((a + b)(1 − m + m·g), L_min) with m = sigmoid(ln b − ln a + δ),
// δ = δ_max·tanh(ℓ/δ_max); the colour is c·L^{1/γ}.
template <typename T>
struct LampTerms {
  bool on = false, local = false;
  T a[3], b[3], z0[3], ref = 1, s_min = 0, inv_gamma = 1, local_max = 4, min_light = 1e-6;
  const T* sp = nullptr;       // (R,)
  const T* logit = nullptr;    // (R,K) or null
};

template <typename T>
LampTerms<T> lamp_terms(const torch::Tensor& ab, const torch::Tensor& sp, const torch::Tensor& logit,
                        const std::vector<double>& consts) {
  LampTerms<T> lp;
  if (ab.numel() == 0) return lp;
  TORCH_CHECK(ab.numel() == 6 && consts.size() == 5, "composite_train: the lamp needs a, b (6) and 5 constants");
  lp.on = true;
  const T* v = ab.data_ptr<T>();
  for (int c = 0; c < 3; ++c) {
    lp.a[c] = v[c];
    lp.b[c] = v[3 + c];
    lp.z0[c] = static_cast<T>(std::log(static_cast<double>(v[3 + c])) - std::log(static_cast<double>(v[c])));
  }
  lp.ref = static_cast<T>(consts[0]);
  lp.inv_gamma = static_cast<T>(consts[1]);
  lp.s_min = static_cast<T>(consts[2] * consts[0]);
  lp.local_max = static_cast<T>(consts[3]);
  lp.min_light = static_cast<T>(consts[4]);
  lp.sp = sp.data_ptr<T>();
  lp.local = logit.numel() > 0;
  lp.logit = lp.local ? logit.data_ptr<T>() : nullptr;
  return lp;
}

// one ray's per-sample terms: T_i, w_i, δ_i, s̄_i, s0_i and, channel-major ([c·K + i]), e^{−σ_attn s̄_i},
// e^{−σ_bs s0_i}, q_i and ∂q_i/∂a; with the lamp, per channel the colour factor L^{1/γ}, ∂L^{1/γ}/∂L (0 where L is
// held at L_min), fE and m, and per sample tanh(ℓ/δ_max)
template <typename T>
struct RayTerms {
  std::vector<T> buf;
  int64_t K;
  T *Tv, *w, *delta, *smid, *s0, *th, *E, *e0, *q, *dq, *Lg, *P, *fE, *m;
  T logT_end = 0;
  explicit RayTerms(int64_t K_) : buf(30 * K_), K(K_) {
    T* p = buf.data();
    for (T** a : {&Tv, &w, &delta, &smid, &s0, &th}) { *a = p; p += K; }
    for (T** a : {&E, &e0, &q, &dq, &Lg, &P, &fE, &m}) { *a = p; p += 3 * K; }
  }

  // one channel of the lamp's terms; the local share and γ as template flags keep the loop free of branches. Not
  // inlined: inlined into the forward's ray loop, gcc 12 left the per-point loop scalar (7.3 against 1.2 ms)
  template <bool kLocal, bool kGamma>
  __attribute__((noinline)) void lamp_channel(const LampTerms<T>& lp, int c, T sp, T att) {
    const int64_t n = K;
    const T* __restrict smid_ = smid;
    const T* __restrict th_ = th;
    T* __restrict Lg_ = Lg + c * K;
    T* __restrict P_ = P + c * K;
    T* __restrict fE_ = fE + c * K;
    T* __restrict m_ = m + c * K;
    const T ac = lp.a[c], bc = lp.b[c], S = ac + bc, z0 = lp.z0[c], ref = lp.ref, s_min = lp.s_min;
    const T ig = lp.inv_gamma, lmax = lp.local_max, lmin = lp.min_light;
#pragma omp simd
    for (int64_t i = 0; i < n; ++i) {
      const T s = smid_[i];
      const T ratio = ref / std::max(s, s_min);
      const T fe = ratio * ratio * exp_t(-att * (s - ref));
      const T g = sp * fe;
      T L, mi = 0, keep = 1;
      if constexpr (kLocal) {
        mi = T(1) / (T(1) + exp_t(-(z0 + lmax * th_[i])));
        const T raw = S * (T(1) - mi + mi * g);
        keep = raw < lmin ? T(0) : T(1);
        L = std::max(raw, lmin);
      } else {
        L = ac + bc * g;
      }
      T lg = L, dlg = 1;
      if constexpr (kGamma) {
        lg = exp_t(ig * log_t(L));
        dlg = ig * lg / L;
      }
      Lg_[i] = lg;
      P_[i] = keep * dlg;
      fE_[i] = fe;
      m_[i] = mi;
    }
  }

  void fill_lamp(const LampTerms<T>& lp, int64_t r, const T* attn) {
    const T sp = lp.sp[r];
    if (lp.local) {                                  // tanh(ℓ/δ_max), once per sample for the three channels
      const T* __restrict ll = lp.logit + r * K;
      T* __restrict th_ = th;
      const int64_t n = K;
      const T lmax = lp.local_max;
#pragma omp simd
      for (int64_t i = 0; i < n; ++i) th_[i] = T(1) - T(2) / (exp_t(T(2) * ll[i] / lmax) + T(1));
    }
    const bool gamma = lp.inv_gamma != T(1);
    for (int c = 0; c < 3; ++c) {
      if (lp.local && gamma) lamp_channel<true, true>(lp, c, sp, attn[c]);
      else if (lp.local) lamp_channel<true, false>(lp, c, sp, attn[c]);
      else if (gamma) lamp_channel<false, true>(lp, c, sp, attn[c]);
      else lamp_channel<false, false>(lp, c, sp, attn[c]);
    }
  }

  void fill(const T* __restrict sg, const T* __restrict t0, const T* __restrict t1, const T* attn, const T* bs, T sc) {
    T* __restrict Tv_ = Tv;
    T* __restrict w_ = w;
    T* __restrict delta_ = delta;
    T* __restrict smid_ = smid;
    T* __restrict s0_ = s0;
    T logT = 0;
    for (int64_t i = 0; i < K; ++i) {              // sequential: the optical depth before each sample
      const T a = t0[i] * sc, b = t1[i] * sc;
      s0_[i] = a;
      delta_[i] = std::max(b - a, T(0));
      smid_[i] = T(0.5) * (a + b);
      const T sd = sg[i] * (delta_[i] / sc);
      Tv_[i] = -logT;                              // the exponent, exponentiated below
      w_[i] = sd;
      logT += sd;
    }
    logT_end = logT;
    const int64_t n = K;
#pragma omp simd
    for (int64_t i = 0; i < n; ++i) {
      const T Ti = exp_t(Tv_[i]);
      Tv_[i] = Ti;
      const T sd = w_[i];
      const bool small = sd < T(0.0625);           // 1 − e^{−sd}: its series where it would cancel; σ = ∞ gives 1
      w_[i] = Ti * (small ? sd * one_minus_exp_over(sd).f : T(1) - exp_t(-std::max(sd, T(0.0625))));
    }
    for (int c = 0; c < 3; ++c) {
      T* __restrict E_ = E + c * K;
      T* __restrict e0_ = e0 + c * K;
      T* __restrict q_ = q + c * K;
      T* __restrict dq_ = dq + c * K;
      const T ac = attn[c], bc = bs[c];
#pragma omp simd
      for (int64_t i = 0; i < n; ++i) {
        E_[i] = exp_t(-ac * smid_[i]);
        e0_[i] = exp_t(-bc * s0_[i]);
        const T a_raw = sg[i] / sc + bc;
        const T a = std::max(a_raw, T(1e-12));
        const T d = delta_[i];
        const FdF<T> r = one_minus_exp_over(a * d);
        q_[i] = d * r.f;
        dq_[i] = a_raw >= T(1e-12) ? d * d * r.df : T(0);
      }
    }
  }
};

void check(const torch::Tensor& t, const torch::Tensor& like, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == like.scalar_type() && t.is_contiguous(),
              "composite_train: ", name, " must be a contiguous CPU tensor of sigma's dtype");
}

template <typename T>
void forward_impl(const T* sg, const T* cl, const T* a0, const T* a1, const T* med, const LampTerms<T>& lp, T sc,
                  int64_t R, int64_t K, T* po, T* pw, T* pa) {
  const T* attn = med;
  const T* bs = med + 3;
  const T* cbs = med + 6;
#pragma omp parallel
  {
    RayTerms<T> rt(K);
#pragma omp for schedule(static)
    for (int64_t r = 0; r < R; ++r) {
      const T *c_r = cl + r * K * 3, *t0 = a0 + r * K, *t1 = a1 + r * K;
      rt.fill(sg + r * K, t0, t1, attn, bs, sc);
      if (lp.on) rt.fill_lamp(lp, r, attn);
      T acc = 0, direct[3] = {0, 0, 0}, back[3] = {0, 0, 0};
      for (int64_t i = 0; i < K; ++i) {
        const T w = rt.w[i];
        acc += w;
        pw[r * K + i] = w;
        for (int c = 0; c < 3; ++c) {
          const T col = c_r[i * 3 + c] * (lp.on ? rt.Lg[c * K + i] : T(1));
          direct[c] += w * rt.E[c * K + i] * col;
          back[c] += rt.Tv[i] * rt.e0[c * K + i] * bs[c] * rt.q[c * K + i];
        }
      }
      const T T_end = exp_t(-rt.logT_end);
      for (int c = 0; c < 3; ++c) {
        const T b = (T(1) - exp_t(-bs[c] * t0[0] * sc)) + back[c] + T_end * exp_t(-bs[c] * t1[K - 1] * sc);
        po[r * 3 + c] = direct[c] + cbs[c] * b;
      }
      pa[r] = acc;
    }
  }
}

// ∂/∂(a_c, b_c) (added to gm[9 + c], gm[12 + c]) and ∂/∂δ of the lamp for ∂L/∂L_c = u; returns ∂/∂g_c
template <typename T>
inline T lamp_backward(const LampTerms<T>& lp, int c, T u, T g, T mi, double* gm, T* g_delta) {
  if (!lp.local) {
    gm[9 + c] += static_cast<double>(u);
    gm[12 + c] += static_cast<double>(u * g);
    return u * lp.b[c];
  }
  const T S = lp.a[c] + lp.b[c];
  const T dS = u * (T(1) - mi + mi * g);
  const T dz = u * S * (g - T(1)) * mi * (T(1) - mi);        // through m = sigmoid(z), z = ln b − ln a + δ
  gm[9 + c] += static_cast<double>(dS - dz / lp.a[c]);
  gm[12 + c] += static_cast<double>(dS + dz / lp.b[c]);
  *g_delta += dz;
  return u * S * mi;
}

template <typename T>
struct Grads {    // the backward's outputs
  const T *go, *gw, *ga;
  T *gs, *gc, *gsp, *glogit;
  double* gm_threads;   // 15 per thread: σ_attn, σ_bs, c_bs, then the lamp's a and b
};

template <typename T>
void backward_impl(const T* sg, const T* cl, const T* a0, const T* a1, const T* med, const LampTerms<T>& lp, T sc,
                   int64_t R, int64_t K, const Grads<T>& out) {
  const T* attn = med;
  const T* bs = med + 3;
  const T* cbs = med + 6;
#pragma omp parallel
  {
    RayTerms<T> rt(K);
    double gm[15] = {0};   // this thread's rays' share of the parameters' gradients
#pragma omp for schedule(static)
    for (int64_t r = 0; r < R; ++r) {
      const T *c_r = cl + r * K * 3, *t0 = a0 + r * K, *t1 = a1 + r * K;
      rt.fill(sg + r * K, t0, t1, attn, bs, sc);
      if (lp.on) rt.fill_lamp(lp, r, attn);
      T back[3] = {0, 0, 0};
      for (int64_t i = 0; i < K; ++i)
        for (int c = 0; c < 3; ++c) back[c] += rt.Tv[i] * rt.e0[c * K + i] * bs[c] * rt.q[c * K + i];
      const T T_end = exp_t(-rt.logT_end);
      const T first_s0 = t0[0] * sc, last_s1 = t1[K - 1] * sc;
      T g[3], SB[3];
      const T gacc = out.ga ? out.ga[r] : T(0);
      for (int c = 0; c < 3; ++c) {
        const T go_c = out.go[r * 3 + c];
        g[c] = go_c * cbs[c];
        const T e_first = exp_t(-bs[c] * first_s0), e1 = exp_t(-bs[c] * last_s1);
        SB[c] = T_end * e1;                             // Σ_{i>j} B_i + T_K e^{−σ_bs s1}, from the end
        gm[6 + c] += static_cast<double>(go_c * ((T(1) - e_first) + back[c] + T_end * e1));
        gm[3 + c] += static_cast<double>(g[c] * (first_s0 * e_first - last_s1 * T_end * e1));
      }
      T Sw = 0, g_sp = 0;                              // Σ_{i>j} G_i w_i; ∂/∂ the ray's spot
      for (int64_t i = K - 1; i >= 0; --i) {           // from the end
        const T Ti = rt.Tv[i], w = rt.w[i], smid = rt.smid[i], s0 = rt.s0[i];
        T G = (out.gw ? out.gw[r * K + i] : T(0)) + gacc;
        T gsig_q = 0, sB = 0, g_delta = 0;
        for (int c = 0; c < 3; ++c) {
          const int64_t j = c * K + i;
          const T E = rt.E[j], raw = c_r[3 * i + c], go_c = out.go[r * 3 + c];
          const T lg = lp.on ? rt.Lg[j] : T(1), col = raw * lg;
          const T q = rt.q[j], dq = rt.dq[j], e0 = rt.e0[j];
          G += go_c * E * col;
          const T g_lit = go_c * w * E;
          out.gc[(r * K + i) * 3 + c] = g_lit * lg;
          gm[c] += static_cast<double>(-go_c * w * col * E * smid);
          if (lp.on) {
            const T fe = rt.fE[j], gl = lp.sp[r] * fe;
            const T dg = lamp_backward(lp, c, g_lit * raw * rt.P[j], gl, rt.m[j], gm, &g_delta);
            g_sp += dg * fe;
            gm[c] += static_cast<double>(-dg * gl * (smid - lp.ref));
          }
          gsig_q += g[c] * Ti * e0 * bs[c] * dq;
          gm[3 + c] += static_cast<double>(g[c] * Ti * e0 * (q - s0 * bs[c] * q + bs[c] * dq));
          sB += g[c] * SB[c];
          SB[c] += Ti * e0 * bs[c] * q;
        }
        const T g_sd = G * (Ti - w) - Sw - sB;         // T_{i+1} = T_i − w_i
        out.gs[r * K + i] = g_sd * rt.delta[i] / sc + gsig_q / sc;
        if (lp.local) out.glogit[r * K + i] = g_delta * (T(1) - rt.th[i] * rt.th[i]);   // dδ/dℓ = 1 − tanh²
        Sw += G * w;
      }
      if (lp.on) out.gsp[r] = g_sp;
    }
    double* mine = out.gm_threads + 15 * omp_get_thread_num();
    for (int k = 0; k < 15; ++k) mine[k] = gm[k];
  }
}

}  // namespace

// sigma (R,K), rgb (R,K,3) colours, t0/t1 (R,K) normalised, medium (9: σ_attn, σ_bs, c_bs); the lamp: ab (6: a, b)
// or empty, sp (R,) the rays' beam profile, logit (R,K) per-point share offsets or empty, consts (s_ref, 1/γ,
// MIN_RANGE_SHARE, LOCAL_LOGIT_MAX, MIN_LIGHT). float32 or float64. Returns rgb (R,3), weights (R,K), acc (R,).
std::vector<torch::Tensor> composite_train_forward(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0,
                                                   torch::Tensor t1, double scale, torch::Tensor medium,
                                                   torch::Tensor ab, torch::Tensor sp, torch::Tensor logit,
                                                   std::vector<double> consts) {
  check(rgb, sigma, "rgb"); check(t0, sigma, "t0"); check(t1, sigma, "t1"); check(medium, sigma, "medium");
  check(sigma, sigma, "sigma");
  const int64_t R = sigma.size(0), K = sigma.size(1);
  TORCH_CHECK(K > 0 && rgb.size(0) == R && rgb.size(1) == K && rgb.size(2) == 3 && medium.numel() == 9,
              "composite_train: rgb must be (R,K,3), medium hold 9 values, K > 0");
  if (ab.numel()) {
    check(ab, sigma, "ab"); check(sp, sigma, "sp");
    TORCH_CHECK(sp.numel() == R, "composite_train: sp must hold one value per ray");
    if (logit.numel()) {
      check(logit, sigma, "logit");
      TORCH_CHECK(logit.numel() == R * K, "composite_train: logit must be (R,K)");
    }
  }
  auto out = torch::empty({R, 3}, sigma.options());
  auto w = torch::empty({R, K}, sigma.options());
  auto acc = torch::empty({R}, sigma.options());
  AT_DISPATCH_FLOATING_TYPES(sigma.scalar_type(), "composite_train_forward", [&] {
    const LampTerms<scalar_t> lp = lamp_terms<scalar_t>(ab, sp, logit, consts);
    forward_impl<scalar_t>(sigma.data_ptr<scalar_t>(), rgb.data_ptr<scalar_t>(), t0.data_ptr<scalar_t>(),
                           t1.data_ptr<scalar_t>(), medium.data_ptr<scalar_t>(), lp, static_cast<scalar_t>(scale), R,
                           K, out.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(), acc.data_ptr<scalar_t>());
  });
  return {out, w, acc};
}

// Gradients of the forward's inputs for ∂L/∂rgb_out (R,3), ∂L/∂w (R,K) or empty, ∂L/∂acc (R,) or empty:
// ∂L/∂sigma (R,K), ∂L/∂rgb (R,K,3), ∂L/∂medium (9), and with the lamp ∂L/∂ab (6), ∂L/∂sp (R,), ∂L/∂logit (R,K)
// (empty where not given).
std::vector<torch::Tensor> composite_train_backward(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0,
                                                    torch::Tensor t1, double scale, torch::Tensor medium,
                                                    torch::Tensor ab, torch::Tensor sp, torch::Tensor logit,
                                                    std::vector<double> consts, torch::Tensor g_out,
                                                    torch::Tensor g_w, torch::Tensor g_acc) {
  check(g_out, sigma, "g_out");
  if (g_w.numel()) check(g_w, sigma, "g_w");
  if (g_acc.numel()) check(g_acc, sigma, "g_acc");
  const int64_t R = sigma.size(0), K = sigma.size(1);
  auto gs = torch::empty({R, K}, sigma.options());
  auto gc = torch::empty({R, K, 3}, sigma.options());
  auto g_sp = torch::empty({ab.numel() ? R : 0}, sigma.options());
  auto g_logit = torch::empty({ab.numel() && logit.numel() ? R : 0, K}, sigma.options());
  const int nt = omp_get_max_threads();
  std::vector<double> gm_threads(15 * static_cast<size_t>(nt), 0.0);
  AT_DISPATCH_FLOATING_TYPES(sigma.scalar_type(), "composite_train_backward", [&] {
    const LampTerms<scalar_t> lp = lamp_terms<scalar_t>(ab, sp, logit, consts);
    const Grads<scalar_t> out{g_out.data_ptr<scalar_t>(), g_w.numel() ? g_w.data_ptr<scalar_t>() : nullptr,
                              g_acc.numel() ? g_acc.data_ptr<scalar_t>() : nullptr, gs.data_ptr<scalar_t>(),
                              gc.data_ptr<scalar_t>(), g_sp.numel() ? g_sp.data_ptr<scalar_t>() : nullptr,
                              g_logit.numel() ? g_logit.data_ptr<scalar_t>() : nullptr, gm_threads.data()};
    backward_impl<scalar_t>(sigma.data_ptr<scalar_t>(), rgb.data_ptr<scalar_t>(), t0.data_ptr<scalar_t>(),
                            t1.data_ptr<scalar_t>(), medium.data_ptr<scalar_t>(), lp, static_cast<scalar_t>(scale), R,
                            K, out);
  });
  std::vector<double> gm(15, 0.0);
  for (int t = 0; t < nt; ++t)
    for (int k = 0; k < 15; ++k) gm[k] += gm_threads[15 * t + k];
  // copies (gm dies here), also where the dtype is already float64
  auto all = torch::from_blob(gm.data(), {15}, torch::kFloat64).to(sigma.scalar_type(), false, true);
  auto g_ab = ab.numel() ? all.slice(0, 9, 15).clone() : torch::empty({0}, sigma.options());
  return {gs, gc, all.slice(0, 0, 9).clone(), g_ab, g_sp, g_logit};
}
