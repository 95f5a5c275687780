//! The blob, layer 2: binding a structurally valid blob to the compiled model, for either
//! precision. [`Picker`] checks what both precisions share (configuration, normalisation,
//! precision), looks tensors up by name with their dtype and shape, and rejects leftovers; the
//! f32 views (`weights`) and the int8 views (`int8::weights`) build on it.
//!
//! Below: `blob`, `config`, `error`. Above: `weights`, `int8::weights`.

use crate::blob::{Blob, DType, Precision, MAX_TENSORS};
use crate::config::{Stage, COMPILED, COMPILED_GEOMETRY};
use crate::error::{Error, TensorName};
use core::fmt::Write;

/// Looks tensors up by name, checks dtype and shape, and remembers which table rows were
/// used so that leftovers can be rejected.
pub(crate) struct Picker<'b, 'a> {
    blob: &'b Blob<'a>,
    used: [bool; MAX_TENSORS],
}

impl<'b, 'a> Picker<'b, 'a> {
    /// Start binding `blob` as the `stage` network in `precision`: the configuration and the
    /// pipeline geometry must be the compiled ones, the normalisation valid, the blob's precision `precision` and its stage `stage`
    /// (checked in that order).
    pub(crate) fn new(blob: &'b Blob<'a>, precision: Precision, stage: Stage) -> Result<Self, Error> {
        let header = blob.info();
        if header.config != COMPILED {
            return Err(Error::ConfigMismatch);
        }
        if header.geometry != COMPILED_GEOMETRY {
            return Err(Error::GeometryMismatch);
        }
        if !header.norm.is_valid() {
            return Err(Error::BadNormalisation);
        }
        if blob.precision() != precision {
            return Err(Error::WrongPrecision);
        }
        if header.stage != stage {
            return Err(Error::WrongStage);
        }
        Ok(Picker { blob, used: [false; MAX_TENSORS] })
    }

    /// The tensor `name`, which must have exactly `dtype` and `shape`, viewed as `T`.
    pub(crate) fn typed<T: bytemuck::Pod>(&mut self, name: TensorName, shape: &[usize], dtype: DType) -> Result<&'a [T], Error> {
        let (index, entry) = self
            .blob
            .entries()
            .enumerate()
            .find(|(_, t)| t.name == name)
            .ok_or_else(|| Error::MissingTensor { name: name.clone() })?;
        let shape_ok = entry.shape.len() == shape.len()
            && entry.shape.iter().zip(shape).all(|(&a, &b)| a as usize == b);
        if entry.dtype != dtype || !shape_ok {
            return Err(Error::ShapeMismatch { name });
        }
        if let Some(u) = self.used.get_mut(index) {
            *u = true;
        }
        self.blob
            .tensor_as(&entry, dtype)
            .ok_or(Error::ShapeMismatch { name })
    }

    /// Whether the blob holds any tensor whose name begins with `prefix` (an optional part: bound
    /// when present, each of its tensors then required as usual).
    pub(crate) fn has_prefix(&self, prefix: &str) -> bool {
        self.blob.entries().any(|t| t.name.starts_with(prefix))
    }

    /// Every table row must have been picked exactly once.
    pub(crate) fn finish(&self) -> Result<(), Error> {
        let n = self.blob.len();
        match self.used.iter().take(n).position(|u| !u) {
            Some(index) => Err(Error::UnexpectedTensor { index: index as u16 }),
            None => Ok(()),
        }
    }
}

pub(crate) fn name(prefix: &str, layer: Option<usize>, suffix: &str) -> TensorName {
    let mut s = TensorName::new();
    // A name that does not fit is truncated; it then matches nothing and reports missing.
    let _ = match layer {
        Some(l) => write!(s, "{prefix}.{l}.{suffix}"),
        None if suffix.is_empty() => write!(s, "{prefix}"),
        None => write!(s, "{prefix}.{suffix}"),
    };
    s
}

pub(crate) fn fc_name(which: &str, k: u8) -> heapless::String<24> {
    let mut s = heapless::String::new();
    let _ = write!(s, "{which}.fc{k}");
    s
}
