// Inference-only volume compositing on the CPU: nvsaug.render.renderer.composite and the depth statistics of
// render_rays in one pass per ray (OpenMP over rays), for renders without gradients. The torch path stays the
// reference (training, CUDA); tests/render/test_composite_fused.py holds the two equal to float32 rounding.
//
// Per ray, intervals [s0_i, s1_i) = t·scale (metres), δ_i = max(s1_i − s0_i, 0), s̄_i their midpoints:
//   sd_i = σ_i δ_i / scale,  T_i = exp(−Σ_{j<i} sd_j),  w_i = T_i (1 − e^{−sd_i})
//   lamp:  c_i ← c_i ⊙ L(s̄_i, φ[, δ_i])   (nvsaug.render.lamp)
//   clear: C = Σ w_i c_i + (1 − Σ w_i) c_bg
//   water: C = Σ w_i e^{−σ_attn s̄_i} c_i + c_bs ⊙ [(1 − e^{−σ_bs s0_0}) + Σ T_i e^{−σ_bs s0_i} σ_bs (1 − e^{−a_i δ_i})/a_i
//                                               + T_K e^{−σ_bs s1_{K−1}}],   a_i = σ_i/scale + σ_bs
//   C ← C ⊙ gain;  D = Σ w_i z_i / max(Σ w_i, 1e-6), z_i = z_scale·s̄_i;  std = √(Σ w_i (z_i − D)² / max(Σ w_i, 1e-6))
// A ray stops once T < e^-30; a sample with colour 0 (Field.render_forward leaves the samples that do not contribute
// black) skips the lamp and the direct term, which are 0 there.
#include <torch/extension.h>
#include <omp.h>
#include <algorithm>
#include <cmath>
#include <vector>

namespace {

constexpr int kKnots = 7;             // lamp beam profile: knots from 0° (nvsaug.render.lamp.N_KNOTS)
// a ray is done once its transmittance is below e^-30 ≈ 1e-13: what its later samples add (weights, backscatter,
// the end term) is below that, far under float32's resolution of the sums
constexpr float kDoneLogT = 30.0f;

// nvsaug.render.lamp.Lamp.kernel_params: the learned lamp and the module's constants
struct LampParams {
  bool on = false;
  float a[3], b[3], knots[kKnots], ref, inv_gamma;
  float min_range_share, local_logit_max, min_light, knot_step_deg;
};

LampParams lamp_params(const torch::Tensor& lamp) {
  LampParams p;
  if (lamp.numel() == 0) return p;
  TORCH_CHECK(lamp.numel() == 6 + kKnots + 6,
              "composite: lamp must hold a(3), b(3), knots(7), ref, 1/gamma and 4 constants (Lamp.kernel_params)");
  auto l = lamp.to(torch::kFloat).contiguous();
  const float* v = l.data_ptr<float>();
  p.on = true;
  for (int c = 0; c < 3; ++c) { p.a[c] = v[c]; p.b[c] = v[3 + c]; }
  for (int k = 0; k < kKnots; ++k) p.knots[k] = v[6 + k];
  const float* t = v + 6 + kKnots;
  p.ref = t[0];
  p.inv_gamma = t[1];
  p.min_range_share = t[2];
  p.local_logit_max = t[3];
  p.min_light = t[4];
  p.knot_step_deg = t[5];
  return p;
}

inline float spot(const LampParams& p, float cos_phi) {
  cos_phi = std::min(1.0f, std::max(-1.0f, cos_phi));
  float x = std::acos(cos_phi) * (180.0f / static_cast<float>(M_PI)) / p.knot_step_deg;
  x = std::min(static_cast<float>(kKnots - 1), std::max(0.0f, x));
  int i0 = std::min(static_cast<int>(std::floor(x)), kKnots - 2);
  float f = x - static_cast<float>(i0);
  return p.knots[i0] * (1.0f - f) + p.knots[i0 + 1] * f;
}

void check_f32(const torch::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == torch::kFloat && t.is_contiguous(),
              "composite: ", name, " must be a contiguous float32 CPU tensor");
}

}  // namespace

