//! A minimal reader and writer of the safetensors format (what the Hugging Face hub ships):
//! `u64 LE header length | JSON header | raw little-endian tensor data`.
//!
//! The header maps each tensor name to `{"dtype", "shape", "data_offsets": [begin, end]}`
//! (offsets relative to the start of the data section) plus an optional `__metadata__`
//! string map. Only the float dtypes a checkpoint needs are decoded (F32, F16, BF16, F64).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, bail, ensure};

/// Largest accepted JSON header (the format's own reference implementation uses 100 MB).
pub const MAX_HEADER_BYTES: u64 = 100 << 20;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F64,
    F32,
    F16,
    BF16,
    /// Any other dtype (integers, bool, fp8): listed but not decoded.
    Other,
}

impl Dtype {
    fn parse(s: &str) -> Self {
        match s {
            "F64" => Self::F64,
            "F32" => Self::F32,
            "F16" => Self::F16,
            "BF16" => Self::BF16,
            _ => Self::Other,
        }
    }

    /// Bytes per element (`None` for [`Dtype::Other`]).
    pub fn size(self) -> Option<usize> {
        match self {
            Self::F64 => Some(8),
            Self::F32 => Some(4),
            Self::F16 | Self::BF16 => Some(2),
            Self::Other => None,
        }
    }

    /// The name used in the header.
    pub fn name(self) -> &'static str {
        match self {
            Self::F64 => "F64",
            Self::F32 => "F32",
            Self::F16 => "F16",
            Self::BF16 => "BF16",
            Self::Other => "other",
        }
    }
}

/// One entry of the header.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorInfo {
    pub dtype: Dtype,
    /// The dtype as written in the file (for error messages about unsupported types).
    pub dtype_name: String,
    pub shape: Vec<usize>,
    /// Byte range in the data section.
    pub begin: usize,
    pub end: usize,
}

/// A parsed safetensors file held in memory.
#[derive(Debug)]
pub struct SafeTensors {
    /// Where it came from (used in error messages).
    pub source: String,
    pub tensors: BTreeMap<String, TensorInfo>,
    pub metadata: BTreeMap<String, String>,
    /// Offset of the data section in `bytes`.
    data_start: usize,
    bytes: Vec<u8>,
}

impl SafeTensors {
    /// Reads and parses `path`.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = crate::read_weights_file(path)?;
        Self::parse(bytes, &path.display().to_string())
    }

    /// Parses a whole file held in `bytes`; `source` names it in errors.
    pub fn parse(bytes: Vec<u8>, source: &str) -> anyhow::Result<Self> {
        ensure!(
            bytes.len() >= 8,
            "{source}: not a safetensors file (only {} bytes)",
            bytes.len()
        );
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&bytes[..8]);
        let n = u64::from_le_bytes(len8);
        if n > MAX_HEADER_BYTES || n > (bytes.len() - 8) as u64 {
            bail!(
                "{source}: not a safetensors file (header length {n} for a file of {} bytes)",
                bytes.len()
            );
        }
        let n = n as usize;
        let data_start = 8 + n;
        let header: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&bytes[8..data_start]).with_context(|| {
                format!("{source}: the safetensors header is not a JSON object")
            })?;
        let data_len = bytes.len() - data_start;
        let mut tensors = BTreeMap::new();
        let mut metadata = BTreeMap::new();
        for (name, v) in header {
            if name == "__metadata__" {
                if let Some(m) = v.as_object() {
                    for (k, v) in m {
                        metadata.insert(k.clone(), v.as_str().unwrap_or_default().to_string());
                    }
                }
                continue;
            }
            let info = parse_info(&name, &v, data_len)
                .with_context(|| format!("{source}: tensor `{name}`"))?;
            tensors.insert(name, info);
        }
        Ok(Self {
            source: source.to_string(),
            tensors,
            metadata,
            data_start,
            bytes,
        })
    }

    /// The raw bytes of tensor `name`.
    pub fn raw(&self, name: &str) -> Option<&[u8]> {
        self.tensors
            .get(name)
            .map(|t| &self.bytes[self.data_start + t.begin..self.data_start + t.end])
    }

    /// The data section (every tensor's bytes, in file order).
    pub fn data(&self) -> &[u8] {
        &self.bytes[self.data_start..]
    }

    /// Tensor `name` decoded to `f32` with its shape.
    pub fn f32(&self, name: &str) -> anyhow::Result<(Vec<f32>, Vec<usize>)> {
        let info = self
            .tensors
            .get(name)
            .with_context(|| format!("{}: missing tensor `{name}`", self.source))?;
        let raw = self.raw(name).unwrap_or_default();
        let values = decode_f32(raw, info.dtype).with_context(|| {
            format!(
                "{}: tensor `{name}` has dtype {}, expected F32, F16, BF16 or F64",
                self.source, info.dtype_name
            )
        })?;
        Ok((values, info.shape.clone()))
    }
}

