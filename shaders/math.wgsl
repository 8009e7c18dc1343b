// Portable float helpers (a library: no entry points, no bindings; `// #include "math.wgsl"`).
//
// WGSL's builtins are only loosely specified (Vulkan allows 2^-21 absolute error for log near 1,
// and tanh is "inherited" from exp, i.e. may overflow to NaN for large |x|). The few functions the
// kernels need beyond + − × ÷ are written here with explicit error bounds of a few ulp.

// 2·atanh(s) = ln((1 + s)/(1 − s)) for |s| <= 1/3: odd series to s^17 (truncation < 2e-9 relative).
fn m_two_atanh_small(s: f32) -> f32 {
    let z = s * s;
    var p = 1.0 / 17.0;
    p = p * z + 1.0 / 15.0;
    p = p * z + 1.0 / 13.0;
    p = p * z + 1.0 / 11.0;
    p = p * z + 1.0 / 9.0;
    p = p * z + 1.0 / 7.0;
    p = p * z + 1.0 / 5.0;
    p = p * z + 1.0 / 3.0;
    return 2.0 * (s + s * z * p);
}

// ln(1 + y) for y in [0, 1] (softplus' argument range): 2·atanh(y / (2 + y)), no cancellation.
fn m_log1p_unit(y: f32) -> f32 {
    return m_two_atanh_small(y / (2.0 + y));
}

// softplus(x) = max(x, 0) + ln(1 + exp(−|x|)), as the CPU backend writes it.
fn m_softplus(x: f32) -> f32 {
    return max(x, 0.0) + m_log1p_unit(m_exp(-abs(x)));
}

// tanh: Cephes tanhf polynomial for |x| < 0.625, (1 − t)/(1 + t), t = exp(−2|x|), beyond
// (exact 1 for |x| > 9, where tanh rounds to 1 in f32 anyway).
fn m_tanh(x: f32) -> f32 {
    let ax = abs(x);
    if (ax < 0.625) {
        let z = x * x;
        let p = (((-5.70498872745e-3 * z + 2.06390887954e-2) * z - 5.37397155531e-2) * z
            + 1.33314422036e-1) * z - 3.33332819422e-1;
        return x + x * z * p;
    }
    var r = 1.0;
    if (ax <= 9.0) {
        let t = m_exp(-2.0 * ax);
        r = (1.0 - t) / (1.0 + t);
    }
    return select(r, -r, x < 0.0);
}

// exp: Cephes expf (Cody-Waite reduction by ln 2, degree-6 polynomial, ~1 ulp); 0 below −103.9,
// overflowing to +inf through ldexp above 88.72.
fn m_exp(x: f32) -> f32 {
    if (x < -103.97208) {
        return 0.0;
    }
    let k = floor(x * 1.44269504088896341 + 0.5);
    let r = (x - k * 0.693359375) - k * -2.12194440e-4;
    let z = r * r;
    let y = (((((1.9875691500e-4 * r + 1.3981999507e-3) * r + 8.3334519073e-3) * r
        + 4.1665795894e-2) * r + 1.6666665459e-1) * r + 5.0000001201e-1) * z + r + 1.0;
    // ldexp in two halves so that 2^k never overflows or underflows by itself.
    let ki = i32(k);
    let k1 = ki / 2;
    return ldexp(ldexp(y, k1), ki - k1);
}
