//! CPU floating-point settings of the calling thread (the one piece of `unsafe` that is not
//! MuJoCo's: tch 0.10 does not expose libtorch's `set_flush_denormal`).

/// Flushes subnormal floats to zero on the calling thread: sets the FTZ (flush to zero,
/// bit 15) and DAZ (denormals are zero, bit 6) bits of x86-64's MXCSR, which is what
/// libtorch's `torch.set_flush_denormal(True)` does. Covers SSE and AVX arithmetic, so
/// libtorch's kernels and ours. Threads created afterwards by this thread inherit the
/// setting (Linux copies the floating-point environment into a new thread); threads that
/// already exist do not, so call it on every thread that trains, before its pool starts.
///
/// Returns whether both bits are now set; `false` on other architectures, where nothing
/// changes.
pub fn flush_denormals() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` stores the 4-byte MXCSR into `csr`, a live, aligned, writable
        // local; `ldmxcsr` loads it back with only FTZ and DAZ added, both defined bits on
        // every x86-64 CPU (DAZ is reported by MXCSR_MASK on all of them), so it cannot
        // fault. Neither touches the stack or other memory. The change affects only the
        // values of subnormal float results (flushed to zero) on this thread, never memory
        // safety; nothing in causil relies on subnormal results.
        unsafe {
            std::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32,
                options(nostack, preserves_flags));
            csr |= FTZ | DAZ;
            std::arch::asm!("ldmxcsr [{p}]", p = in(reg) &csr as *const u32,
                options(nostack, preserves_flags, readonly));
            csr = 0;
            std::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32,
                options(nostack, preserves_flags));
        }
        csr & (FTZ | DAZ) == FTZ | DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use std::hint::black_box;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn flushing_turns_subnormal_results_and_inputs_into_zero() {
        // Run on a fresh thread so the test harness's thread keeps its settings.
        std::thread::spawn(|| {
            let tiny = black_box(f32::MIN_POSITIVE);
            let sub = black_box(1e-40_f32);
            assert!(
                sub > 0.0 && !sub.is_normal(),
                "1e-40 is subnormal before flushing"
            );
            assert!(
                black_box(tiny * 0.5) > 0.0,
                "gradual underflow before flushing"
            );
            assert!(super::flush_denormals());
            assert_eq!(
                black_box(tiny * 0.5),
                0.0,
                "FTZ: subnormal results become 0"
            );
            assert_eq!(black_box(sub * 1.0), 0.0, "DAZ: subnormal inputs read as 0");
            assert_eq!(
                black_box(tiny * 2.0),
                f32::MIN_POSITIVE * 2.0,
                "normals unchanged"
            );
        })
        .join()
        .expect("flush thread");
    }
}
