// The masked GRU of ask4help.rl.recurrent as two C++ loops over time (forward and backward), for
// float32 CPU tensors. Built on first use by ask4help.rl.gru_kernel (torch.utils.cpp_extension);
// see that module for why it exists. Same maths as nn.GRU (one layer, biases):
//   r = sigmoid(gi_r + W_hr h + b_hr), z = sigmoid(gi_z + W_hz h + b_hz),
//   n = tanh(gi_n + r * (W_hn h + b_hn)), h' = (1 - z) * n + z * h,
// with h multiplied by keep[t, b] (0 at an episode start) before step t. The matrix products are
// ATen's (MKL), the transcendental gates ATen's vectorised ones, the rest plain loops: what costs
// in the Python loop is the ~40 dispatched ops per step, not the arithmetic.
#include <torch/extension.h>
#include <vector>

namespace {
void check(const torch::Tensor& t, int64_t dim, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == torch::kFloat32 && t.is_contiguous() && t.dim() == dim,
              "masked_gru kernel: ", name, " must be a contiguous float32 CPU tensor of ", dim, " dims");
}
}  // namespace

// gi (T, B, 3H): the input projection W_ih x + b_ih; h0 (B, H); keep (T, B); w_hh (3H, H); b_hh (3H).
// Returns out (T, B, H) and what the backward needs: the masked state entering each step, r and z,
// n, and W_hn h + b_hn.
std::vector<torch::Tensor> masked_gru_forward(torch::Tensor gi, torch::Tensor h0, torch::Tensor keep,
                                              torch::Tensor w_hh, torch::Tensor b_hh) {
  check(gi, 3, "gi"); check(h0, 2, "h0"); check(keep, 2, "keep"); check(w_hh, 2, "w_hh"); check(b_hh, 1, "b_hh");
  const int64_t T = gi.size(0), B = gi.size(1), H = gi.size(2) / 3;
  TORCH_CHECK(gi.size(2) == 3 * H && h0.size(0) == B && h0.size(1) == H && keep.size(0) == T && keep.size(1) == B &&
              w_hh.size(0) == 3 * H && w_hh.size(1) == H && b_hh.size(0) == 3 * H, "masked_gru kernel: shapes disagree");
  auto opts = gi.options();
  auto out = torch::empty({T, B, H}, opts);
  auto hprev = torch::empty({T, B, H}, opts);
  auto rz = torch::empty({T, B, 2 * H}, opts);
  auto nn = torch::empty({T, B, H}, opts);
  auto hn = torch::empty({T, B, H}, opts);
  auto w_t = w_hh.t();
  auto gh = torch::empty({B, 3 * H}, opts);
  const float* gi_p = gi.data_ptr<float>();
  const float* keep_p = keep.data_ptr<float>();
  float* out_p = out.data_ptr<float>();
  float* hp_p = hprev.data_ptr<float>();
  float* rz_p = rz.data_ptr<float>();
  float* nn_p = nn.data_ptr<float>();
  float* hn_p = hn.data_ptr<float>();
  const float* gh_p = gh.data_ptr<float>();
  const float* h_p = h0.data_ptr<float>();
  for (int64_t t = 0; t < T; ++t) {
    float* hpt = hp_p + t * B * H;
    for (int64_t b = 0; b < B; ++b) {
      const float k = keep_p[t * B + b];
      for (int64_t j = 0; j < H; ++j) hpt[b * H + j] = h_p[b * H + j] * k;
    }
    auto hp_t = hprev[t];
    at::addmm_out(gh, b_hh, hp_t, w_t);
    const float* git = gi_p + t * B * 3 * H;
    float* rzt = rz_p + t * B * 2 * H;
    float* hnt = hn_p + t * B * H;
    float* nnt = nn_p + t * B * H;
    for (int64_t b = 0; b < B; ++b) {
      for (int64_t j = 0; j < 2 * H; ++j) rzt[b * 2 * H + j] = git[b * 3 * H + j] + gh_p[b * 3 * H + j];
      for (int64_t j = 0; j < H; ++j) hnt[b * H + j] = gh_p[b * 3 * H + 2 * H + j];
    }
    auto rz_t = rz[t];
    rz_t.sigmoid_();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t j = 0; j < H; ++j)
        nnt[b * H + j] = git[b * 3 * H + 2 * H + j] + rzt[b * 2 * H + j] * hnt[b * H + j];
    auto nn_t = nn[t];
    nn_t.tanh_();
    float* ot = out_p + t * B * H;
    for (int64_t b = 0; b < B; ++b)
      for (int64_t j = 0; j < H; ++j) {
        const float n = nnt[b * H + j], z = rzt[b * 2 * H + H + j];
        ot[b * H + j] = n + z * (hpt[b * H + j] - n);
      }
    h_p = ot;
  }
  return {out, hprev, rz, nn, hn};
}

