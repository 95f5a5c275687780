//! Sets `cfg(tmf_avx512)` when the build targets x86_64 with the CPU features the
//! `int8::avx512` kernels use (`avx512f`, `avx512bw`, `avx512vnni`: Cascade Lake, Ice Lake,
//! Zen 4 and later), e.g. under `-C target-cpu=native` on such a machine, and in addition
//! `cfg(tmf_avx512_vbmi)` when `avx512vbmi` is enabled too (Ice Lake, Zen 4 and later: the
//! GELU table lookup, `vpermt2b`). `cfg(tmf_dispatch)` marks the x86_64 host builds that
//! select their kernels at run time (feature `dispatch`), and `cfg(tmf_avx512_kernels)` the
//! builds that compile `int8::avx512` at all: either of the two. One name per condition.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(tmf_avx512)");
    println!("cargo::rustc-check-cfg=cfg(tmf_avx512_vbmi)");
    println!("cargo::rustc-check-cfg=cfg(tmf_arm_dsp)");
    println!("cargo::rustc-check-cfg=cfg(tmf_dispatch)");
    println!("cargo::rustc-check-cfg=cfg(tmf_avx512_kernels)");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let has = |f: &str| features.split(',').any(|x| x == f);
    // Armv7E-M: every core of the `thumbv7em-*` targets has the DSP extension (`int8::dsp`);
    // rustc does not report the `dsp` feature in `CARGO_CFG_TARGET_FEATURE` on stable.
    if arch == "arm" && std::env::var("TARGET").unwrap_or_default().starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=tmf_arm_dsp");
    }
    // Run-time selection (`dispatch`) only where the build leaves something to select: an
    // x86_64 build that does not already enable AVX2 everywhere.
    if std::env::var_os("CARGO_FEATURE_DISPATCH").is_some() && arch == "x86_64" && !has("avx2") {
        println!("cargo::rustc-cfg=tmf_dispatch");
        println!("cargo::rustc-cfg=tmf_avx512_kernels");
    }
    if arch == "x86_64" && ["avx512f", "avx512bw", "avx512vnni"].iter().all(|f| has(f)) {
        println!("cargo::rustc-cfg=tmf_avx512");
        println!("cargo::rustc-cfg=tmf_avx512_kernels");
        if has("avx512vbmi") {
            println!("cargo::rustc-cfg=tmf_avx512_vbmi");
        }
    }
}
