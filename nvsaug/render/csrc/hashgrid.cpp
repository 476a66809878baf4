// Fused multi-resolution hash-grid encoding (instant-ngp style) for the CPU, OpenMP (forward sample-blocked,
// backward level-parallel).
//
// x (B,3) in [0,1]; table (L,T,F); res (L) int64 cells per axis; out (B, L*F).
// Level l: p = x * N_l, corner c0 = min(floor(p), N_l - 1), w = p - c0, trilinear over 8 corners.
// Corner index: dense  i + j*(N+1) + k*(N+1)^2           when (N+1)^3 <= T
//               hashed (i ^ j*2654435761 ^ k*805459861) & (T-1)   (uint32 arithmetic, T a power of 2)
// Backward: grad_table[l, idx] += w * grad_out; each thread owns whole levels, so no atomics and the
// result is deterministic. No gradient w.r.t. x (sample positions are not optimised).
#include <torch/extension.h>
#include <omp.h>
#include <cstdint>
#include <algorithm>

namespace {

struct LevelInfo {
  int64_t n;        // cells per axis
  uint32_t stride;  // N+1
  bool dense;
};

// Encoding coordinates of a point: u = x (contract = false) or u = (contract(x) + 2) / 4 with the
// L-inf scene contraction contract(x) = x if |x|inf <= 1 else (2 - 1/|x|inf) x / |x|inf.
template <typename scalar_t>
inline void load_point(const scalar_t* xp, bool contract, scalar_t u[3]) {
  if (!contract) { u[0] = xp[0]; u[1] = xp[1]; u[2] = xp[2]; return; }
  scalar_t n = std::max(std::max(std::abs(xp[0]), std::abs(xp[1])), std::abs(xp[2]));
  scalar_t f = n <= scalar_t(1) ? scalar_t(1) : (scalar_t(2) - scalar_t(1) / n) / n;
  for (int d = 0; d < 3; ++d) u[d] = (xp[d] * f + scalar_t(2)) * scalar_t(0.25);
}

std::vector<LevelInfo> level_infos(const torch::Tensor& res, int64_t T) {
  auto r = res.to(torch::kCPU).to(torch::kInt64).contiguous();
  const int64_t* rp = r.data_ptr<int64_t>();
  std::vector<LevelInfo> out(r.numel());
  for (int64_t l = 0; l < r.numel(); ++l) {
    int64_t s = rp[l] + 1;
    out[l] = {rp[l], static_cast<uint32_t>(s), s * s * s <= T};
  }
  return out;
}

constexpr int64_t kSoaBlock = 256;   // samples per structure-of-arrays block (its arrays stay in L1)

// The corner rows idx[8][b] and trilinear weights wt[8][b] of n samples at encoding coordinates (u[0][b], u[1][b],
// u[2][b]) on level lv, in loops over the samples that the compiler vectorises (the index arithmetic, which a
// sample-at-a-time kernel spent most of its time on: 2.2x the forward here). Resolutions are below 2^31.
template <typename scalar_t>
inline void soa_corners(const scalar_t* const u[3], int64_t n, const LevelInfo& lv, uint32_t mask,
                        uint32_t (&idx)[8][kSoaBlock], scalar_t (&wt)[8][kSoaBlock]) {
  alignas(64) scalar_t w[3][kSoaBlock];
  alignas(64) uint32_t cell[3][kSoaBlock];
  const scalar_t nf = static_cast<scalar_t>(lv.n);
  const int32_t top = static_cast<int32_t>(lv.n - 1);
  for (int d = 0; d < 3; ++d) {
    const scalar_t* ud = u[d];
    for (int64_t b = 0; b < n; ++b) {
      scalar_t v = ud[b];
      v = v < scalar_t(0) ? scalar_t(0) : (v > scalar_t(1) ? scalar_t(1) : v);
      const scalar_t p = v * nf;
      int32_t i = static_cast<int32_t>(p);
      i = i > top ? top : i;
      cell[d][b] = static_cast<uint32_t>(i);
      w[d][b] = p - static_cast<scalar_t>(i);
    }
  }
  for (int corner = 0; corner < 8; ++corner) {
    const uint32_t dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1;
    uint32_t* ix = idx[corner];
    if (lv.dense) {
      const uint32_t s1 = lv.stride, s2 = lv.stride * lv.stride;
      for (int64_t b = 0; b < n; ++b) ix[b] = (cell[0][b] + dx) + (cell[1][b] + dy) * s1 + (cell[2][b] + dz) * s2;
    } else {
      for (int64_t b = 0; b < n; ++b)
        ix[b] = ((cell[0][b] + dx) ^ ((cell[1][b] + dy) * 2654435761u) ^ ((cell[2][b] + dz) * 805459861u)) & mask;
    }
    scalar_t* wc = wt[corner];
    for (int64_t b = 0; b < n; ++b)
      wc[b] = (dx ? w[0][b] : 1 - w[0][b]) * (dy ? w[1][b] : 1 - w[1][b]) * (dz ? w[2][b] : 1 - w[2][b]);
  }
}

// The encoding coordinates of points b0 .. b0 + n − 1 (load_point) into u[0..2][0 .. n − 1].
template <typename scalar_t>
inline void soa_points(const scalar_t* x, int64_t b0, int64_t n, bool contract, scalar_t* const u[3]) {
  for (int64_t b = 0; b < n; ++b) {
    scalar_t ub[3];
    load_point(x + (b0 + b) * 3, contract, ub);
    for (int d = 0; d < 3; ++d) u[d][b] = ub[d];
  }
}

// Forward: sample-blocked (each thread owns blocks of kSoaBlock samples and runs all levels over a block while its
// coordinates and output rows stay in cache); per level the corner rows and weights come from soa_corners, and only
// the table reads stay one sample at a time.
template <typename scalar_t, int F>
void forward_kernel(const scalar_t* x, const scalar_t* table, scalar_t* out, int64_t B, int64_t L, int64_t T,
                    const std::vector<LevelInfo>& lvs, bool contract) {
  const int64_t nblocks = (B + kSoaBlock - 1) / kSoaBlock;
  const uint32_t mask = static_cast<uint32_t>(T - 1);
#pragma omp parallel
  {
    alignas(64) scalar_t u[3][kSoaBlock], wt[8][kSoaBlock];
    alignas(64) uint32_t idx[8][kSoaBlock];
    scalar_t* const ub[3] = {u[0], u[1], u[2]};
#pragma omp for schedule(static)
    for (int64_t c = 0; c < nblocks; ++c) {
      const int64_t b0 = c * kSoaBlock, n = std::min(B, (c + 1) * kSoaBlock) - b0;
      soa_points(x, b0, n, contract, ub);
      for (int64_t l = 0; l < L; ++l) {
        soa_corners(ub, n, lvs[l], mask, idx, wt);
        const scalar_t* tab = table + l * T * F;
        scalar_t* o = out + b0 * L * F + l * F;
        for (int64_t b = 0; b < n; ++b) {
          scalar_t acc[F];
          for (int f = 0; f < F; ++f) acc[f] = 0;
          for (int corner = 0; corner < 8; ++corner) {
            const scalar_t* e = tab + static_cast<int64_t>(idx[corner][b]) * F;
            const scalar_t wc = wt[corner][b];
            for (int f = 0; f < F; ++f) acc[f] += wc * e[f];
          }
          for (int f = 0; f < F; ++f) o[b * L * F + f] = acc[f];
        }
      }
    }
  }
}

// Backward: the points' coordinates once (3 × B), then each thread owns whole levels (deterministic, no atomics);
// per level and block the corner rows and weights come from soa_corners and the scatter-add runs sample by sample.
template <typename scalar_t, int F>
void backward_kernel(const scalar_t* x, const scalar_t* gout, scalar_t* gtab, int64_t B, int64_t L, int64_t T,
                     const std::vector<LevelInfo>& lvs, bool contract) {
  const uint32_t mask = static_cast<uint32_t>(T - 1);
  std::vector<scalar_t> coords(3 * B);
  scalar_t* const u_all[3] = {coords.data(), coords.data() + B, coords.data() + 2 * B};
#pragma omp parallel for schedule(static)
  for (int64_t b0 = 0; b0 < B; b0 += kSoaBlock) {
    scalar_t* const ub[3] = {u_all[0] + b0, u_all[1] + b0, u_all[2] + b0};
    soa_points(x, b0, std::min(B - b0, kSoaBlock), contract, ub);
  }
#pragma omp parallel for schedule(static, 1)
  for (int64_t l = 0; l < L; ++l) {
    alignas(64) scalar_t wt[8][kSoaBlock];
    alignas(64) uint32_t idx[8][kSoaBlock];
    scalar_t* tab = gtab + l * T * F;
    for (int64_t b0 = 0; b0 < B; b0 += kSoaBlock) {
      const int64_t n = std::min(B - b0, kSoaBlock);
      const scalar_t* const ub[3] = {u_all[0] + b0, u_all[1] + b0, u_all[2] + b0};
      soa_corners(ub, n, lvs[l], mask, idx, wt);
      for (int64_t b = 0; b < n; ++b) {
        const scalar_t* g = gout + (b0 + b) * L * F + l * F;
        scalar_t gv[F];
        bool nz = false;
        for (int f = 0; f < F; ++f) { gv[f] = g[f]; nz |= (gv[f] != 0); }
        if (!nz) continue;
        for (int corner = 0; corner < 8; ++corner) {
          scalar_t* e = tab + static_cast<int64_t>(idx[corner][b]) * F;
          const scalar_t wc = wt[corner][b];
          for (int f = 0; f < F; ++f) e[f] += wc * gv[f];
        }
      }
    }
  }
}

void check_inputs(const torch::Tensor& x, const torch::Tensor& table) {
  TORCH_CHECK(x.device().is_cpu() && table.device().is_cpu(), "hashgrid: CPU tensors only");
  TORCH_CHECK(x.dim() == 2 && x.size(1) == 3, "hashgrid: x must be (B, 3)");
  TORCH_CHECK(table.dim() == 3, "hashgrid: table must be (L, T, F)");
  TORCH_CHECK(x.scalar_type() == table.scalar_type(), "hashgrid: x and table dtypes differ");
  const int64_t T = table.size(1);
  TORCH_CHECK(T > 0 && (T & (T - 1)) == 0, "hashgrid: table size must be a power of two");
}

#define DISPATCH_F(F_, ...)                                                             \
  switch (F_) {                                                                         \
    case 1: { constexpr int FF = 1; __VA_ARGS__; break; }                               \
    case 2: { constexpr int FF = 2; __VA_ARGS__; break; }                               \
    case 4: { constexpr int FF = 4; __VA_ARGS__; break; }                               \
    case 8: { constexpr int FF = 8; __VA_ARGS__; break; }                               \
    default: TORCH_CHECK(false, "hashgrid: features per level must be 1, 2, 4 or 8");   \
  }

}  // namespace

