// Float activations shared by the compiled kernels (sb3_meta/common/native.py builds them): written so that
// the compiler vectorises the loops that call them (with -fno-trapping-math), accurate to a few float ulps.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

namespace sb3_meta {

// exp(x) in float: Cody-Waite reduction by ln 2 and a degree-6 polynomial on [-ln2/2, ln2/2] (max relative
// error about 2e-7), written so that the compiler vectorises the loops that call it.
inline float exp_approx(float x) {
    x = x < -87.0f ? -87.0f : (x > 88.0f ? 88.0f : x);
    const float n = std::floor(x * 1.44269504088896341f + 0.5f);
    float r = x - n * 0.693145751953125f;
    r = r - n * 1.428606765330187045e-06f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * (r * r) + r + 1.0f;
    int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
    float scale;
    std::memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

inline float sigmoid(float x) { return 1.0f / (1.0f + exp_approx(-x)); }

// tanh(x) in float: a rational minimax approximation, odd degree 13 over even degree 6 in x on [-7.9053, 7.9053]
// (Eigen's coefficients for its vectorised float tanh; beyond that range tanh is 1 in float). Measured against
// float64 tanh: at most 4.6 float ulps from the exact value (torch's tanh: 0.5), and no cancellation near 0,
// where it returns x below |x| < 4e-4 (tanh(x) = x within half an ulp there).
inline float tanh_approx(float x) {
    const float clamp = 7.90531110763549805f;
    const float c = x < -clamp ? -clamp : (x > clamp ? clamp : x);
    const float c2 = c * c;
    float p = -2.76076847742355e-16f;
    p = p * c2 + 2.00018790482477e-13f;
    p = p * c2 - 8.60467152213735e-11f;
    p = p * c2 + 5.12229709037114e-08f;
    p = p * c2 + 1.48572235717979e-05f;
    p = p * c2 + 6.37261928875436e-04f;
    p = p * c2 + 4.89352455891786e-03f;
    float q = 1.19825839466702e-06f;
    q = q * c2 + 1.18534705686654e-04f;
    q = q * c2 + 2.26843463243900e-03f;
    q = q * c2 + 4.89352518554385e-03f;
    return std::fabs(x) < 4e-4f ? x : c * p / q;
}

// The activation after a linear layer, in place on n floats, by the code the Python side passes
// (sb3_meta/common/native.py, ACTIVATIONS): 0 none, 1 tanh, 2 ReLU.
inline void activate(int kind, int64_t n, float* __restrict__ y) {
    if (kind == 1) {
        for (int64_t q = 0; q < n; ++q) y[q] = tanh_approx(y[q]);
    } else if (kind == 2) {
        for (int64_t q = 0; q < n; ++q) y[q] = y[q] > 0.0f ? y[q] : 0.0f;
    }
}

// Eight floats in one vector (GCC's and Clang's vector extension: AVX's registers here, whatever SIMD the target
// has), and its unaligned load.
typedef float Floats8 __attribute__((vector_size(8 * sizeof(float))));

constexpr int kLanes = 8;  // the floats of one Floats8

inline Floats8 load8(const float* p) {
    Floats8 v;
    std::memcpy(&v, p, sizeof v);
    return v;
}

// The non-zeros of x [n]: their positions into index and values into value (each with room for n), without a
// branch per input; returns how many there are.
inline int gather_nonzeros(int n, const float* __restrict__ x, int* __restrict__ index, float* __restrict__ value) {
    int count = 0;
    for (int k = 0; k < n; ++k) {
        index[count] = k;
        value[count] = x[k];
        count += x[k] != 0.0f;
    }
    return count;
}

// y [n_out] = bias (zeros if null) + sum over the inputs (index[j], value[j]) of value[j] * w_t[index[j], :], w_t
// [in, n_out] row-major: a linear layer on the non-zero inputs only (both kernels' sparse input products), each
// output summed in the order of the inputs. Four vectors of outputs at a time, so that the four additions of an
// input are independent (the loop is not bound by one addition's latency).
inline void sparse_affine(int n_inputs, const int* __restrict__ index, const float* __restrict__ value, int n_out,
                          const float* __restrict__ w_t, const float* __restrict__ bias, float* __restrict__ y) {
    int q0 = 0;
    for (; q0 + 4 * kLanes <= n_out; q0 += 4 * kLanes) {
        Floats8 a0{}, a1{}, a2{}, a3{};
        if (bias != nullptr) {
            a0 = load8(bias + q0), a1 = load8(bias + q0 + kLanes);
            a2 = load8(bias + q0 + 2 * kLanes), a3 = load8(bias + q0 + 3 * kLanes);
        }
        for (int j = 0; j < n_inputs; ++j) {
            const float v = value[j];
            const float* w = w_t + static_cast<size_t>(index[j]) * n_out + q0;
            a0 += v * load8(w), a1 += v * load8(w + kLanes);
            a2 += v * load8(w + 2 * kLanes), a3 += v * load8(w + 3 * kLanes);
        }
        std::memcpy(y + q0, &a0, sizeof a0), std::memcpy(y + q0 + 8, &a1, sizeof a1);
        std::memcpy(y + q0 + 2 * kLanes, &a2, sizeof a2), std::memcpy(y + q0 + 3 * kLanes, &a3, sizeof a3);
    }
    for (; q0 + kLanes <= n_out; q0 += kLanes) {
        Floats8 acc = bias != nullptr ? load8(bias + q0) : Floats8{};
        for (int j = 0; j < n_inputs; ++j) acc += value[j] * load8(w_t + static_cast<size_t>(index[j]) * n_out + q0);
        std::memcpy(y + q0, &acc, sizeof acc);
    }
    if (q0 < n_out) {  // fewer than a block of outputs left (an action head): one partial accumulator each
        float acc[kLanes];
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

}  // namespace sb3_meta
