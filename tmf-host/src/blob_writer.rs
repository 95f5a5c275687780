//! Encodes a weight blob, exactly as `docs/blob-format.md` specifies and
//! `tmf_nostd::blob::Blob::parse` reads it.

use anyhow::{bail, Context};
use tmf_nostd::blob::{DType, Header, HeaderInfo, TensorEntry, CRC32, DATA_ALIGN, MAGIC, PREAMBLE_LEN, TENSOR_ALIGN, VERSION};
use tmf_nostd::config::{PipelineGeometry, Stage};
use tmf_nostd::{ModalitySet, ModelConfig, Normalisation};

/// One f32 tensor to store, in the blob's layout (linear weights `[in, out]`).
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Blob name, e.g. `layers.0.attn.q.w`.
    pub name: String,
    /// Shape, outermost first.
    pub shape: Vec<u32>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// The element data of a typed tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// `F32`
    F32(Vec<f32>),
    /// `I8`
    I8(Vec<i8>),
    /// `I16`
    I16(Vec<i16>),
    /// `I32`
    I32(Vec<i32>),
}

impl TensorData {
    fn len(&self) -> usize {
        match self {
            TensorData::F32(v) => v.len(),
            TensorData::I8(v) => v.len(),
            TensorData::I16(v) => v.len(),
            TensorData::I32(v) => v.len(),
        }
    }

    fn dtype(&self) -> DType {
        match self {
            TensorData::F32(_) => DType::F32,
            TensorData::I8(_) => DType::I8,
            TensorData::I16(_) => DType::I16,
            TensorData::I32(_) => DType::I32,
        }
    }

    fn bytes(&self) -> &[u8] {
        match self {
            TensorData::F32(v) => bytemuck::cast_slice(v),
            TensorData::I8(v) => bytemuck::cast_slice(v),
            TensorData::I16(v) => bytemuck::cast_slice(v),
            TensorData::I32(v) => bytemuck::cast_slice(v),
        }
    }
}

/// One tensor of any dtype (int8 blobs, `docs/int8-spec.md`).
#[derive(Clone, Debug, PartialEq)]
pub struct TypedTensor {
    /// Blob name.
    pub name: String,
    /// Shape, outermost first.
    pub shape: Vec<u32>,
    /// Row-major values.
    pub data: TensorData,
}

/// Everything a blob holds besides the tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobMeta {
    /// Model configuration (normally `tmf_nostd::config::COMPILED`).
    pub config: ModelConfig,
    /// Modality set.
    pub modalities: ModalitySet,
    /// Which network of the pipeline.
    pub stage: Stage,
    /// The sensor frame and crop scale the network was trained for.
    pub geometry: PipelineGeometry,
    /// Input normalisation.
    pub norm: Normalisation,
}

fn align(n: usize, to: usize) -> usize {
    n.div_ceil(to) * to
}

/// Encode `tensors` (in the given order) into a blob.
pub fn encode(meta: &BlobMeta, tensors: &[Tensor]) -> anyhow::Result<Vec<u8>> {
    let typed: Vec<TypedTensor> = tensors
        .iter()
        .map(|t| TypedTensor { name: t.name.clone(), shape: t.shape.clone(), data: TensorData::F32(t.data.clone()) })
        .collect();
    encode_typed(meta, &typed)
}

