// The forward pass of an MLP chain (SB3's MlpPolicy: linear layers, each followed by tanh, ReLU or nothing) for
// every row of a batch, each task's rows under that task's weights, without autograd: the MAML family's sampling
// step. Built by sb3_meta/common/native.py (plain C ABI, no torch headers).
//
// Each layer is y = b + sum_k x_k W^T[k, :], with W^T [in, out] row-major: a row's non-zero inputs add their
// rows of W^T, so one-hot observations (Krazy World: 11 non-zeros in 183) cost their non-zeros only; the
// outputs go in blocks of 8 held in a vector register while the inputs are added. Per-task weights are [n_tasks, in, out] (task stride
// in * out), shared ones have stride 0; biases likewise ([n_tasks, out] or [out], or none).

#include <cstdint>
#include <cstring>
#include <vector>

#include "native_math.h"

namespace {

constexpr int kBlock = 8;  // outputs kept in one vector register while the inputs are added
using Block = sb3_meta::Floats8;
using sb3_meta::load8;

// y = b + sum over the inputs (index[j], value[j]) of value[j] * W^T[index[j], :]. Four blocks of outputs at a
// time, so that the four additions of an input are independent (the loop is not bound by one addition's latency).
void layer(int n_inputs, const int* __restrict__ index, const float* __restrict__ value, int n_out,
           const float* __restrict__ w_t, const float* __restrict__ bias, float* __restrict__ y) {
    int q0 = 0;
    for (; q0 + 4 * kBlock <= n_out; q0 += 4 * kBlock) {
        Block a0{}, a1{}, a2{}, a3{};
        if (bias != nullptr) {
            a0 = load8(bias + q0), a1 = load8(bias + q0 + kBlock);
            a2 = load8(bias + q0 + 2 * kBlock), a3 = load8(bias + q0 + 3 * kBlock);
        }
        for (int j = 0; j < n_inputs; ++j) {
            const float v = value[j];
            const float* w = w_t + static_cast<size_t>(index[j]) * n_out + q0;
            a0 += v * load8(w), a1 += v * load8(w + kBlock), a2 += v * load8(w + 2 * kBlock), a3 += v * load8(w + 3 * kBlock);
        }
        std::memcpy(y + q0, &a0, sizeof a0), std::memcpy(y + q0 + kBlock, &a1, sizeof a1);
        std::memcpy(y + q0 + 2 * kBlock, &a2, sizeof a2), std::memcpy(y + q0 + 3 * kBlock, &a3, sizeof a3);
    }
    for (; q0 + kBlock <= n_out; q0 += kBlock) {
        Block acc = bias != nullptr ? load8(bias + q0) : Block{};
        for (int j = 0; j < n_inputs; ++j) acc += value[j] * load8(w_t + static_cast<size_t>(index[j]) * n_out + q0);
        std::memcpy(y + q0, &acc, sizeof acc);
    }
    if (q0 < n_out) {  // fewer than a block of outputs left (an action head): one partial accumulator each
        float acc[kBlock];
        const int rest = n_out - q0;
        for (int q = 0; q < rest; ++q) acc[q] = bias != nullptr ? bias[q0 + q] : 0.0f;
        for (int j = 0; j < n_inputs; ++j) {
            const float v = value[j];
            const float* w = w_t + static_cast<size_t>(index[j]) * n_out + q0;
            for (int q = 0; q < rest; ++q) acc[q] += v * w[q];
        }
        for (int q = 0; q < rest; ++q) y[q0 + q] = acc[q];
    }
}

}  // namespace

extern "C" {

// x [n_tasks * batch, dims[0]] (task-major: row r belongs to task r / batch), out [n_tasks * batch,
// dims[n_layers]]. activations[l]: 0 none, 1 tanh, 2 ReLU after layer l.
void policy_mlp_forward(int n_tasks, int batch, int n_layers, const int* dims, const int* activations,
                        const float* const* weights_t, const int64_t* weight_strides, const float* const* biases,
                        const int64_t* bias_strides, const float* x, float* out) {
    int widest = 0;
    for (int l = 0; l <= n_layers; ++l) widest = dims[l] > widest ? dims[l] : widest;
    std::vector<float> buffers(2 * static_cast<size_t>(widest)), value(widest);
    std::vector<int> index(widest);
    for (int r = 0; r < n_tasks * batch; ++r) {
        const int task = r / batch;
        const float* h = x + static_cast<size_t>(r) * dims[0];
        for (int l = 0; l < n_layers; ++l) {
            const int n_in = dims[l], n_out = dims[l + 1];
            int n_nonzero = 0;
            if (l == 0) {  // the observation: its non-zeros only
                for (int k = 0; k < n_in; ++k) {
                    if (h[k] != 0.0f) {
                        index[n_nonzero] = k;
                        value[n_nonzero++] = h[k];
                    }
                }
            } else {  // hidden activations: all of them
                for (int k = 0; k < n_in; ++k) index[k] = k, value[k] = h[k];
                n_nonzero = n_in;
            }
            float* y = l == n_layers - 1 ? out + static_cast<size_t>(r) * n_out : buffers.data() + (l % 2) * widest;
            const float* b = biases[l] != nullptr ? biases[l] + task * bias_strides[l] : nullptr;
            layer(n_nonzero, index.data(), value.data(), n_out, weights_t[l] + task * weight_strides[l], b, y);
            sb3_meta::activate(activations[l], n_out, y);
            h = y;
        }
    }
}

}  // extern "C"
