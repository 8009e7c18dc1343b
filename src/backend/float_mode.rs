//! The CPU backend's arithmetic mode: f32 denormals flushed to zero.
//!
//! On x86-64 an operation with a denormal operand or result takes a microcode assist (~100×
//! the cost of a normal one), and denormals do appear in training: Adam's second moment of a
//! weight whose gradient has gone to zero decays by β₂ = 0.999 per step and spends ~16k steps in
//! the denormal range. XLA's CPU backend (the JAX anchor) computes with denormals flushed too.
//! [`Flush`] sets MXCSR's FTZ (results) and DAZ (operands) bits for a scope and restores the
//! previous mode after it; the partner thread adopts the caller's mode for every job it runs, so
//! a split op computes in one mode whoever runs which half. Elsewhere (other architectures) the
//! mode is the platform's default and these are no-ops.

/// MXCSR bits: flush-to-zero (bit 15) and denormals-are-zero (bit 6).
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

/// The calling thread's float mode word (MXCSR on x86-64; 0 elsewhere).
#[inline]
pub fn get() -> u32 {
    #[cfg(target_arch = "x86_64")]
    {
        let mut x = 0u32;
        // SAFETY: stmxcsr writes the 4-byte MXCSR to the given address, which is `x`.
        unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut x, options(nostack, preserves_flags)) };
        x
    }
    #[cfg(not(target_arch = "x86_64"))]
    0
}

/// Sets the calling thread's float mode word (as returned by [`get`]).
#[inline]
pub fn set(x: u32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: ldmxcsr loads MXCSR from `x`, a value read by stmxcsr (plus FTZ/DAZ); no reserved
    // bit is set, so it cannot fault.
    unsafe {
        std::arch::asm!("ldmxcsr [{}]", in(reg) &x, options(nostack, preserves_flags))
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// Denormals flushed to zero on this thread until dropped (then the previous mode returns).
pub struct Flush(u32);

impl Flush {
    pub fn on() -> Self {
        let old = get();
        #[cfg(target_arch = "x86_64")]
        set(old | FTZ_DAZ);
        Self(old)
    }
}

impl Drop for Flush {
    fn drop(&mut self) {
        set(self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flush_zeroes_denormals_for_the_scope_only() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let half = std::hint::black_box(0.5f32);
        assert!((tiny * half).is_subnormal(), "without the mode a denormal result survives");
        {
            let _f = Flush::on();
            let r = std::hint::black_box(tiny) * std::hint::black_box(half);
            #[cfg(target_arch = "x86_64")]
            assert_eq!(r, 0.0, "FTZ: a denormal result is flushed");
            let d = std::hint::black_box(f32::from_bits(1)); // the smallest denormal
            let s = std::hint::black_box(d) * std::hint::black_box(2.0f32);
            #[cfg(target_arch = "x86_64")]
            assert_eq!(s, 0.0, "DAZ: a denormal operand reads as zero");
            let _ = (r, s);
        }
        assert!((std::hint::black_box(tiny) * std::hint::black_box(half)).is_subnormal(), "the mode is restored");
    }
}
