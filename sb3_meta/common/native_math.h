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

inline float tanh_approx(float x) {
    // tanh(x) = 1 - 2 / (1 + exp(2x)); below |x| < 2^-7 the odd Taylor series to x^5 is exact in float
    const float big = 1.0f - 2.0f / (1.0f + exp_approx(2.0f * x));
    const float x2 = x * x;
    const float small = x * (1.0f + x2 * (-0.333333333f + x2 * 0.133333333f));
    return std::fabs(x) < 0.0078125f ? small : big;
}

}  // namespace sb3_meta
