//! Tensor files: every tensor causil stores (policies, SAC checkpoints with their
//! optimiser moments and replay buffer) is in a
//! [safetensors](https://huggingface.co/docs/safetensors) file, written and parsed through
//! the `safetensors` crate, with causil's JSON in its `__metadata__`.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::{Dtype, SafeTensorError, SafeTensors, View};

use crate::error::{Error, Result};
use crate::files::write_atomic;

/// A number type of causil's tensor files, stored exactly.
pub trait Element: bytemuck::Pod {
    /// Its safetensors dtype.
    const DTYPE: Dtype;
}

impl Element for f32 {
    const DTYPE: Dtype = Dtype::F32;
}

impl Element for i64 {
    const DTYPE: Dtype = Dtype::I64;
}

// safetensors stores little-endian numbers, which the files hold as memory does.
const _: () = assert!(
    cfg!(target_endian = "little"),
    "causil's tensor files assume a little-endian machine"
);

/// Tensors and metadata to write as one [safetensors](https://huggingface.co/docs/safetensors)
/// file (through the `safetensors` crate), the numbers borrowed or owned until written.
#[derive(Default)]
pub struct TensorsOut<'a> {
    tensors: Vec<(String, RawTensor<'a>)>,
    metadata: HashMap<String, String>,
}

/// One tensor to write: dtype, shape and bytes.
struct RawTensor<'a> {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Cow<'a, [u8]>,
}

impl View for &RawTensor<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }

    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

impl<'a> TensorsOut<'a> {
    /// Adds tensor `name` of `shape` (row-major) holding `values` (a slice, borrowed, or a
    /// vector).
    pub fn add<T: Element>(
        &mut self,
        name: String,
        shape: &[usize],
        values: impl Into<Cow<'a, [T]>>,
    ) {
        let bytes = match values.into() {
            Cow::Borrowed(v) => Cow::Borrowed(bytemuck::cast_slice(v)),
            Cow::Owned(v) => Cow::Owned(bytemuck::cast_slice(&v).to_vec()),
        };
        assert_eq!(
            bytes.len(),
            shape.iter().product::<usize>() * size_of::<T>(),
            "tensor {name}: the values do not fill shape {shape:?}"
        );
        let shape = shape.to_vec();
        let dtype = T::DTYPE;
        self.tensors.push((
            name,
            RawTensor {
                dtype,
                shape,
                bytes,
            },
        ));
    }

    /// Sets the `__metadata__` entry `key` (causil's are JSON text).
    pub fn meta(&mut self, key: &str, value: String) {
        self.metadata.insert(key.into(), value);
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        let tensors = self.tensors.iter().map(|(name, t)| (name.as_str(), t));
        safetensors::serialize(tensors, Some(self.metadata.clone())).map_err(|e| e.to_string())
    }

    /// Writes the file to `path` atomically ([`write_atomic`]); the
    /// [`short_hash`](crate::files::short_hash) of the bytes written.
    pub fn write(&self, path: &Path) -> Result<String> {
        let bytes = self.to_bytes().map_err(|p| Error::file(path, p))?;
        write_atomic(path, &bytes)?;
        Ok(crate::files::short_hash(&bytes))
    }
}

/// A parsed safetensors file: its tensors' names, dtypes and shapes, its `__metadata__`,
/// and the numbers, read on demand.
pub struct TensorFile<'a> {
    header: Metadata,
    data: &'a [u8],
}

impl<'a> TensorFile<'a> {
    /// Parses a file's bytes through the `safetensors` crate, which checks the header (its
    /// length and JSON) and that the tensors' data ranges are contiguous, of their shapes'
    /// sizes, and end with the file. Problems come in words, without the path.
    pub fn parse(bytes: &'a [u8]) -> std::result::Result<TensorFile<'a>, String> {
        let (n, header) = SafeTensors::read_metadata(bytes).map_err(|e| describe(bytes, e))?;
        let data = &bytes[8 + n..];
        Ok(TensorFile { header, data })
    }

    /// The `__metadata__` entry `key`.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.header
            .metadata()
            .as_ref()?
            .get(key)
            .map(String::as_str)
    }

