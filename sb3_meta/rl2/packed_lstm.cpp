// A one-layer LSTM's forward and backward over packed sequences, for RL2's padding-free training pass.
//
// Built by sb3_meta/rl2/native_lstm.py with the system C++ compiler (plain C ABI, no torch headers); the
// matrix products call the BLAS `sgemm_` that torch's own library exports. Layout (see SequenceLayout):
// sequences sorted by length, longest first; step t runs on the first alive[t] of them, and the rows of all
// steps are stored time-major, step after step ("packed" positions: off[t] + j for sequence j at step t).
// rows[p] is the minibatch row of packed position p. Gates are in torch's order: input, forget, cell, output.
//
// What makes it faster than oneDNN's kernel here: the input projection skips the zeros of sparse
// observations (Krazy World's have 11 non-zeros in 189), the gradient of the input (not needed) is never
// formed, and no step runs padding.

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "native_math.h"

extern "C" void sgemm_(const char* transa, const char* transb, const int* m, const int* n, const int* k,
                       const float* alpha, const float* a, const int* lda, const float* b, const int* ldb,
                       const float* beta, float* c, const int* ldc);

namespace {

using sb3_meta::sigmoid;
using sb3_meta::tanh_approx;

// Row-major C[M, N] = alpha * op(A) op(B) + beta * C, through column-major sgemm on the transposes.
void gemm(bool trans_a, bool trans_b, int m, int n, int k, float alpha, const float* a, int lda, const float* b,
          int ldb, float beta, float* c, int ldc) {
    if (m <= 0 || n <= 0) return;
    if (k <= 0) {
        for (int i = 0; i < m; ++i)
            for (int j = 0; j < n; ++j) c[i * ldc + j] = beta == 0.0f ? 0.0f : beta * c[i * ldc + j];
        return;
    }
    const char ta = trans_a ? 'T' : 'N', tb = trans_b ? 'T' : 'N';
    sgemm_(&tb, &ta, &n, &m, &k, &alpha, b, &ldb, a, &lda, &beta, c, &ldc);
}

// One row of one step: z [4H] holds the pre-activations without bias on entry and the gate activations
// (i, f, g, o) on exit; the new cell state, its tanh and the output go to c, tc, h and out.
void cell_forward(int H, float* __restrict__ z, const float* __restrict__ bias, const float* __restrict__ c_prev,
                  float* __restrict__ c, float* __restrict__ tc, float* __restrict__ h, float* __restrict__ out) {
#pragma GCC ivdep
    for (int k = 0; k < H; ++k) {
        const float i = sigmoid(z[k] + bias[k]), f = sigmoid(z[H + k] + bias[H + k]);
        const float g = tanh_approx(z[2 * H + k] + bias[2 * H + k]), o = sigmoid(z[3 * H + k] + bias[3 * H + k]);
        z[k] = i;
        z[H + k] = f;
        z[2 * H + k] = g;
        z[3 * H + k] = o;
        const float cn = f * c_prev[k] + i * g;
        const float tcn = tanh_approx(cn);
        c[k] = cn;
        tc[k] = tcn;
        h[k] = o * tcn;
        out[k] = o * tcn;
    }
}

// Its backward: from the output's gradient (grad_out plus the next step's, carry_h) and the cell state's
// (carry_c, replaced by the previous step's), the pre-activations' gradient dz [4H].
void cell_backward(int H, const float* __restrict__ z, const float* __restrict__ tc, const float* __restrict__ c_prev,
                   const float* __restrict__ grad_out, const float* __restrict__ carry_h, float* __restrict__ carry_c,
                   float* __restrict__ dz) {
#pragma GCC ivdep
    for (int k = 0; k < H; ++k) {
        const float i = z[k], f = z[H + k], g = z[2 * H + k], o = z[3 * H + k];
        const float dh = grad_out[k] + carry_h[k];
        const float dc = carry_c[k] + dh * o * (1.0f - tc[k] * tc[k]);
        dz[k] = dc * g * i * (1.0f - i);
        dz[H + k] = dc * c_prev[k] * f * (1.0f - f);
        dz[2 * H + k] = dc * i * (1.0f - g * g);
        dz[3 * H + k] = dh * tc[k] * o * (1.0f - o);
        carry_c[k] = dc * f;
    }
}

// Whether x [n_rows, in] is dense enough (over a quarter non-zero) for matrix products to beat skipping zeros.
bool is_dense(int64_t n_values, const float* x) {
    int64_t nonzero = 0;
    for (int64_t q = 0; q < n_values; ++q) nonzero += x[q] != 0.0f;
    return nonzero * 4 > n_values;
}

// The rows of x in packed order (row p is x[rows[p]]), for the matrix products of a dense input.
std::vector<float> packed_rows(int n_rows, int in_dim, const int64_t* rows, const float* x) {
    std::vector<float> xp(static_cast<size_t>(n_rows) * in_dim);
    for (int p = 0; p < n_rows; ++p)
        std::memcpy(&xp[static_cast<size_t>(p) * in_dim], x + rows[p] * in_dim, sizeof(float) * in_dim);
    return xp;
}

// Z[p] = W_ih x[rows[p]] for every packed position p, skipping the zeros of x (w_t: W_ih transposed,
// [in, 4H]: sb3_meta::sparse_affine, outputs held in registers while the non-zero inputs' weight rows are added,
// so Z is written once) or, when x is dense, one matrix product over the gathered rows.
void project(int n_rows, int in_dim, int g4, const int64_t* rows, const float* x, const float* w_ih,
             const float* w_t, bool dense, float* z) {
    if (dense) {
        const std::vector<float> xp = packed_rows(n_rows, in_dim, rows, x);
        gemm(false, true, n_rows, g4, in_dim, 1.0f, xp.data(), in_dim, w_ih, in_dim, 0.0f, z, g4);
        return;
    }
    std::vector<int> index(in_dim);
    std::vector<float> value(in_dim);
    for (int p = 0; p < n_rows; ++p) {
        float* zp = z + static_cast<size_t>(p) * g4;
        const float* xr = x + rows[p] * in_dim;
        const int count = sb3_meta::gather_nonzeros(in_dim, xr, index.data(), value.data());
        sb3_meta::sparse_affine(count, index.data(), value.data(), g4, w_t, nullptr, zp);
    }
}

}  // namespace

