//! The weight blob wire format, layer 1: structure and integrity, independent of the
//! compiled model configuration. The written specification is `docs/blob-format.md`.
//!
//! ```text
//! offset          size         field
//! 0               8            magic  b"TMFBLOB\0"
//! 8               4            format version, u32 LE (= VERSION)
//! 12              4            header length H, u32 LE
//! 16              H            postcard(Header)
//! 16+H            ..           zero padding up to data_offset (a multiple of 64)
//! data_offset     data_len     tensor data, each tensor at a multiple of 16
//! end-4           4            CRC-32/ISO-HDLC of bytes [0, end-4), u32 LE
//! ```
//!
//! [`Blob::parse`] checks everything once; afterwards [`Blob::tensor`] cannot fail for an
//! index below [`Header::tensors`]`.len()` (it still returns `Option` so no path panics).

use crate::config::{ModalitySet, ModelConfig, PipelineGeometry, Stage};
use crate::error::{Error, TensorName};
use serde::{Deserialize, Serialize};

/// First eight bytes of every blob.
pub const MAGIC: [u8; 8] = *b"TMFBLOB\0";
/// The one format version this crate reads (3: the header records the [`Stage`] and the
/// [`PipelineGeometry`]; older blobs are [`Error::UnsupportedVersion`]).
pub const VERSION: u32 = 3;
/// Bytes before the postcard header: magic, version, header length.
pub const PREAMBLE_LEN: usize = 16;
/// Bytes of the trailing whole-blob CRC.
pub const TRAILER_LEN: usize = 4;
/// Alignment of the data section, relative to the start of the blob.
pub const DATA_ALIGN: usize = 64;
/// Alignment of every tensor, relative to the start of the blob; also the alignment the
/// caller must give the blob buffer.
pub const TENSOR_ALIGN: usize = 16;
/// Capacity of the tensor table.
pub const MAX_TENSORS: usize = 128;
/// Longest shape a tensor may have.
pub const MAX_RANK: usize = 4;

/// The CRC used for the whole blob and for every tensor: CRC-32/ISO-HDLC (zlib's `crc32`).
pub const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum DType {
    /// IEEE-754 binary32, little-endian.
    F32,
    /// Two's-complement 8-bit integer (int8 blobs, `docs/int8-spec.md`).
    I8,
    /// Two's-complement 16-bit integer, little-endian.
    I16,
    /// Two's-complement 32-bit integer, little-endian.
    I32,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::F32 | DType::I32 => 4,
            DType::I16 => 2,
            DType::I8 => 1,
        }
    }
}

/// How raw sensor values become network inputs, and a few scalars of the model.
///
/// ```
/// let n = tmf_nostd::Normalisation::IDENTITY;
/// assert!(n.is_valid());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Normalisation {
    /// Visible input: `(pixel / 255 - visible_mean) / visible_std`.
    pub visible_mean: f32,
    /// See `visible_mean`.
    pub visible_std: f32,
    /// Full-scale thermal count (16383 for a 14-bit microbolometer).
    pub thermal_full_scale: f32,
    /// Thermal input: `(count / thermal_full_scale - thermal_mean) / thermal_std`.
    pub thermal_mean: f32,
    /// See `thermal_mean`.
    pub thermal_std: f32,
    /// Range scale in metres: `γ` takes `r / range_scale_m`, and the translation head
    /// regresses `t / range_scale_m`.
    pub range_scale_m: f32,
    /// LayerNorm epsilon.
    pub layernorm_eps: f32,
}

impl Normalisation {
    /// No normalisation beyond scaling to `[0, 1]`; a 20 m range scale.
    pub const IDENTITY: Normalisation = Normalisation {
        visible_mean: 0.0,
        visible_std: 1.0,
        thermal_full_scale: 16383.0,
        thermal_mean: 0.0,
        thermal_std: 1.0,
        range_scale_m: 20.0,
        layernorm_eps: 1e-5,
    };

    /// Means finite; scales, full scale and epsilon finite and strictly positive.
    pub fn is_valid(&self) -> bool {
        let positive = |v: f32| v.is_finite() && v > 0.0;
        self.visible_mean.is_finite()
            && self.thermal_mean.is_finite()
            && positive(self.visible_std)
            && positive(self.thermal_std)
            && positive(self.thermal_full_scale)
            && positive(self.range_scale_m)
            && positive(self.layernorm_eps)
    }
}

/// One row of the tensor table.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry {
    /// Name, e.g. `layers.0.attn.q.w` (see `docs/blob-format.md` for the full list).
    pub name: TensorName,
    /// Element type.
    pub dtype: DType,
    /// Shape, outermost first. Linear weights are `[in, out]`.
    pub shape: heapless::Vec<u32, MAX_RANK>,
    /// Byte offset relative to `data_offset`.
    pub offset: u32,
    /// Length in bytes.
    pub len: u32,
    /// CRC-32 of the tensor's bytes.
    pub crc32: u32,
}

