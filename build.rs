//! Build script of the workspace package (conformance tests and criterion benches).
//!
//! The int8 engine (`tmf_nostd::Int8Model`) is developed on another branch. The benches
//! should time it as soon as it is in the tree, without anyone having to remember to flip a
//! feature, so this script looks for it in the flight crate's public exports and sets
//! `cfg(tmf_int8)` when it is there. Once int8 is on every branch the probe can go and the
//! `cfg` arms become unconditional.

fn main() {
    let lib = concat!(env!("CARGO_MANIFEST_DIR"), "/tmf-nostd/src/lib.rs");
    println!("cargo::rerun-if-changed={lib}");
    println!("cargo::rustc-check-cfg=cfg(tmf_int8)");
    // An unreadable file means no int8 engine; the f32 benches still build.
    let exports = std::fs::read_to_string(lib).unwrap_or_default();
    if exports.contains("Int8Model") {
        println!("cargo::rustc-cfg=tmf_int8");
    }
}