torch::Tensor hashgrid_forward(torch::Tensor x, torch::Tensor table, torch::Tensor res, bool contract) {
  check_inputs(x, table);
  x = x.contiguous();
  table = table.contiguous();
  const int64_t B = x.size(0), L = table.size(0), T = table.size(1), F = table.size(2);
  TORCH_CHECK(res.numel() == L, "hashgrid: res must have one entry per level");
  auto lvs = level_infos(res, T);
  auto out = torch::empty({B, L * F}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "hashgrid_forward", [&] {
    DISPATCH_F(F, forward_kernel<scalar_t, FF>(x.data_ptr<scalar_t>(), table.data_ptr<scalar_t>(),
                                               out.data_ptr<scalar_t>(), B, L, T, lvs, contract));
  });
  return out;
}

torch::Tensor hashgrid_backward(torch::Tensor grad_out, torch::Tensor x, torch::Tensor res, int64_t T,
                                int64_t F, bool contract) {
  TORCH_CHECK(grad_out.device().is_cpu() && x.device().is_cpu(), "hashgrid: CPU tensors only");
  x = x.contiguous();
  grad_out = grad_out.contiguous().to(x.scalar_type());
  const int64_t B = x.size(0), L = res.numel();
  TORCH_CHECK(grad_out.size(0) == B && grad_out.size(1) == L * F, "hashgrid: grad_out must be (B, L*F)");
  auto lvs = level_infos(res, T);
  auto gtab = torch::zeros({L, T, F}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "hashgrid_backward", [&] {
    DISPATCH_F(F, backward_kernel<scalar_t, FF>(x.data_ptr<scalar_t>(), grad_out.data_ptr<scalar_t>(),
                                                gtab.data_ptr<scalar_t>(), B, L, T, lvs, contract));
  });
  return gtab;
}

