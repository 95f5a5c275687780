//! TMF-Net on a Cortex-M7: runs every golden case compiled into this image through
//! the flight crate, and the tracking filter's frozen stream, compares the output bits with the
//! frozen ones, reports instruction counts and peak stack over defmt, and exits qemu with success
//! only if every case and every filter step is bit-exact.
//!
//! Lines that `report.sh` parses (after defmt decoding) start with `tmf-fw:`; their fields are
//! `key=value` separated by spaces.
#![no_std]
#![no_main]

mod counter;
mod fixtures;
mod logger;
mod stack;
#[cfg(tmf_precision = "f32")]
mod track;

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use engine::{Engine, State};
use fixtures::{Case, CASES, WORDS};

/// The forward pass of one precision, chosen by build.rs (`tmf_precision`) from the variant.
/// Each engine provides `State` (its working memory, with a `const fn new`), `load` and
/// `infer` returning the output bits in the fixture's word order; the int8 path adds one
/// `#[cfg(tmf_precision = "int8")]` module of the same shape.
#[cfg(tmf_precision = "f32")]
mod engine {
    use crate::fixtures::{Case, BLOB, WORDS};
    use tmf_nostd::{Estimate, Frame, Model};

    pub type State = tmf_nostd::RunState;
    pub type Engine = Model<'static>;
    pub type Error = tmf_nostd::Error;

    /// Validate and bind the blob. Kept out of line so that its large temporary frame (the
    /// decoded tensor table and its copies, ~62 KiB) is released before inference instead of
    /// staying part of the caller's frame, as it would if inlined.
    #[inline(never)]
    pub fn load() -> Result<Engine, Error> {
        Model::new_checked(&BLOB.0)
    }

    /// One forward pass; the output bits, and the estimate for a mismatch report.
    pub fn infer(model: &Engine, state: &mut State, case: &Case) -> ([u32; WORDS], Estimate) {
        let estimate = model.infer(state, &Frame { visible: case.visible, thermal: case.thermal, range_m: case.range_m });
        (bits(&estimate), estimate)
    }

    /// Log what the model produced, for a case whose bits differ.
    pub fn explain(e: &Estimate) {
        defmt::error!("  raw heads {}, flags {}", e.raw, e.flags);
    }

    /// The output bits in the tier-2 order (`tmf-host/src/fixtures.rs::bits`): raw translation,
    /// raw rotation, raw pointing, t, q (w, x, y, z), Δq (w, x, y, z), pointing error, then the
    /// flags word (bit 0 range_used, 1 range_rejected, 2 translation, 3 rotation, 4 pointing).
    fn bits(e: &Estimate) -> [u32; WORDS] {
        let (r, t, q, p) = (&e.raw, &e.translation_m, &e.rotation, &e.pointing);
        let values = [
            r.translation[0],
            r.translation[1],
            r.translation[2],
            r.rotation[0],
            r.rotation[1],
            r.rotation[2],
            r.rotation[3],
            r.pointing[0],
            r.pointing[1],
            r.pointing[2],
            r.pointing[3],
            t.x,
            t.y,
            t.z,
            q.w,
            q.i,
            q.j,
            q.k,
            p.w,
            p.i,
            p.j,
            p.k,
            e.pointing_error_rad,
        ];
        let f = e.flags;
        let flags = u32::from(f.range_used)
            | u32::from(f.range_rejected) << 1
            | u32::from(f.translation_valid) << 2
            | u32::from(f.rotation_valid) << 3
            | u32::from(f.pointing_valid) << 4;
        let mut out = [0u32; WORDS];
        for (o, v) in out.iter_mut().zip(values.iter()) {
            *o = v.to_bits();
        }
        out[WORDS - 1] = flags;
        out
    }
}

/// The integer-only int8 forward pass (docs/int8-spec.md). Its output words are what tier 3
/// holds and `tests/int8_conformance.rs` compares: the 11 Q16 head outputs (from the run
/// state), the 11 raw-head f32 bit patterns, and the range_used flag.
#[cfg(all(tmf_precision = "int8", tmf_network = "full-frame"))]
mod engine {
    use crate::fixtures::{Case, BLOB, WORDS};
    use tmf_nostd::{Estimate, Frame, Int8Model};