extern "C" {

// Forward. w_ih_t is W_ih transposed, [in, 4H] (the sparse projection reads it). acts [n_rows, 4H] receives
// the gate activations (i, f, g, o after their nonlinearities); cs, tcs, hs [n_rows, H] the cell states, their
// tanh and the outputs, packed; out [n_rows, H] the outputs in minibatch row order. bias [4H] is b_ih + b_hh
// (zeros for an LSTM without biases). *dense receives whether the input was treated as dense (the backward takes
// it).
void packed_lstm_forward(int n_rows, int in_dim, int hidden, int n_steps, const int64_t* alive, const int64_t* rows,
                         const float* x, const float* h0, const float* c0, const float* w_ih, const float* w_ih_t,
                         const float* w_hh, const float* bias, int* dense_out, float* acts, float* cs, float* tcs,
                         float* hs, float* out) {
    const int H = hidden, g4 = 4 * hidden;
    const bool dense = is_dense(static_cast<int64_t>(n_rows) * in_dim, x);
    *dense_out = dense ? 1 : 0;
    project(n_rows, in_dim, g4, rows, x, w_ih, w_ih_t, dense, acts);
    int64_t off = 0, off_prev = 0;
    for (int t = 0; t < n_steps; ++t) {
        const int a = static_cast<int>(alive[t]);
        float* z = acts + off * g4;
        const float* h_prev = t == 0 ? h0 : hs + off_prev * H;
        const float* c_prev = t == 0 ? c0 : cs + off_prev * H;
        gemm(false, true, a, g4, H, 1.0f, h_prev, H, w_hh, H, 1.0f, z, g4);
        for (int j = 0; j < a; ++j) {
            float* zj = z + static_cast<size_t>(j) * g4;
            cell_forward(H, zj, bias, c_prev + static_cast<size_t>(j) * H, cs + (off + j) * H, tcs + (off + j) * H,
                         hs + (off + j) * H, out + rows[off + j] * H);
        }
        off_prev = off;
        off += a;
    }
}

// Backward from grad_out [n_rows, H] (minibatch row order) to the weights: dw_ih [4H, in], dw_hh [4H, H],
// db [4H] (the gradient of b_ih and of b_hh alike), all overwritten. dz [n_rows, 4H] is workspace. The
// initial states and the input get no gradient.
void packed_lstm_backward(int n_rows, int in_dim, int hidden, int n_steps, int n_seq, const int64_t* alive,
                          const int64_t* rows, const float* x, const float* h0, const float* c0, const float* w_hh,
                          const float* acts, const float* cs, const float* tcs, const float* hs,
                          const float* grad_out, int dense, float* dz, float* dw_ih, float* dw_hh, float* db) {
    const int H = hidden, g4 = 4 * hidden;
    std::vector<int64_t> offsets(n_steps + 1, 0);
    for (int t = 0; t < n_steps; ++t) offsets[t + 1] = offsets[t] + alive[t];
    std::vector<float> carry_h(static_cast<size_t>(n_seq) * H, 0.0f), carry_c(static_cast<size_t>(n_seq) * H, 0.0f);
    std::vector<float> h_prevs(static_cast<size_t>(n_rows) * H);  // each packed row's previous output
    for (int t = n_steps - 1; t >= 0; --t) {
        const int a = static_cast<int>(alive[t]);
        const int64_t off = offsets[t];
        const float* c_prev = t == 0 ? c0 : cs + offsets[t - 1] * H;
        const float* h_prev = t == 0 ? h0 : hs + offsets[t - 1] * H;
        for (int j = 0; j < a; ++j) {
            cell_backward(H, acts + (off + j) * g4, tcs + (off + j) * H, c_prev + static_cast<size_t>(j) * H,
                          grad_out + rows[off + j] * H, carry_h.data() + static_cast<size_t>(j) * H,
                          carry_c.data() + static_cast<size_t>(j) * H, dz + (off + j) * g4);
        }
        const float* dz_t = dz + off * g4;
        gemm(false, false, a, H, g4, 1.0f, dz_t, g4, w_hh, H, 0.0f, carry_h.data(), H);  // dh of step t - 1
        std::memcpy(h_prevs.data() + off * H, h_prev, sizeof(float) * a * H);
    }
    // dW_hh = sum over the steps of dz_t^T h_{t-1}, as one product over all rows: a product per step would read
    // and write all of dW_hh at every step (1 MB at H = 256, more than this CPU's L2 holds)
    gemm(true, false, g4, H, n_rows, 1.0f, dz, g4, h_prevs.data(), H, 0.0f, dw_hh, H);
    std::memset(db, 0, sizeof(float) * g4);
    for (int p = 0; p < n_rows; ++p) {
        const float* dzp = dz + static_cast<size_t>(p) * g4;
        for (int q = 0; q < g4; ++q) db[q] += dzp[q];
    }
    if (dense) {
        const std::vector<float> xp = packed_rows(n_rows, in_dim, rows, x);
        gemm(true, false, g4, in_dim, n_rows, 1.0f, dz, g4, xp.data(), in_dim, 0.0f, dw_ih, in_dim);
        return;
    }
    std::vector<float> dw_t(static_cast<size_t>(in_dim) * g4, 0.0f);
    for (int p = 0; p < n_rows; ++p) {
        const float* xr = x + rows[p] * in_dim;
        const float* dzp = dz + static_cast<size_t>(p) * g4;
        for (int k = 0; k < in_dim; ++k) {
            const float v = xr[k];
            if (v == 0.0f) continue;
            float* w = dw_t.data() + static_cast<size_t>(k) * g4;
            for (int q = 0; q < g4; ++q) w[q] += v * dzp[q];
        }
    }
    for (int q = 0; q < g4; ++q)
        for (int k = 0; k < in_dim; ++k) dw_ih[static_cast<size_t>(q) * in_dim + k] = dw_t[static_cast<size_t>(k) * g4 + q];
}

// One collection step of an LSTM policy whose actor reads the LSTM's output and whose critic reads it too
// (critic_input 0: RL²'s shared-LSTM critic) or the input x (1: a critic without memory): the LSTM update,
// then each head's layers. The states h0, c0 [n, H] are first multiplied by keep [n] (episode starts) unless
// keep is null. The new states go to h, c [n, H]; acts [n, 4H], tcs [n, H] and hs [n, H] are workspace.
// Head b (0: actor, 1: critic) has n_layers[b] layers, listed actor first; dims holds, per head, its input
// width and then each layer's output width. Each layer has a weight [out, in] (row-major, nn.Linear's), a
// bias [out] or null, and an activation (0 none, 1 tanh, 2 relu). The heads' outputs go to out[0] [n, last
// actor width] and out[1] [n, last critic width]; work [2, n, widest] is workspace.
void policy_step(int n, int in_dim, int hidden, const float* x, const float* h0, const float* c0, const float* keep,
                 const float* w_ih, const float* w_ih_t, const float* w_hh, const float* bias, float* h, float* c,
                 float* acts, float* tcs, float* hs, const int* n_layers, const int* dims, const float* const* weights,
                 const float* const* biases, const int* activations, float* const* out, float* work, int widest,
                 int critic_input) {
    const int H = hidden;
    std::vector<int64_t> rows(n);
    for (int j = 0; j < n; ++j) rows[j] = j;
    const int64_t alive = n;
    std::vector<float> kept;
    if (keep != nullptr) {
        kept.resize(static_cast<size_t>(2) * n * H);
        for (int j = 0; j < n; ++j)
            for (int k = 0; k < H; ++k) {
                kept[static_cast<size_t>(j) * H + k] = keep[j] * h0[static_cast<size_t>(j) * H + k];
                kept[static_cast<size_t>(n + j) * H + k] = keep[j] * c0[static_cast<size_t>(j) * H + k];
            }
        h0 = kept.data();
        c0 = kept.data() + static_cast<size_t>(n) * H;
    }
    int dense = 0;
    packed_lstm_forward(n, in_dim, H, 1, &alive, rows.data(), x, h0, c0, w_ih, w_ih_t, w_hh, bias, &dense, acts, c,
                        tcs, hs, h);
    int layer = 0, dim = 0;
    for (int b = 0; b < 2; ++b) {
        const bool from_x = b == 1 && critic_input == 1;
        const float* input = from_x ? x : h;
        int in = from_x ? in_dim : H;
        ++dim;  // dims[dim - 1] is the head's input width
        for (int l = 0; l < n_layers[b]; ++l, ++layer, ++dim) {
            const int width = dims[dim];
            float* y = l + 1 == n_layers[b] ? out[b] : work + static_cast<size_t>(l % 2) * n * widest;
            const float* bl = biases[layer];
            for (int j = 0; j < n; ++j) {
                float* yj = y + static_cast<size_t>(j) * width;
                if (bl != nullptr) std::memcpy(yj, bl, sizeof(float) * width);
                else std::memset(yj, 0, sizeof(float) * width);
            }
            gemm(false, true, n, width, in, 1.0f, input, in, weights[layer], in, 1.0f, y, width);
            sb3_meta::activate(activations[layer], static_cast<int64_t>(n) * width, y);
            input = y;
            in = width;
        }
    }
}

// y = tanh(x), elementwise, n floats (RL²'s heads: torch's tanh takes 3.5 times its sigmoid on this CPU).
void tanh_forward(int64_t n, const float* __restrict__ x, float* __restrict__ y) {
    for (int64_t i = 0; i < n; ++i) y[i] = sb3_meta::tanh_approx(x[i]);
}

}  // extern "C"
