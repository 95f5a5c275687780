//! Bytes copied into 16-byte-aligned storage, as flash holds a blob (the loader views tensors in
//! place and needs that alignment). Shared by the fuzz targets (`#[path]` module).
// Each target uses a different part of it.
#![allow(dead_code)]

/// An aligned copy of some bytes.
pub struct Aligned {
    store: Vec<u128>,
    len: usize,
}

impl Aligned {
    /// Copy `bytes`.
    pub fn new(bytes: &[u8]) -> Self {
        let mut store = vec![0u128; bytes.len().div_ceil(16)];
        bytemuck::cast_slice_mut::<u128, u8>(&mut store)[..bytes.len()].copy_from_slice(bytes);
        Aligned { store, len: bytes.len() }
    }

    /// The bytes.
    pub fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u128, u8>(&self.store)[..self.len]
    }

    /// The bytes, writable.
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut::<u128, u8>(&mut self.store)[..self.len]
    }
}
