// The forward pass of an MLP chain (SB3's MlpPolicy: linear layers, each followed by tanh, ReLU or nothing) for
// every row of a batch, each task's rows under that task's weights, without autograd: the MAML family's sampling
// step. Built by sb3_meta/common/native.py (plain C ABI, no torch headers).
//
// Each layer is y = b + sum_k x_k W^T[k, :], with W^T [in, out] row-major: a row's non-zero inputs add their
// rows of W^T (sb3_meta::sparse_affine), so one-hot observations (Krazy World: 11 non-zeros in 183) cost their
// non-zeros only. Per-task weights are [n_tasks, in, out] (task stride in * out), shared ones have stride 0;
// biases likewise ([n_tasks, out] or [out], or none).

#include <cstdint>
#include <vector>

#include "native_math.h"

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
            int n_nonzero = n_in;
            if (l == 0) {  // the observation: its non-zeros only
                n_nonzero = sb3_meta::gather_nonzeros(n_in, h, index.data(), value.data());
            } else {  // hidden activations: all of them
                for (int k = 0; k < n_in; ++k) index[k] = k, value[k] = h[k];
            }
            float* y = l == n_layers - 1 ? out + static_cast<size_t>(r) * n_out : buffers.data() + (l % 2) * widest;
            const float* w_t = weights_t[l] + task * weight_strides[l];
            const float* b = biases[l] != nullptr ? biases[l] + task * bias_strides[l] : nullptr;
            sb3_meta::sparse_affine(n_nonzero, index.data(), value.data(), n_out, w_t, b, y);
            sb3_meta::activate(activations[l], n_out, y);
            h = y;
        }
    }
}

}  // extern "C"