    pub type State = tmf_nostd::Int8RunState;
    pub type Engine = Int8Model<'static>;
    pub type Error = tmf_nostd::Error;

    /// Validate and bind the blob (out of line, as for f32, so its frame is released before
    /// inference).
    #[inline(never)]
    pub fn load() -> Result<Engine, Error> {
        Int8Model::new_checked(&BLOB.0)
    }

    /// One forward pass; the output words, and the estimate for a mismatch report.
    pub fn infer(model: &Engine, state: &mut State, case: &Case) -> ([u32; WORDS], Estimate) {
        let estimate = model.infer(state, &Frame { visible: case.visible, thermal: case.thermal, range_m: case.range_m });
        let q16 = state.head_q16();
        let r = &estimate.raw;
        let mut out = [0u32; WORDS];
        for (o, q) in out.iter_mut().zip(q16.iter()) {
            *o = *q as u32;
        }
        let raw = r.translation.iter().chain(r.rotation.iter()).chain(r.pointing.iter());
        for (o, v) in out[q16.len()..].iter_mut().zip(raw) {
            *o = v.to_bits();
        }
        out[WORDS - 1] = u32::from(estimate.flags.range_used);
        (out, estimate)
    }

    /// Log what the model produced, for a case whose bits differ.
    pub fn explain(e: &Estimate) {
        defmt::error!("  raw heads {}, flags {}", e.raw, e.flags);
    }
}

/// The int8 crop pose network (docs/int8-spec.md §11) on its tier-3 crops: the 26 Q16 head
/// outputs (keypoints, tie-break), their raw f32 bit patterns, and the range_used flag, what
/// `tests/int8_crop_conformance.rs` compares. The pose solve runs too (on the golden cases'
/// window), so the instruction count is the whole network's, PnP included.
#[cfg(all(tmf_precision = "int8", tmf_network = "crop"))]
mod engine {
    use crate::fixtures::{Case, BLOB, WORDS};
    use tmf_nostd::crop::CropWindow;
    use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
    use tmf_nostd::{CropEstimate, Frame};

    pub type State = Int8CropRunState;
    pub type Engine = Int8CropModel<'static>;
    pub type Error = tmf_nostd::Error;

    /// Validate and bind the blob (out of line, as for the others).
    #[inline(never)]
    pub fn load() -> Result<Engine, Error> {
        Int8CropModel::new_checked(&BLOB.0)
    }

    /// One forward pass and pose solve; the output words, and the estimate for a mismatch report.
    pub fn infer(model: &Engine, state: &mut State, case: &Case) -> ([u32; WORDS], CropEstimate) {
        // The window the golden crops are decoded on (`tmf_host::fixtures::crop_golden_window`);
        // the head outputs do not depend on it.
        let frame = Frame { visible: case.visible, thermal: case.thermal, range_m: case.range_m };
        let estimate = model.infer(state, &frame, &CropWindow::from_centre(256.0, 256.0, 172.0));
        let q16 = state.head_q16();
        let r = &estimate.raw;
        let mut out = [0u32; WORDS];
        for (o, q) in out.iter_mut().zip(q16.iter()) {
            *o = *q as u32;
        }
        for (o, v) in out[q16.len()..].iter_mut().zip(r.keypoints.iter().chain(r.tie_break.iter())) {
            *o = v.to_bits();
        }
        out[WORDS - 1] = u32::from(estimate.flags.range_used);
        (out, estimate)
    }

    /// Log what the model produced, for a case whose bits differ.
    pub fn explain(e: &CropEstimate) {
        defmt::error!("  raw heads {}, flags {}", e.raw, e.flags);
    }
}

