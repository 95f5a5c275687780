//! Sets `cfg(tmf_int8)` when the flight crate in this tree exports the int8 engine, so the
//! harness gains its `crate-int8` engine as soon as int8 is merged (same probe as the
//! workspace's build.rs; see there for why).

fn main() {
    let lib = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tmf-nostd/src/lib.rs");
    println!("cargo::rerun-if-changed={lib}");
    println!("cargo::rustc-check-cfg=cfg(tmf_int8)");
    if std::fs::read_to_string(lib).unwrap_or_default().contains("Int8Model") {
        println!("cargo::rustc-cfg=tmf_int8");
    }
}