// Backward: the gradients of gi, h0, w_hh and b_hh given gout, the gradient of out (every step's
// state, the last one included).
std::vector<torch::Tensor> masked_gru_backward(torch::Tensor gout, torch::Tensor hprev, torch::Tensor rz,
                                               torch::Tensor nn, torch::Tensor hn, torch::Tensor keep,
                                               torch::Tensor w_hh) {
  check(gout, 3, "gout"); check(hprev, 3, "hprev"); check(rz, 3, "rz"); check(nn, 3, "nn"); check(hn, 3, "hn");
  check(keep, 2, "keep"); check(w_hh, 2, "w_hh");
  const int64_t T = gout.size(0), B = gout.size(1), H = gout.size(2);
  auto opts = gout.options();
  auto dgi = torch::empty({T, B, 3 * H}, opts);
  auto dgh = torch::empty({T, B, 3 * H}, opts);
  auto dh = torch::zeros({B, H}, opts);
  auto dhp = torch::empty({B, H}, opts);
  float* dh_p = dh.data_ptr<float>();
  const float* dhp_p = dhp.data_ptr<float>();
  const float* go_p = gout.data_ptr<float>();
  const float* hp_p = hprev.data_ptr<float>();
  const float* rz_p = rz.data_ptr<float>();
  const float* nn_p = nn.data_ptr<float>();
  const float* hn_p = hn.data_ptr<float>();
  const float* keep_p = keep.data_ptr<float>();
  float* dgi_p = dgi.data_ptr<float>();
  float* dgh_p = dgh.data_ptr<float>();
  for (int64_t t = T - 1; t >= 0; --t) {
    const int64_t o = t * B * H;
    for (int64_t b = 0; b < B; ++b) {
      const float* rzr = rz_p + (t * B + b) * 2 * H;
      float* dgir = dgi_p + (t * B + b) * 3 * H;
      float* dghr = dgh_p + (t * B + b) * 3 * H;
      for (int64_t j = 0; j < H; ++j) {
        const int64_t i = o + b * H + j;
        const float d = dh_p[b * H + j] + go_p[i];
        const float r = rzr[j], z = rzr[H + j], n = nn_p[i];
        // h' = n + z (h - n): dn = d (1 - z), dz = d (h - n); through tanh, sigmoid and r * hn
        const float dan = d * (1.f - z) * (1.f - n * n);
        const float dar = dan * hn_p[i] * r * (1.f - r);
        const float daz = d * (hp_p[i] - n) * z * (1.f - z);
        dgir[j] = dar; dgir[H + j] = daz; dgir[2 * H + j] = dan;
        dghr[j] = dar; dghr[H + j] = daz; dghr[2 * H + j] = dan * r;
        dh_p[b * H + j] = d * z;
      }
    }
    at::mm_out(dhp, dgh[t], w_hh);
    for (int64_t b = 0; b < B; ++b) {
      const float k = keep_p[t * B + b];
      for (int64_t j = 0; j < H; ++j) dh_p[b * H + j] = (dh_p[b * H + j] + dhp_p[b * H + j]) * k;
    }
  }
  auto flat = dgh.view({T * B, 3 * H});
  auto dw = at::mm(flat.t(), hprev.view({T * B, H}));
  auto db = flat.sum(0);
  return {dgi, dh, dw, db};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  // no Python object is touched inside: another Python thread (an overlapped rollout) runs meanwhile
  m.def("forward", &masked_gru_forward, "masked GRU forward", py::call_guard<py::gil_scoped_release>());
  m.def("backward", &masked_gru_backward, "masked GRU backward", py::call_guard<py::gil_scoped_release>());
}