/// The int8 locate → crop → estimate pipeline on the image's one 512×512 sensor frame (tier 3
/// of the pipeline, what `tests/pipeline_reference.rs` compares): binning, the guarded locator,
/// the crop and the pose network with its solve. The output words: both networks' raw heads
/// (exact Q16 values as f32 bit patterns), the crop window, and both range_used flags.
#[cfg(all(tmf_precision = "int8", tmf_network = "pipeline"))]
mod engine {
    use crate::fixtures::{Case, BLOB, FRAME_THERMAL_LE, FRAME_VISIBLE, POSE_BLOB, WORDS};
    use tmf_nostd::crop::SENSOR_PIXELS;
    use tmf_nostd::pipeline::{Int8Pipeline, PipelineEstimate, SensorFrame};

    pub type State = tmf_nostd::pipeline::Int8PipelineState;
    pub type Engine = Int8Pipeline<'static>;
    pub type Error = tmf_nostd::Error;

    /// Validate and bind both blobs (out of line, as for the others).
    #[inline(never)]
    pub fn load() -> Result<Engine, Error> {
        Int8Pipeline::new_checked(&BLOB.0, &POSE_BLOB.0)
    }

    /// The frame's thermal counts, viewed in place (little-endian in flash, 16-byte aligned).
    fn thermal() -> Option<&'static [u16; SENSOR_PIXELS]> {
        bytemuck::try_cast_slice::<u8, u16>(&FRAME_THERMAL_LE.0).ok()?.try_into().ok()
    }

    /// One pipeline pass; the output words, and the estimate for a mismatch report. (A frame
    /// that cannot be viewed, which the build rules out, gives all-ones words: a mismatch.)
    pub fn infer(pipeline: &Engine, state: &mut State, case: &Case) -> ([u32; WORDS], Option<PipelineEstimate>) {
        let Some(thermal) = thermal() else { return ([u32::MAX; WORDS], None) };
        let frame = SensorFrame { visible: &FRAME_VISIBLE.0, thermal, range_m: case.range_m };
        let e = pipeline.infer(state, &frame);
        let (l, p) = (&e.locator.raw, &e.pose.raw);
        let raw = l.translation.iter().chain(l.rotation.iter()).chain(l.pointing.iter()).chain(p.keypoints.iter()).chain(p.tie_break.iter());
        let mut out = [0u32; WORDS];
        for (o, v) in out.iter_mut().zip(raw) {
            *o = v.to_bits();
        }
        let tail = [e.window.x0() as u32, e.window.y0() as u32, e.window.side(), u32::from(e.locator.flags.range_used), u32::from(e.pose.flags.range_used)];
        for (o, v) in out.iter_mut().skip(WORDS - tail.len()).zip(tail) {
            *o = v;
        }
        (out, Some(e))
    }

    /// Log what the pipeline produced, for a case whose bits differ.
    pub fn explain(e: &Option<PipelineEstimate>) {
        match e {
            Some(e) => defmt::error!("  locator {}, {}; pose {}, {}", e.locator.raw, e.locator.flags, e.pose.raw, e.pose.flags),
            None => defmt::error!("  the frame could not be viewed"),
        }
    }
}

#[cfg(not(any(tmf_precision = "f32", tmf_precision = "int8")))]
compile_error!("build.rs selects the precision (tmf_precision = \"f32\" or \"int8\")");