// Occupancy-grid marching: for rays (R,3)+(R,3) and bin edges (S+1), the candidates of bins [s0, s1) whose
// midpoint lies in an occupied cell of the G^3 grid over the contracted cube [-2,2]^3.
// Returns (ray index (M,), bin index (M,), positions (M,3)), ordered by ray then bin.
std::vector<torch::Tensor> march(torch::Tensor origins, torch::Tensor dirs, torch::Tensor edges, torch::Tensor occ,
                                 int64_t G, int64_t s0, int64_t s1) {
  TORCH_CHECK(origins.scalar_type() == torch::kFloat && dirs.scalar_type() == torch::kFloat &&
              edges.scalar_type() == torch::kFloat, "march: float32 tensors expected");
  origins = origins.contiguous(); dirs = dirs.contiguous(); edges = edges.contiguous();
  auto occ8 = occ.to(torch::kUInt8).contiguous();
  const float* o = origins.data_ptr<float>();
  const float* d = dirs.data_ptr<float>();
  const float* e = edges.data_ptr<float>();
  const uint8_t* g = occ8.data_ptr<uint8_t>();
  const int64_t R = origins.size(0);
  // rays in contiguous static chunks, one per thread, concatenated in thread order: the serial order
  const int nt = std::max(1, omp_get_max_threads());
  std::vector<std::vector<int64_t>> ri_t(nt), bi_t(nt);
  std::vector<std::vector<float>> pos_t(nt);
#pragma omp parallel num_threads(nt)
  {
    const int tid = omp_get_thread_num();
    auto& ri = ri_t[tid];
    auto& bi = bi_t[tid];
    auto& pos = pos_t[tid];
#pragma omp for schedule(static)
    for (int64_t r = 0; r < R; ++r) {
      for (int64_t s = s0; s < s1; ++s) {
        const float t = 0.5f * (e[s] + e[s + 1]);
        float x[3], u[3];
        for (int k = 0; k < 3; ++k) x[k] = o[r * 3 + k] + d[r * 3 + k] * t;
        load_point<float>(x, true, u);
        int64_t c[3];
        for (int k = 0; k < 3; ++k) {
          int64_t v = static_cast<int64_t>(u[k] * G);
          c[k] = v < 0 ? 0 : (v > G - 1 ? G - 1 : v);
        }
        if (g[(c[0] * G + c[1]) * G + c[2]]) {
          ri.push_back(r); bi.push_back(s);
          pos.push_back(x[0]); pos.push_back(x[1]); pos.push_back(x[2]);
        }
      }
    }
  }
  std::vector<int64_t> ri, bi;
  std::vector<float> pos;
  for (int k = 0; k < nt; ++k) {
    ri.insert(ri.end(), ri_t[k].begin(), ri_t[k].end());
    bi.insert(bi.end(), bi_t[k].begin(), bi_t[k].end());
    pos.insert(pos.end(), pos_t[k].begin(), pos_t[k].end());
  }
  const int64_t M = static_cast<int64_t>(ri.size());
  auto t_r = torch::from_blob(ri.data(), {M}, torch::kInt64).clone();
  auto t_b = torch::from_blob(bi.data(), {M}, torch::kInt64).clone();
  auto t_p = torch::from_blob(pos.data(), {M, 3}, torch::kFloat).clone();
  return {t_r, t_b, t_p};
}