impl TensorEntry {
    /// Product of the shape, or `None` on overflow.
    pub fn elements(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize))
    }
}

/// The fixed part of the header: everything before the tensor table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeaderInfo {
    /// The configuration the blob was made for.
    pub config: ModelConfig,
    /// Which sensors the model consumes.
    pub modalities: ModalitySet,
    /// Which network of the pipeline the blob holds.
    pub stage: Stage,
    /// The sensor frame and crop scale the network was trained for.
    pub geometry: PipelineGeometry,
    /// Input normalisation and model scalars.
    pub norm: Normalisation,
    /// Start of the data section, from the start of the blob.
    pub data_offset: u32,
    /// Length of the data section in bytes.
    pub data_len: u32,
}

/// The whole postcard-encoded header, as a writer builds it: [`HeaderInfo`] followed by the
/// tensor table (postcard nests structs without tags, so this is the wire layout of
/// `docs/blob-format.md`). The reader never materialises it: [`Blob::parse`] decodes the
/// table one entry at a time, so loading needs a few hundred bytes of stack, not ~10 KiB.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The fixed part.
    pub info: HeaderInfo,
    /// The tensor table.
    pub tensors: heapless::Vec<TensorEntry, MAX_TENSORS>,
}

/// The tensor table of a parsed blob, decoded lazily: iterating yields each entry by value.
#[derive(Clone, Debug)]
pub struct Entries<'a> {
    rest: &'a [u8],
    left: u16,
}

impl<'a> Entries<'a> {
    /// The `count` entries encoded in `table` (used by the scrubber on live memory).
    pub(crate) fn new(table: &'a [u8], count: u16) -> Self {
        Entries { rest: table, left: count }
    }
}

impl Iterator for Entries<'_> {
    type Item = TensorEntry;

    fn next(&mut self) -> Option<TensorEntry> {
        self.left = self.left.checked_sub(1)?;
        // Every entry decoded once in `Blob::parse`, so this cannot fail on a parsed blob.
        let (entry, rest) = postcard::take_from_bytes::<TensorEntry>(self.rest).ok()?;
        self.rest = rest;
        Some(entry)
    }
}

/// A structurally valid blob: every length, offset, alignment and checksum verified.
#[derive(Clone, Debug)]
pub struct Blob<'a> {
    data: &'a [u8],
    info: HeaderInfo,
    /// The encoded tensor entries (after the table's length prefix).
    table: &'a [u8],
    /// Number of entries, ≤ MAX_TENSORS.
    count: u16,
    /// Length of the postcard header.
    header_len: usize,
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b: [u8; 4] = bytes.get(at..at.checked_add(4)?)?.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// The arithmetic a blob was made for, told by its patch projection's dtype (`i8`: int8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Precision {
    /// f32 weights: [`crate::Model`].
    F32,
    /// int8 weights with integer requantisation: [`crate::Int8Model`].
    Int8,
}