fn parse_info(name: &str, v: &serde_json::Value, data_len: usize) -> anyhow::Result<TensorInfo> {
    let obj = v.as_object().context("header entry is not an object")?;
    let dtype_name = obj
        .get("dtype")
        .and_then(|d| d.as_str())
        .context("no dtype")?
        .to_string();
    let shape: Vec<usize> = obj
        .get("shape")
        .and_then(|s| s.as_array())
        .context("no shape")?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize).context("bad shape entry"))
        .collect::<anyhow::Result<_>>()?;
    let offs = obj
        .get("data_offsets")
        .and_then(|s| s.as_array())
        .context("no data_offsets")?;
    ensure!(offs.len() == 2, "data_offsets needs 2 entries");
    let begin = offs[0].as_u64().context("bad data_offsets")? as usize;
    let end = offs[1].as_u64().context("bad data_offsets")? as usize;
    ensure!(
        begin <= end && end <= data_len,
        "data_offsets [{begin}, {end}] outside the data section of {data_len} bytes"
    );
    let dtype = Dtype::parse(&dtype_name);
    if let Some(size) = dtype.size() {
        let count = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .context("shape overflows")?;
        ensure!(
            count.checked_mul(size) == Some(end - begin),
            "`{name}`: shape {shape:?} of {dtype_name} needs {} bytes, data_offsets give {}",
            count.saturating_mul(size),
            end - begin
        );
    }
    Ok(TensorInfo {
        dtype,
        dtype_name,
        shape,
        begin,
        end,
    })
}

/// Little-endian `raw` of `dtype` as `f32` (`None` for dtypes that are not floats).
pub fn decode_f32(raw: &[u8], dtype: Dtype) -> Option<Vec<f32>> {
    Some(match dtype {
        Dtype::F32 => raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F64 => raw
            .chunks_exact(8)
            .map(|c| {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                f64::from_le_bytes(b) as f32
            })
            .collect(),
        Dtype::F16 => raw
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::BF16 => raw
            .chunks_exact(2)
            .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::Other => return None,
    })
}

/// Encodes `values` as little-endian `dtype` bytes (F32, F16, BF16 or F64).
pub fn encode(values: &[f32], dtype: Dtype) -> Vec<u8> {
    match dtype {
        Dtype::F32 | Dtype::Other => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Dtype::F64 => values
            .iter()
            .flat_map(|v| (*v as f64).to_le_bytes())
            .collect(),
        Dtype::F16 => values
            .iter()
            .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            .collect(),
        Dtype::BF16 => values
            .iter()
            .flat_map(|v| half::bf16::from_f32(*v).to_le_bytes())
            .collect(),
    }
}

/// A tensor to write: name, dtype name (as in the header), shape, little-endian bytes.
pub struct TensorOut<'a> {
    pub name: &'a str,
    pub dtype: &'a str,
    pub shape: &'a [usize],
    pub data: &'a [u8],
}

/// Serialises tensors into a safetensors buffer (header padded to 8 bytes, as the
/// reference writer does).
pub fn serialize(tensors: &[TensorOut<'_>], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    if !metadata.is_empty() {
        header.insert(
            "__metadata__".into(),
            serde_json::Value::Object(
                metadata
                    .iter()
                    .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
                    .collect(),
            ),
        );
    }
    let mut offset = 0usize;
    for t in tensors {
        header.insert(
            t.name.to_string(),
            serde_json::json!({
                "dtype": t.dtype,
                "shape": t.shape,
                "data_offsets": [offset, offset + t.data.len()],
            }),
        );
        offset += t.data.len();
    }
    let mut json = serde_json::to_vec(&serde_json::Value::Object(header)).unwrap_or_default();
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + offset);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for t in tensors {
        out.extend_from_slice(t.data);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_every_float_dtype() {
        let values = [1.0f32, -2.5, 0.333, 1e-3];
        for dtype in [Dtype::F32, Dtype::F16, Dtype::BF16, Dtype::F64] {
            let data = encode(&values, dtype);
            let bytes = serialize(
                &[TensorOut {
                    name: "a.b",
                    dtype: dtype.name(),
                    shape: &[2, 2],
                    data: &data,
                }],
                &BTreeMap::from([("format".to_string(), "pt".to_string())]),
            );
            let st = SafeTensors::parse(bytes, "mem").unwrap();
            assert_eq!(st.metadata["format"], "pt");
            let (v, shape) = st.f32("a.b").unwrap();
            assert_eq!(shape, vec![2, 2]);
            let tol = match dtype {
                Dtype::BF16 => 1e-2,
                Dtype::F16 => 1e-3,
                _ => 1e-7,
            };
            for (a, b) in values.iter().zip(&v) {
                assert!(
                    (a - b).abs() <= tol * a.abs().max(1.0),
                    "{dtype:?}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn malformed_files_are_errors_that_name_the_source() {
        let err = SafeTensors::parse(vec![1, 2, 3], "short.st").unwrap_err();
        assert!(format!("{err:#}").contains("short.st"));
        // An absurd header length is refused before any allocation.
        let mut bytes = u64::MAX.to_le_bytes().to_vec();
        bytes.extend_from_slice(b"{}");
        let err = format!("{:#}", SafeTensors::parse(bytes, "huge.st").unwrap_err());
        assert!(
            err.contains("huge.st") && err.contains("header length"),
            "{err}"
        );
        // Shape and byte count disagree.
        let data = encode(&[1.0, 2.0], Dtype::F32);
        let bytes = serialize(
            &[TensorOut {
                name: "w",
                dtype: "F32",
                shape: &[3],
                data: &data,
            }],
            &BTreeMap::new(),
        );
        let err = format!("{:#}", SafeTensors::parse(bytes, "bad.st").unwrap_err());
        assert!(err.contains("`w`") && err.contains("bad.st"), "{err}");
    }
}