// composite.cpp
std::vector<torch::Tensor> composite_infer(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0, torch::Tensor t1,
                                           torch::Tensor zscale, double scale, torch::Tensor medium,
                                           torch::Tensor background, torch::Tensor lamp, torch::Tensor lamp_logit,
                                           torch::Tensor gain);
// composite_train.cpp
std::vector<torch::Tensor> composite_train_forward(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0,
                                                   torch::Tensor t1, double scale, torch::Tensor medium,
                                                   torch::Tensor ab, torch::Tensor sp, torch::Tensor logit,
                                                   std::vector<double> consts);
std::vector<torch::Tensor> composite_train_backward(torch::Tensor sigma, torch::Tensor rgb, torch::Tensor t0,
                                                    torch::Tensor t1, double scale, torch::Tensor medium,
                                                    torch::Tensor ab, torch::Tensor sp, torch::Tensor logit,
                                                    std::vector<double> consts, torch::Tensor g_out,
                                                    torch::Tensor g_w, torch::Tensor g_acc);

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &hashgrid_forward, "hash-grid encoding forward (CPU, OpenMP)");
  m.def("backward", &hashgrid_backward, "hash-grid encoding backward w.r.t. the table (CPU, OpenMP)");
  m.def("march", &march, "occupied candidate samples along rays");
  m.def("composite", &composite_infer, "volume compositing without gradients (medium, lamp, exposure, depth)");
  m.def("composite_train_forward", &composite_train_forward,
        "volume compositing through water (and the lamp), for training");
  m.def("composite_train_backward", &composite_train_backward, "its gradients (sigma, colours, medium, lamp)");
  m.def("num_threads", []() { return omp_get_max_threads(); });
}
