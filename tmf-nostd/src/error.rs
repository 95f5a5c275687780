//! The crate's one error type.

/// A tensor name as it appears in the blob's tensor table (at most 32 bytes).
pub type TensorName = heapless::String<32>;

/// Everything that can go wrong when loading a blob, building a crop window or configuring and stepping the
/// tracking filter. Inference itself cannot fail.
///
/// Errors are listed in the order the loader checks them (see `docs/blob-format.md`),
/// so a given corruption always yields the same variant.
#[derive(Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The blob's first byte is not 16-byte aligned, so tensors cannot be viewed in place.
    UnalignedBuffer,
    /// The blob ends before a length it declares.
    Truncated,
    /// The first eight bytes are not `TMFBLOB\0`.
    BadMagic,
    /// The format version is not one this crate reads.
    UnsupportedVersion {
        /// Version found in the blob.
        found: u32,
    },
    /// The postcard header does not decode, or does not fill its declared length exactly.
    MalformedHeader,
    /// The data section does not start at a 64-byte boundary after the header.
    BadLayout,
    /// Bytes follow the trailing checksum.
    TrailingBytes,
    /// The whole-blob CRC-32 does not match.
    ChecksumMismatch {
        /// CRC stored in the trailer.
        stored: u32,
        /// CRC computed over the blob.
        computed: u32,
    },
    /// A tensor's offset is not 16-byte aligned.
    TensorMisaligned {
        /// Index in the tensor table.
        index: u16,
    },
    /// A tensor's bytes lie outside the data section, or its byte length disagrees with its shape.
    TensorOutOfBounds {
        /// Index in the tensor table.
        index: u16,
    },
    /// A tensor's CRC-32 does not match its bytes.
    TensorChecksumMismatch {
        /// Index in the tensor table.
        index: u16,
    },
    /// A tensor starts before the previous one (in table order) ends: tensors must be stored
    /// in table order without overlap.
    TensorOverlap {
        /// Index in the tensor table.
        index: u16,
    },
    /// The padding before tensor `index` (or, with `index` = tensor count, after the last
    /// tensor) is not all zero.
    NonZeroPadding {
        /// Index of the tensor the padding precedes.
        index: u16,
    },
    /// The blob was made for another model configuration than the compiled one.
    ConfigMismatch,
    /// The blob was made for another sensor frame or crop scale than the compiled pipeline's.
    GeometryMismatch,
    /// The blob's input normalisation is not finite and positive where it must be.
    BadNormalisation,
    /// A contention-guard tolerance is negative or not finite.
    GuardToleranceOutOfRange,
    /// A tensor the model needs is absent.
    MissingTensor {
        /// The tensor's name.
        name: TensorName,
    },
    /// A tensor has the wrong dtype or shape for the compiled configuration.
    ShapeMismatch {
        /// The tensor's name.
        name: TensorName,
    },
    /// The table holds a tensor the model does not use (or holds one twice).
    UnexpectedTensor {
        /// Index in the tensor table.
        index: u16,
    },
    /// An int8 blob was loaded as f32 ([`crate::Model`]) or an f32 blob as int8
    /// ([`crate::Int8Model`]).
    WrongPrecision,
    /// A quantisation parameter of an int8 tensor is out of its specified range
    /// (`docs/int8-spec.md` §3), so the integer datapath could overflow.
    BadQuantisation {
        /// The tensor's name.
        name: TensorName,
    },
    /// A crop window's side is outside `SIDE_MIN..=SIDE_MAX` or it does not overlap the sensor frame
    /// ([`crate::crop::CropWindow::new_checked`]).
    BadCropWindow,
    /// The locator and the pose network of a pipeline consume different modality sets.
    PipelineMismatch,
    /// The blob holds another network of the pipeline than the model type binding it (a crop pose
    /// network given to [`crate::Model`], say).
    WrongStage,
    /// A tracking-filter constant is not finite and positive ([`crate::track::TrackConfig::check`]).
    TrackConfigOutOfRange,
    /// A tracking step's timestamp is not after the previous step's.
    TimeNotIncreasing,
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::UnalignedBuffer => f.write_str("blob buffer is not 16-byte aligned"),
            Error::Truncated => f.write_str("blob is truncated"),
            Error::BadMagic => f.write_str("not a TMF blob (bad magic)"),
            Error::UnsupportedVersion { found } => {
                write!(f, "unsupported blob format version {found}")
            }
            Error::MalformedHeader => f.write_str("blob header is malformed"),
            Error::BadLayout => f.write_str("blob data section is misplaced"),
            Error::TrailingBytes => f.write_str("trailing bytes after the blob checksum"),
            Error::ChecksumMismatch { stored, computed } => write!(
                f,
                "blob checksum mismatch (stored {stored:#010x}, computed {computed:#010x})"
            ),
            Error::TensorMisaligned { index } => write!(f, "tensor #{index} is misaligned"),
            Error::TensorOutOfBounds { index } => write!(f, "tensor #{index} is out of bounds"),
            Error::TensorChecksumMismatch { index } => {
                write!(f, "tensor #{index} checksum mismatch")
            }
            Error::TensorOverlap { index } => write!(f, "tensor #{index} overlaps or precedes the previous tensor"),
            Error::NonZeroPadding { index } => write!(f, "padding before tensor #{index} is not zero"),
            Error::ConfigMismatch => {
                f.write_str("blob model configuration differs from the compiled one")
            }
            Error::GeometryMismatch => {
                f.write_str("blob was made for another sensor frame or crop scale than the compiled pipeline")
            }
            Error::BadNormalisation => f.write_str("blob input normalisation is invalid"),
            Error::GuardToleranceOutOfRange => f.write_str("contention-guard tolerance is negative or not finite"),
            Error::MissingTensor { name } => write!(f, "tensor `{name}` is missing"),
            Error::ShapeMismatch { name } => write!(f, "tensor `{name}` has the wrong shape"),
            Error::UnexpectedTensor { index } => write!(f, "tensor #{index} is unexpected"),
            Error::WrongPrecision => f.write_str("blob precision (f32 / int8) differs from the model type"),
            Error::BadQuantisation { name } => write!(f, "tensor `{name}` has out-of-range quantisation parameters"),
            Error::BadCropWindow => f.write_str("crop window side out of range or window outside the sensor frame"),
            Error::PipelineMismatch => f.write_str("the locator and the pose network consume different modality sets"),
            Error::WrongStage => f.write_str("blob holds another network (full-frame / crop) than the model type"),
            Error::TrackConfigOutOfRange => f.write_str("a tracking-filter constant is not finite and positive"),
            Error::TimeNotIncreasing => f.write_str("the tracking step's timestamp is not after the previous one"),
        }
    }
}

impl core::error::Error for Error {}