impl<'a> Blob<'a> {
    /// Validate `bytes` as a blob. The checks, in order: buffer alignment, preamble
    /// length, magic, version, header length, header decode, data placement, total length,
    /// whole-blob CRC, then per tensor: alignment, bounds, CRC.
    ///
    /// ```
    /// use tmf_nostd::{blob::Blob, Error};
    /// #[repr(align(16))]
    /// struct A([u8; 20]);
    /// assert_eq!(Blob::parse(&A([0; 20]).0).unwrap_err(), Error::BadMagic);
    /// ```
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        if bytes.as_ptr().align_offset(TENSOR_ALIGN) != 0 {
            return Err(Error::UnalignedBuffer);
        }
        if bytes.len() < PREAMBLE_LEN + TRAILER_LEN {
            return Err(Error::Truncated);
        }
        if bytes.get(..8) != Some(&MAGIC[..]) {
            return Err(Error::BadMagic);
        }
        let version = read_u32(bytes, 8).ok_or(Error::Truncated)?;
        if version != VERSION {
            return Err(Error::UnsupportedVersion { found: version });
        }
        let header_len = read_u32(bytes, 12).ok_or(Error::Truncated)? as usize;
        let header_end = PREAMBLE_LEN
            .checked_add(header_len)
            .ok_or(Error::Truncated)?;
        let header_bytes = bytes
            .get(PREAMBLE_LEN..header_end)
            .filter(|_| header_end + TRAILER_LEN <= bytes.len())
            .ok_or(Error::Truncated)?;
        let (info, rest) = postcard::take_from_bytes::<HeaderInfo>(header_bytes).map_err(|_| Error::MalformedHeader)?;
        let (count, table) = postcard::take_from_bytes::<usize>(rest).map_err(|_| Error::MalformedHeader)?;
        let count = u16::try_from(count).ok().filter(|&c| usize::from(c) <= MAX_TENSORS).ok_or(Error::MalformedHeader)?;
        // Decode every entry once: the table must hold exactly `count` well-formed entries.
        let mut entries = Entries { rest: table, left: count };
        for _ in 0..count {
            let (_, rest) = postcard::take_from_bytes::<TensorEntry>(entries.rest).map_err(|_| Error::MalformedHeader)?;
            entries.rest = rest;
        }
        if !entries.rest.is_empty() {
            return Err(Error::MalformedHeader);
        }
        let header = info;
        let data_offset = header.data_offset as usize;
        if data_offset < header_end || !data_offset.is_multiple_of(DATA_ALIGN) {
            return Err(Error::BadLayout);
        }
        let end = data_offset
            .checked_add(header.data_len as usize)
            .and_then(|e| e.checked_add(TRAILER_LEN))
            .ok_or(Error::Truncated)?;
        if bytes.len() < end {
            return Err(Error::Truncated);
        }
        if bytes.len() > end {
            return Err(Error::TrailingBytes);
        }
        let body_len = end - TRAILER_LEN;
        let stored = read_u32(bytes, body_len).ok_or(Error::Truncated)?;
        let computed = CRC32.checksum(bytes.get(..body_len).ok_or(Error::Truncated)?);
        if stored != computed {
            return Err(Error::ChecksumMismatch { stored, computed });
        }
        let data = bytes
            .get(data_offset..body_len)
            .ok_or(Error::Truncated)?;
        if count == 0 {
            return Err(Error::MalformedHeader);
        }
        // Every byte of the data section is a tensor's or zero padding, tensors in increasing
        // offset order: the scrubber relies on it to cover the whole section block by block.
        let zero = |range: core::ops::Range<usize>| data.get(range).is_some_and(|g| g.iter().all(|&b| b == 0));
        let mut covered = 0usize;
        for (index, t) in (Entries { rest: table, left: count }).enumerate() {
            let index = index as u16;
            if !(t.offset as usize).is_multiple_of(TENSOR_ALIGN) {
                return Err(Error::TensorMisaligned { index });
            }
            let elements = t.elements().ok_or(Error::TensorOutOfBounds { index })?;
            let bytes_expected = elements.checked_mul(t.dtype.size());
            let start = t.offset as usize;
            let stop = start.checked_add(t.len as usize);
            let tensor = match (bytes_expected, stop) {
                (Some(n), Some(stop)) if n == t.len as usize => data.get(start..stop),
                _ => None,
            }
            .ok_or(Error::TensorOutOfBounds { index })?;
            if start < covered {
                return Err(Error::TensorOverlap { index });
            }
            if !zero(covered..start) {
                return Err(Error::NonZeroPadding { index });
            }
            if CRC32.checksum(tensor) != t.crc32 {
                return Err(Error::TensorChecksumMismatch { index });
            }
            covered = start + tensor.len();
        }
        if !zero(covered..data.len()) {
            return Err(Error::NonZeroPadding { index: count });
        }
        Ok(Blob { data, info: header, table, count, header_len })
    }

    /// Which precision the blob holds, so a caller picks the model type after one parse: int8 when
    /// the first visible layer (`visible.proj.wt`, the first layout's `visible.proj.w`, or the crop pose
    /// network's `visible.stem.0.wt`) is `I8`.
    pub fn precision(&self) -> Precision {
        let int8 = self
            .entries()
            .any(|t| matches!(t.name.as_str(), "visible.proj.wt" | "visible.proj.w" | "visible.stem.0.wt") && t.dtype == DType::I8);
        if int8 {
            Precision::Int8
        } else {
            Precision::F32
        }
    }

    /// The fixed part of the header.
    pub fn info(&self) -> &HeaderInfo {
        &self.info
    }

    /// The tensor table, decoded lazily in table order.
    pub fn entries(&self) -> Entries<'a> {
        Entries { rest: self.table, left: self.count }
    }

    /// Byte range of the encoded tensor entries within the blob (they end the header).
    pub(crate) fn table_range(&self) -> core::ops::Range<usize> {
        let end = PREAMBLE_LEN + self.header_len;
        end.saturating_sub(self.table.len())..end
    }

    /// Number of tensors in the table.
    pub fn len(&self) -> usize {
        usize::from(self.count)
    }

    /// Whether the table is empty.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The bytes of the tensor described by `t` (an entry of this blob, validated by [`Blob::parse`]).
    pub fn tensor(&self, t: &TensorEntry) -> Option<&'a [u8]> {
        let start = t.offset as usize;
        self.data.get(start..start.checked_add(t.len as usize)?)
    }

    /// The bytes of tensor `t` viewed in place as `T`, if its dtype is `dtype`
    /// (`T` must be the Rust type of `dtype`: `f32`, `i8`, `i16` or `i32`).
    pub fn tensor_as<T: bytemuck::Pod>(&self, t: &TensorEntry, dtype: DType) -> Option<&'a [T]> {
        if t.dtype != dtype || core::mem::size_of::<T>() != dtype.size() {
            return None;
        }
        bytemuck::try_cast_slice(self.tensor(t)?).ok()
    }
}
