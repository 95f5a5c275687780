//! SEU scrubbing: verify the blob's memory a bounded block per call, in flight.
//!
//! A [`Scrubber`] is made once from a fully validated blob and keeps only reference values
//! (a few words). Each [`Scrubber::step`] then re-reads one block of the blob's live memory,
//! in a fixed cycle of `tensors + 2` steps: step 0 the header region `[0, data_offset)`
//! against the CRC taken at creation; steps `1..=n` tensor `k = step − 1` against its table
//! CRC, plus the alignment padding after it, which must be zero; step `n + 1` the trailer word
//! against its value at creation. The steps cover every byte of the blob, so every
//! single-bit flip is found within one cycle (CRC-32 detects every 1-bit error; padding and
//! trailer are compared exactly).
//!
//! Worst case per step: the CRC of the largest block — for TMF-Net-S the 64 KiB MLP weights
//! (`layers.*.mlp.fc{1,2}.w`, 16 384 f32), or the header region (~10 KiB) — plus decoding at
//! most `MAX_TENSORS` table entries to reach the tensor. Nothing is allocated; no step panics.

use crate::blob::{Blob, Entries, CRC32};
use crate::error::{Error, TensorName};
use core::ops::Range;

/// What a scrub step found wrong. The blob should be reloaded from a good copy.
#[derive(Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ScrubError {
    /// The header or tensor table changed since the scrubber was made.
    Header,
    /// A tensor's bytes no longer match its CRC.
    Tensor {
        /// The tensor's name.
        name: TensorName,
    },
    /// Alignment padding after a tensor (for the first tensor, also before it) is no longer zero.
    Padding {
        /// The tensor the padding follows.
        after: TensorName,
    },
    /// The trailing whole-blob CRC word changed.
    Trailer,
    /// The memory handed to `step` is not the size of the blob the scrubber was made for.
    Length,
}

/// One successful step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ScrubProgress {
    /// The step just verified (0 = header, `1..=n` = tensors, `n + 1` = trailer).
    pub step: u16,
    /// Steps in one cycle.
    pub steps: u16,
    /// Cycles completed so far (this step ended one when it was the last).
    pub cycles: u32,
}

/// Incremental verifier of one blob's memory (flash or RAM). Holds no copy of the weights:
/// each step is handed the blob's memory, as it is now.
///
/// ```
/// # fn blob() -> &'static [u8] { &[] }
/// # fn f() -> Result<(), tmf_nostd::Error> {
/// let blob = blob();
/// let mut scrub = tmf_nostd::scrub::Scrubber::new_checked(blob)?;
/// // e.g. once per frame, after inference:
/// if let Err(e) = scrub.step(blob) { /* reload the weights from a good copy: {e:?} */ }
/// # Ok(()) }
/// ```
#[derive(Clone, Debug)]
pub struct Scrubber {
    len: usize,
    header_crc: u32,
    trailer: [u8; 4],
    data: Range<usize>,
    table: Range<usize>,
    count: u16,
    next: u16,
    cycles: u32,
}

impl Scrubber {
    /// Validate `bytes` fully (as `Model::new_checked` does) and take the reference values.
    pub fn new_checked(bytes: &[u8]) -> Result<Self, Error> {
        let blob = Blob::parse(bytes)?;
        let info = blob.info();
        let start = info.data_offset as usize;
        let data = start..start + info.data_len as usize;
        let header_crc = CRC32.checksum(bytes.get(..start).ok_or(Error::Truncated)?);
        let trailer = bytes
            .get(data.end..)
            .and_then(|t| <[u8; 4]>::try_from(t).ok())
            .ok_or(Error::Truncated)?;
        let count = blob.len() as u16; // ≤ MAX_TENSORS
        Ok(Scrubber { len: bytes.len(), header_crc, trailer, data, table: blob.table_range(), count, next: 0, cycles: 0 })
    }

    /// Steps in one full cycle: header, every tensor, trailer.
    pub fn steps(&self) -> u16 {
        self.count + 2
    }

    /// Verify the next block of `bytes` (the blob's memory). On error the position still
    /// advances, so one fault does not stop the rest of the blob from being checked.
    pub fn step(&mut self, bytes: &[u8]) -> Result<ScrubProgress, ScrubError> {
        let steps = self.steps();
        let step = self.next;
        self.next = if step + 1 >= steps { 0 } else { step + 1 };
        if self.next == 0 {
            self.cycles = self.cycles.wrapping_add(1);
        }
        if bytes.len() != self.len {
            return Err(ScrubError::Length);
        }
        let progress = ScrubProgress { step, steps, cycles: self.cycles };
        if step == 0 {
            let now = bytes.get(..self.data.start).map(|h| CRC32.checksum(h));
            return if now == Some(self.header_crc) { Ok(progress) } else { Err(ScrubError::Header) };
        }
        if step + 1 == steps {
            let now = bytes.get(self.data.end..);
            return if now == Some(&self.trailer[..]) { Ok(progress) } else { Err(ScrubError::Trailer) };
        }
        // Tensor k and its successor: the padding runs up to the next tensor or the data end.
        let table = bytes.get(self.table.clone()).unwrap_or(&[]);
        let mut entries = Entries::new(table, self.count).skip(usize::from(step - 1));
        let Some(t) = entries.next() else { return Err(ScrubError::Header) };
        let end = self.data.start + entries.next().map_or(self.data.len(), |n| n.offset as usize);
        let start = self.data.start + t.offset as usize;
        let stop = start + t.len as usize;
        if bytes.get(start..stop).map(|b| CRC32.checksum(b)) != Some(t.crc32) {
            return Err(ScrubError::Tensor { name: t.name });
        }
        if bytes.get(stop..end).is_none_or(|pad| pad.iter().any(|&b| b != 0)) {
            return Err(ScrubError::Padding { after: t.name });
        }
        // The first tensor's block also owns any padding between the data start and it.
        if step == 1 && bytes.get(self.data.start..start).is_none_or(|pad| pad.iter().any(|&b| b != 0)) {
            return Err(ScrubError::Padding { after: t.name });
        }
        Ok(progress)
    }

    /// Run one whole cycle from the current position; the first error found, if any.
    pub fn cycle(&mut self, bytes: &[u8]) -> Result<(), ScrubError> {
        let mut first = Ok(());
        for _ in 0..self.steps() {
            if let (Err(e), Ok(())) = (self.step(bytes), &first) {
                first = Err(e);
            }
        }
        first
    }
}