/// Encode tensors of any dtype (in the given order) into a blob.
pub fn encode_typed(meta: &BlobMeta, tensors: &[TypedTensor]) -> anyhow::Result<Vec<u8>> {
    let mut entries = heapless::Vec::<TensorEntry, { tmf_nostd::blob::MAX_TENSORS }>::new();
    let mut data = Vec::<u8>::new();
    for t in tensors {
        let elements: usize = t.shape.iter().map(|&d| d as usize).product();
        if elements != t.data.len() {
            bail!("tensor {}: shape {:?} holds {} values, got {}", t.name, t.shape, elements, t.data.len());
        }
        data.resize(align(data.len(), TENSOR_ALIGN), 0);
        let bytes: &[u8] = t.data.bytes();
        let entry = TensorEntry {
            name: t.name.as_str().try_into().map_err(|_| anyhow::anyhow!("tensor name too long: {}", t.name))?,
            dtype: t.data.dtype(),
            shape: t.shape.as_slice().try_into().map_err(|_| anyhow::anyhow!("tensor {}: rank > 4", t.name))?,
            offset: u32::try_from(data.len())?,
            len: u32::try_from(bytes.len())?,
            crc32: CRC32.checksum(bytes),
        };
        entries.push(entry).map_err(|_| anyhow::anyhow!("more than {} tensors", tmf_nostd::blob::MAX_TENSORS))?;
        data.extend_from_slice(bytes);
    }
    let info = HeaderInfo { config: meta.config, modalities: meta.modalities, stage: meta.stage, geometry: meta.geometry, norm: meta.norm, data_offset: 0, data_len: 0 };
    assemble(Header { info, tensors: entries }, &data)
}

/// Decode the whole header of a blob (host side: the flight crate decodes it lazily).
/// Does not validate the rest of the blob; pair it with `Blob::parse` for that.
pub fn decode_header(blob: &[u8]) -> anyhow::Result<Header> {
    let len = blob.get(12..16).context("blob too short for a header")?;
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    let bytes = blob.get(PREAMBLE_LEN..PREAMBLE_LEN + len).context("blob shorter than its header")?;
    postcard::from_bytes(bytes).context("malformed blob header")
}

/// The data section of a blob whose header is `header`.
pub fn data_section<'b>(blob: &'b [u8], header: &Header) -> anyhow::Result<&'b [u8]> {
    let start = header.info.data_offset as usize;
    blob.get(start..blob.len().saturating_sub(4)).context("blob shorter than its data section")
}

/// Lay out `header` and the data section as a blob: fills in `data_offset` and `data_len`,
/// pads, and appends the CRC. Tensor offsets in the table are taken as given (tests use this
/// to build blobs with deliberately wrong tables).
pub fn assemble(mut header: Header, data: &[u8]) -> anyhow::Result<Vec<u8>> {
    header.info.data_len = u32::try_from(data.len())?;
    // The header's length depends on the varint of data_offset, which depends on the
    // header's length: iterate to the fixed point (two rounds at most in practice).
    let mut encoded = Vec::new();
    for _ in 0..8 {
        encoded = postcard::to_stdvec(&header).context("encoding the blob header")?;
        let offset = u32::try_from(align(PREAMBLE_LEN + encoded.len(), DATA_ALIGN))?;
        if offset == header.info.data_offset {
            break;
        }
        header.info.data_offset = offset;
    }
    let mut out = Vec::with_capacity(header.info.data_offset as usize + data.len() + 4);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&u32::try_from(encoded.len())?.to_le_bytes());
    out.extend_from_slice(&encoded);
    out.resize(header.info.data_offset as usize, 0);
    out.extend_from_slice(data);
    let crc = CRC32.checksum(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// `blob` with element `at` of the i32 tensor `name` set to `value`, both CRCs fixed: an edit the
/// loader sees only through its range checks (tests of the int8 quantisation parameters).
pub fn edit_i32(blob: &[u8], name: &str, at: usize, value: i32) -> anyhow::Result<Vec<u8>> {
    let mut header = decode_header(blob)?;
    let mut data = data_section(blob, &header)?.to_vec();
    let e = header.tensors.iter_mut().find(|t| t.name == name).with_context(|| format!("no tensor `{name}`"))?;
    let (start, end) = (e.offset as usize, (e.offset + e.len) as usize);
    let pos = start + 4 * at;
    data.get_mut(pos..pos + 4).filter(|_| pos + 4 <= end).with_context(|| format!("`{name}` has no element {at}"))?.copy_from_slice(&value.to_le_bytes());
    e.crc32 = CRC32.checksum(&data[start..end]);
    assemble(header, &data)
}

/// Rewrite the trailing whole-blob CRC after a deliberate edit (tests, fault injection).
pub fn reseal(blob: &mut [u8]) {
    let body = blob.len().saturating_sub(4);
    let crc = CRC32.checksum(&blob[..body]);
    blob[body..].copy_from_slice(&crc.to_le_bytes());
}