    /// The tensors' names, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut names = self.header.offset_keys();
        names.sort();
        names
    }

    /// Tensor `name`'s shape, if the file holds it.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.header.info(name).map(|info| info.shape.as_slice())
    }

    /// Tensor `name`'s numbers, checked to be of type `T` and of `shape`.
    pub fn values<T: Element>(
        &self,
        name: &str,
        shape: &[usize],
    ) -> std::result::Result<Vec<T>, String> {
        let info = (self.header.info(name)).ok_or_else(|| format!("tensor {name} is missing"))?;
        if info.dtype != T::DTYPE {
            return Err(format!(
                "tensor {name} has dtype {:?}; expected {:?}",
                info.dtype,
                T::DTYPE
            ));
        }
        if info.shape != shape {
            return Err(format!(
                "tensor {name} has shape {:?}, expected {shape:?}",
                info.shape
            ));
        }
        // `parse` checked that the range lies in the data and fits the shape.
        let bytes = &self.data[info.data_offsets.0..info.data_offsets.1];
        let mut values = vec![T::zeroed(); bytes.len() / size_of::<T>()];
        bytemuck::cast_slice_mut(&mut values).copy_from_slice(bytes);
        Ok(values)
    }
}

/// The safetensors crate's error on `bytes`, in words that say what is wrong where.
fn describe(bytes: &[u8], error: SafeTensorError) -> String {
    use SafeTensorError as E;
    let n = bytes
        .first_chunk::<8>()
        .map_or(0, |b| u64::from_le_bytes(*b) as usize);
    let header = || {
        bytes
            .get(8..)
            .map_or(&[][..], |rest| &rest[..n.min(rest.len())])
    };
    match error {
        E::HeaderTooSmall => format!(
            "truncated: {} bytes, too short for the 8-byte header length (not a safetensors file?)",
            bytes.len()
        ),
        E::HeaderTooLarge => format!(
            "header length {n} exceeds the limit of 100000000 bytes (not a safetensors file?)"
        ),
        E::InvalidHeaderLength => format!(
            "truncated: the header length says {n} bytes, but only {} follow",
            bytes.len() - 8
        ),
        E::InvalidHeader(_) | E::InvalidHeaderDeserialization(_)
            if header().first() != Some(&b'{') =>
        {
            "the header does not start with '{' (not a safetensors file?)".into()
        }
        E::InvalidHeaderDeserialization(e) => {
            format!("the header is not a JSON object of safetensors entries: {e} (corrupt file?)")
        }
        E::InvalidOffset(name) => format!(
            "tensor {name}'s data does not start where the previous tensor's ends: it \
             overlaps another's, leaves a gap or lies beyond the data"
        ),
        E::MetadataIncompleteBuffer => {
            let need = serde_json::from_slice::<Metadata>(header()).map_or(0, |h| h.data_len());
            let have = bytes.len() - 8 - n;
            if have < need {
                format!("truncated: the tensors take {need} bytes, but {have} follow the header")
            } else {
                format!(
                    "{} bytes after the last tensor's data (corrupt file?)",
                    have - need
                )
            }
        }
        E::TensorInvalidInfo => {
            // Which tensor: the one whose data range is not its shape's size.
            let entries: serde_json::Map<String, serde_json::Value> =
                serde_json::from_slice(header()).unwrap_or_default();
            let misfit = entries.into_iter().find_map(|(name, entry)| {
                let info: TensorInfo = serde_json::from_value(entry).ok()?;
                let span = info.data_offsets.1.checked_sub(info.data_offsets.0)?;
                let size = (info.shape.iter())
                    .try_fold(info.dtype.bitsize(), |acc, &d| acc.checked_mul(d))?
                    / 8;
                (size != span).then(|| {
                    format!(
                        "tensor {name} has shape {:?} ({size} bytes of {:?}), but its \
                         data_offsets span {span} bytes",
                        info.shape, info.dtype
                    )
                })
            });
            misfit.unwrap_or_else(|| E::TensorInvalidInfo.to_string())
        }
        other => other.to_string(),
    }
}