// sigma (R,K), rgb (R,K,3), t0/t1 (R,K) normalised, zscale (R,); medium (9: σ_attn, σ_bs, c_bs) or empty;
// background (3, the colour) used without a medium; lamp (19, see lamp_params) or empty; lamp_logit (R,K) or
// empty; gain (1,3), (R,3) or empty. Returns rgb (R,3), acc (R,), depth (R,), depth_std (R,).
std::vector<torch::Tensor> composite_infer(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0, torch::Tensor t1,
                                           torch::Tensor zscale, double scale, torch::Tensor medium,
                                           torch::Tensor background, torch::Tensor lamp, torch::Tensor lamp_logit,
                                           torch::Tensor gain) {
  check_f32(sigma, "sigma"); check_f32(rgb, "rgb"); check_f32(t0, "t0"); check_f32(t1, "t1");
  check_f32(zscale, "zscale");
  const int64_t R = sigma.size(0), K = sigma.size(1);
  TORCH_CHECK(rgb.size(0) == R && rgb.size(1) == K && rgb.size(2) == 3, "composite: rgb must be (R,K,3)");
  const bool water = medium.numel() > 0;
  TORCH_CHECK(!water || medium.numel() == 9, "composite: medium must hold σ_attn, σ_bs, c_bs (9 values)");
  auto med = water ? medium.to(torch::kFloat).contiguous() : torch::zeros({9});
  auto bg = background.to(torch::kFloat).contiguous();
  TORCH_CHECK(water || bg.numel() == 3, "composite: background must hold 3 values");
  const LampParams lp = lamp_params(lamp);
  const bool local = lamp_logit.numel() > 0;
  if (local) check_f32(lamp_logit, "lamp_logit");
  const int64_t G = gain.numel() ? gain.size(0) : 0;
  auto gn = G ? gain.to(torch::kFloat).contiguous() : torch::ones({1, 3});
  TORCH_CHECK(G == 0 || G == 1 || G == R, "composite: gain must be (1,3) or (R,3)");

  auto out = torch::empty({R, 3}, sigma.options());
  auto acc_t = torch::empty({R}, sigma.options());
  auto depth_t = torch::empty({R}, sigma.options());
  auto std_t = torch::empty({R}, sigma.options());
  const float* sg = sigma.data_ptr<float>();
  const float* cl = rgb.data_ptr<float>();
  const float* a0 = t0.data_ptr<float>();
  const float* a1 = t1.data_ptr<float>();
  const float* zs = zscale.data_ptr<float>();
  const float* mv = med.data_ptr<float>();
  const float* bgv = water ? nullptr : bg.data_ptr<float>();
  const float* ll = local ? lamp_logit.data_ptr<float>() : nullptr;
  const float* gv = gn.data_ptr<float>();
  float* po = out.data_ptr<float>();
  float* pa = acc_t.data_ptr<float>();
  float* pd = depth_t.data_ptr<float>();
  float* ps = std_t.data_ptr<float>();
  const float sc = static_cast<float>(scale);
  const float* attn = mv;
  const float* bs = mv + 3;
  const float* cbs = mv + 6;
  float ratio_ab[3], att_ref[3];   // a_c / b_c and e^{σ_attn s_ref}
  for (int c = 0; c < 3; ++c) {
    ratio_ab[c] = lp.on ? lp.a[c] / lp.b[c] : 1.0f;
    att_ref[c] = lp.on && water ? std::exp(attn[c] * lp.ref) : 1.0f;
  }

#pragma omp parallel
  {
    std::vector<float> wz(2 * K);   // weights and depths of the ray's samples (the std's second pass)
    // rays differ in cost (lit samples, where they stop): dynamic chunks keep both cores busy (static halves of
    // the image: 1.23x one core; dynamic: 1.6x)
#pragma omp for schedule(dynamic, 256)
    for (int64_t r = 0; r < R; ++r) {
      const float* s_r = sg + r * K;
      const float* c_r = cl + r * K * 3;
      const float z_scale = zs[r];
      const float sp = lp.on ? spot(lp, z_scale) : 0.0f;
      float logT = 0.0f, acc = 0.0f, wzs = 0.0f;
      float direct[3] = {0, 0, 0}, back[3] = {0, 0, 0};
      int64_t n = K;                    // samples before the ray's transmittance fell below kDoneT
      for (int64_t i = 0; i < K; ++i) {
        if (logT > kDoneLogT) { n = i; break; }
        const float s0 = a0[r * K + i] * sc, s1 = a1[r * K + i] * sc;
        const float delta = std::max(s1 - s0, 0.0f);
        const float smid = 0.5f * (s0 + s1);
        const float sd = s_r[i] * (delta / sc);
        const float T = std::exp(-logT);
        const float w = T * (1.0f - std::exp(-sd));
        logT += sd;
        acc += w;
        float col[3] = {c_r[i * 3], c_r[i * 3 + 1], c_r[i * 3 + 2]};
        const bool lit = col[0] != 0.0f || col[1] != 0.0f || col[2] != 0.0f;   // renders leave idle samples black
        float att[3] = {1.0f, 1.0f, 1.0f};                                     // e^{−σ_attn s̄}
        if (water && lit)
          for (int c = 0; c < 3; ++c) att[c] = std::exp(-attn[c] * smid);
        if (lp.on && lit) {
          const float fall_r = lp.ref / std::max(smid, lp.min_range_share * lp.ref);
          const float g0 = sp * fall_r * fall_r;
          // m_c = sigmoid(log b_c − log a_c + δ') = 1 / (1 + (a_c / b_c)·e^{−δ'}): one exp for the three channels
          const float e_dl = local ? std::exp(-lp.local_logit_max * std::tanh(ll[r * K + i] / lp.local_logit_max)) : 1.0f;
          for (int c = 0; c < 3; ++c) {
            const float g = water ? g0 * att[c] * att_ref[c] : g0;   // e^{−σ_attn (s̄ − s_ref)}
            float L;
            if (local) {
              const float m = 1.0f / (1.0f + ratio_ab[c] * e_dl);
              L = std::max((lp.a[c] + lp.b[c]) * (1.0f - m + m * g), lp.min_light);
            } else {
              L = lp.a[c] + lp.b[c] * g;
            }
            col[c] *= lp.inv_gamma == 1.0f ? L : std::pow(L, lp.inv_gamma);
          }
        }
        for (int c = 0; c < 3; ++c) {
          if (water) {
            if (lit) direct[c] += w * att[c] * col[c];
            const float ac = std::max(s_r[i] / sc + bs[c], 1e-12f);
            back[c] += T * std::exp(-bs[c] * s0) * bs[c] * (-std::expm1(-ac * delta) / ac);
          } else {
            direct[c] += w * col[c];
          }
        }
        const float z = z_scale * smid;
        wz[2 * i] = w;
        wz[2 * i + 1] = z;
        wzs += w * z;
      }
      const float* g = gv + (G == static_cast<int64_t>(R) && R > 1 ? r * 3 : 0);
      for (int c = 0; c < 3; ++c) {
        float v;
        if (water) {
          const float first = K ? a0[r * K] * sc : 0.0f, last = K ? a1[r * K + K - 1] * sc : 0.0f;
          const float b = (1.0f - std::exp(-bs[c] * first)) + back[c] + std::exp(-logT) * std::exp(-bs[c] * last);
          v = direct[c] + cbs[c] * b;
        } else {
          v = direct[c] + (1.0f - acc) * bgv[c];
        }
        po[r * 3 + c] = v * g[c];
      }
      const float accc = std::max(acc, 1e-6f);
      const float D = wzs / accc;
      float var = 0.0f;
      for (int64_t i = 0; i < n; ++i) {
        const float dz = wz[2 * i + 1] - D;
        var += wz[2 * i] * dz * dz;
      }
      pa[r] = acc;
      pd[r] = D;
      ps[r] = std::sqrt(std::max(var / accc, 0.0f));
    }
  }
  return {out, acc_t, depth_t, std_t};
}