#[entry]
fn main() -> ! {
    // cortex-m-rt turns this into a `&'static mut` handed out once: the run state (f32 or
    // int8) lives in .bss, i.e. in DTCM (memory.x), not on the stack.
    static mut STATE: State = State::new();
    let ok = run(STATE);
    debug::exit(if ok { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    // Only reached if the debugger declines the exit request.
    loop {
        cortex_m::asm::wfi();
    }
}

fn run(state: &mut State) -> bool {
    counter::start();
    let calibration = counter::calibrate();
    let expected = 2 * u64::from(counter::CALIBRATION_ITERATIONS);
    // The loop is bracketed by a few instructions of timer reads: allow ±2 ticks.
    let calibrated = calibration.abs_diff(expected) <= 2 * counter::INSTRUCTIONS_PER_TICK;
    defmt::info!(
        "tmf-fw: start variant={=str} part={=usize}/{=usize} cases={=usize} fixture_cases={=usize} blob_bytes={=usize} run_state_bytes={=usize} calibration_expected={=u64} calibration_measured={=u64} icount={=bool}",
        fixtures::VARIANT,
        fixtures::PART,
        fixtures::PARTS,
        CASES.len(),
        fixtures::FIXTURE_CASES,
        fixtures::BLOB.0.len(),
        core::mem::size_of::<State>(),
        expected,
        calibration,
        calibrated
    );
    if !calibrated {
        defmt::warn!("the instruction counter is off: run qemu with `-icount shift=0` for instruction figures");
    }

    let model: Engine = match engine::load() {
        Ok(m) => m,
        Err(e) => {
            defmt::error!("tmf-fw: blob rejected: {}", e);
            return false;
        }
    };

    // Everything below this frame was used by the boot-time checks; measure inference alone.
    let boot_stack = stack::peak();
    stack::repaint();
    let mut exact = 0usize;
    for case in CASES.iter() {
        let t0 = counter::ticks();
        let (got, estimate) = engine::infer(&model, state, case);
        let t1 = counter::ticks();
        let ok = got == case.expected;
        exact += usize::from(ok);
        defmt::info!(
            "tmf-fw: case index={=usize} name={=str} bit_exact={=bool} instructions={=u64}",
            case.index,
            case.name,
            ok,
            counter::instructions(t0, t1)
        );
        if !ok {
            report_mismatch(case, &got);
            engine::explain(&estimate);
        }
    }

    // The CI checks that the panic-never mechanism really bites: with this feature the image
    // has a reachable panic, and the panic-never release link must fail.
    #[cfg(feature = "panic-probe")]
    if core::hint::black_box(exact) > CASES.len() {
        panic!("panic-probe");
    }

    // The tracking filter (f32 images: the int8 images keep the int8 network's own figures): the
    // frozen stream, bit for bit, the instructions of one step, and its own peak stack.
    let inference_stack = stack::peak();
    #[cfg(tmf_precision = "f32")]
    let (filter_ok, filter_stack) = {
        stack::repaint();
        let outcome = track::run();
        let filter_stack = stack::peak();
        match outcome {
            Some(t) => {
                defmt::info!(
                    "tmf-fw: track steps={=usize} bit_exact={=usize} instructions_min={=u64} instructions_max={=u64} instructions_mean={=u64} peak_stack_bytes={=usize}",
                    t.steps,
                    t.bit_exact,
                    t.min,
                    t.max,
                    t.mean,
                    filter_stack
                );
                (t.steps > 0 && t.bit_exact == t.steps, filter_stack)
            }
            None => (false, filter_stack),
        }
    };
    #[cfg(not(tmf_precision = "f32"))]
    let (filter_ok, filter_stack) = (true, 0usize);

    let all = exact == CASES.len() && filter_ok;
    defmt::info!(
        "tmf-fw: summary variant={=str} part={=usize}/{=usize} cases={=usize} bit_exact={=usize} peak_stack_bytes={=usize} peak_stack_inference_bytes={=usize} stack_reserved_bytes={=usize} pass={=bool}",
        fixtures::VARIANT,
        fixtures::PART,
        fixtures::PARTS,
        CASES.len(),
        exact,
        boot_stack.max(inference_stack).max(filter_stack),
        inference_stack,
        stack::reserved(),
        all
    );
    all
}

fn report_mismatch(case: &Case, got: &[u32; WORDS]) {
    defmt::error!("case {=str}: output bits differ from the fixture", case.name);
    for (i, (g, e)) in got.iter().zip(case.expected.iter()).enumerate() {
        if g != e {
            defmt::error!("  word {=usize}: expected {=u32:#010x}, got {=u32:#010x}", i, *e, *g);
        }
    }
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    // A fault must end the qemu run as a failure rather than hang it. No logging here: the
    // logger is not re-entrant and the fault may have hit inside a log call.
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Development builds: report the panic and fail the run.
#[cfg(not(feature = "panic-never"))]
#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    defmt::error!("tmf-fw: panic: {}", defmt::Display2Format(info));
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

// Release flight builds (`--features panic-never`): the `panic-never` crate's handler is an
// undefined symbol, so a panic path anywhere in the linked image is a link error.
#[cfg(feature = "panic-never")]
use panic_never as _;
