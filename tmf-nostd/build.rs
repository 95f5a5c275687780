//! Sets `cfg(tmf_avx512)` when the build targets x86_64 with every CPU feature the
//! `int8::avx512` kernels use (`avx512f`, `avx512bw`, `avx512vnni`, `avx512vbmi`: Zen 4, Ice
//! Lake and later), e.g. under `-C target-cpu=native` on such a machine. One name for one
//! condition; no other build sees those kernels.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(tmf_avx512)");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let has = |f: &str| features.split(',').any(|x| x == f);
    if arch == "x86_64" && ["avx512f", "avx512bw", "avx512vnni", "avx512vbmi"].iter().all(|f| has(f)) {
        println!("cargo::rustc-cfg=tmf_avx512");
    }
}
