//! Weight files: safetensors with PyTorch `state_dict` names and layouts (`Linear.weight` is
//! `[out, in]`), one file per model, with the model config as a JSON document stored as a string
//! under the safetensors metadata key [`CONFIG_KEY`].
//!
//! [`WeightFile::open`] reads and validates a file; a [`WeightLoader`] hands a model its tensors by
//! name and expected shape and, at [`WeightLoader::finish`], reports every missing, unexpected,
//! misshapen, wrong-dtype and non-finite tensor in one [`Error::WeightMismatch`]. Float tensors
//! load as `f32` ([`WeightLoader::take`]); integer tensors (indices, such as a mesh's faces) load
//! as `i64` from `I32` or `I64` ([`WeightLoader::take_indices`]). [`save_weights`] and
//! [`save_weights_with_indices`] write a file atomically, for tests and conversion tools.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use half::{bf16, f16};
use safetensors::tensor::{Metadata, SafeTensorError, TensorInfo, TensorView};
pub use safetensors::Dtype;
use safetensors::SafeTensors;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{Error, Result};
use crate::tensor::{numel, HostTensor};

/// The safetensors metadata key whose value is the model config, a JSON document as a string.
pub const CONFIG_KEY: &str = "config";

/// Every safetensors file starts with its header length as a little-endian `u64`.
const HEADER_LEN_BYTES: usize = 8;

/// The key safetensors reserves in the header for the string-to-string metadata map.
const METADATA_HEADER_KEY: &str = "__metadata__";

/// A validated safetensors weight file held in memory.
///
/// Opening checks the header and that every tensor's byte range fits its dtype and shape and that
/// the ranges exactly cover the data; tensors are decoded to `f32` only when a [`WeightLoader`]
/// takes them. The whole file stays in memory (or mapped, see [`WeightFile::open`]) until this
/// value is dropped.
pub struct WeightFile {
    path: PathBuf,
    bytes: FileBytes,
    /// Offset of the tensor data in `bytes`; tensor `data_offsets` are relative to it.
    data_start: usize,
    tensors: BTreeMap<String, TensorInfo>,
    /// The parsed config, or why there is none. A broken config does not fail [`WeightFile::open`]
    /// so that the file can still be inspected (`duethoi info`).
    config: std::result::Result<Value, String>,
    /// The other metadata entries (`module`, a trained file's `provenance`, …), for `describe`.
    other_metadata: BTreeMap<String, String>,
}

/// A weight file's bytes: mapped from the file where the platform can map it, else read.
///
/// Mapping spares reading the whole file into fresh memory before its tensors are decoded:
/// MiniLM's 45 MB file took about 45 ms to read on the 2-core EPYC of docs/benchmarks.md, most of
/// it faulting in the new pages, where the mapping shares the pages the OS already caches.
enum FileBytes {
    Owned(Vec<u8>),
    #[cfg(not(target_arch = "wasm32"))]
    Mapped(memmap2::Mmap),
}

impl FileBytes {
    /// The file at `path`, mapped read-only, or read where it cannot be mapped (an empty file,
    /// a pipe, a file system without mappings).
    fn read(path: &Path) -> std::io::Result<Self> {
        #[cfg(not(target_arch = "wasm32"))]
        {
            let file = fs::File::open(path)?;
            // SAFETY: the mapping is read-only and private to this value. Its contents can change
            // only if another process writes the file in place while it is mapped, which the
            // engine never does (its writers replace files by renaming a finished temporary,
            // `files::write_atomically`); a `WeightFile` lives only while a model loads.
            if let Ok(map) = unsafe { memmap2::Mmap::map(&file) } {
                return Ok(FileBytes::Mapped(map));
            }
        }
        fs::read(path).map(FileBytes::Owned)
    }
}

impl std::ops::Deref for FileBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            FileBytes::Owned(bytes) => bytes,
            #[cfg(not(target_arch = "wasm32"))]
            FileBytes::Mapped(map) => map,
        }
    }
}

/// One tensor as the file's header describes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorEntry<'a> {
    /// The `state_dict` name, e.g. `blocks.0.attn.qkv.weight`.
    pub name: &'a str,
    /// The stored dtype; only `F32`, `F16` and `BF16` can be loaded.
    pub dtype: Dtype,
    /// The shape, outermost axis first.
    pub shape: &'a [usize],
}

impl TensorEntry<'_> {
    /// Number of parameters (elements); 1 for a scalar.
    pub fn numel(&self) -> usize {
        numel(self.shape)
    }
}

impl WeightFile {
    /// Reads and validates the safetensors file at `path`.
    ///
    /// Fails with [`Error::Io`] if the file cannot be read and with [`Error::WeightFormat`] if it
    /// is not valid safetensors (truncated, corrupt header, offsets beyond the data, trailing
    /// bytes). A missing or malformed config is reported later, by [`WeightFile::config`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        crate::limits::check_file_size(&path)?;
        match FileBytes::read(&path) {
            Ok(bytes) => Self::parse(path, bytes),
            Err(source) => Err(Error::Io { path, source }),
        }
    }

    /// Parses a safetensors file held in memory (fetched by a browser page, read from a game's
    /// asset pack), with the same checks as [`WeightFile::open`]; `name` stands for its path in
    /// errors.
    pub fn from_bytes(name: impl Into<PathBuf>, bytes: Vec<u8>) -> Result<Self> {
        Self::parse(name.into(), FileBytes::Owned(bytes))
    }

    fn parse(path: PathBuf, bytes: FileBytes) -> Result<Self> {
        let (header_len, metadata) = match SafeTensors::read_metadata(&bytes) {
            Ok(parsed) => parsed,
            Err(err) => {
                let message = describe_format_error(&bytes, &err);
                return Err(Error::WeightFormat { path, message });
            }
        };
        let config = match metadata.metadata().as_ref().and_then(|m| m.get(CONFIG_KEY)) {
            None => Err(format!("the safetensors metadata has no \"{CONFIG_KEY}\" entry")),
            Some(text) => serde_json::from_str(text)
                .map_err(|e| format!("the \"{CONFIG_KEY}\" metadata entry is not valid JSON: {e}")),
        };
        let tensors = metadata.tensors().into_iter().map(|(name, info)| (name, info.clone())).collect();
        let other_metadata = metadata
            .metadata()
            .as_ref()
            .map(|m| {
                m.iter()
                    .filter(|(k, _)| k.as_str() != CONFIG_KEY)
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect()
            })
            .unwrap_or_default();
        Ok(Self { path, bytes, data_start: HEADER_LEN_BYTES + header_len, tensors, config, other_metadata })
    }

    /// The path the file was opened from (what errors name).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model config stored under [`CONFIG_KEY`]; [`Error::Config`] if it is missing or not JSON.
    pub fn config(&self) -> Result<&Value> {
        self.config.as_ref().map_err(|message| self.config_error(message.clone()))
    }

    /// The model config deserialised into `T`; [`Error::Config`] naming the file and the first
    /// field that does not fit if it is missing, not JSON, or not a `T`.
    pub fn config_as<T: DeserializeOwned>(&self) -> Result<T> {
        T::deserialize(self.config()?).map_err(|e| {
            self.config_error(format!("does not match the expected {}: {e}", std::any::type_name::<T>()))
        })
    }

    fn config_error(&self, message: String) -> Error {
        Error::Config { path: self.path.clone(), message }
    }

    /// The tensors in the file, sorted by name.
    pub fn tensors(&self) -> impl Iterator<Item = TensorEntry<'_>> {
        self.tensors.iter().map(|(name, info)| TensorEntry { name, dtype: info.dtype, shape: &info.shape })
    }

    /// The tensor `name` as the header describes it, if the file has it.
    pub fn entry(&self, name: &str) -> Option<TensorEntry<'_>> {
        let (name, info) = self.tensors.get_key_value(name)?;
        Some(TensorEntry { name, dtype: info.dtype, shape: &info.shape })
    }

    /// Total number of parameters (elements) over all tensors.
    pub fn parameter_count(&self) -> usize {
        self.tensors().map(|entry| entry.numel()).sum()
    }

    /// The report `duethoi info` prints: the config as pretty JSON (or why there is none), then a
    /// table of tensors (name, dtype, shape, parameter count) sorted by name, then the total.
    pub fn describe(&self) -> String {
        let mut out = match &self.config {
            Ok(config) => format!("config:\n{config:#}\n\n"),
            Err(message) => format!("config: none ({message})\n\n"),
        };
        // The other metadata, in key order; JSON objects and arrays (a trained file's
        // `provenance`) pretty-printed, anything else as it is.
        for (key, value) in &self.other_metadata {
            match serde_json::from_str::<Value>(value) {
                Ok(json @ (Value::Object(_) | Value::Array(_))) => {
                    out.push_str(&format!("{key}:\n{json:#}\n\n"))
                }
                _ => out.push_str(&format!("{key}: {value}\n\n")),
            }
        }
        let mut rows = vec![["name".to_owned(), "dtype".to_owned(), "shape".to_owned(), "params".to_owned()]];
        rows.extend(self.tensors().map(|entry| {
            [
                entry.name.to_owned(),
                entry.dtype.to_string(),
                format!("{:?}", entry.shape),
                entry.numel().to_string(),
            ]
        }));
        rows.push(["total".to_owned(), String::new(), String::new(), self.parameter_count().to_string()]);
        let mut widths = [0; 4];
        for row in &rows {
            for (width, cell) in widths.iter_mut().zip(row) {
                *width = (*width).max(cell.len());
            }
        }
        for [name, dtype, shape, params] in &rows {
            let [w_name, w_dtype, w_shape, w_params] = widths;
            let line = format!("{name:<w_name$}  {dtype:<w_dtype$}  {shape:<w_shape$}  {params:>w_params$}");
            out.push_str(line.trim_end());
            out.push('\n');
        }
        out
    }

    /// The tensor's bytes; in range because `read_metadata` checked the offsets against the file.
    fn data(&self, info: &TensorInfo) -> &[u8] {
        let (start, end) = info.data_offsets;
        &self.bytes[self.data_start + start..self.data_start + end]
    }

    /// The tensor as `f32` if it has the expected shape, a loadable dtype and only finite values;
    /// otherwise every reason it does not, as lines for [`Error::WeightMismatch`].
    fn checked_tensor(
        &self,
        name: &str,
        info: &TensorInfo,
        shape: &[usize],
    ) -> std::result::Result<HostTensor, Vec<String>> {
        let decode = float_checks(name, info, shape)?;
        let values = decode(self.data(info));
        check_finite(name, values.iter().filter(|v| !v.is_finite()).count(), values.len())?;
        HostTensor::new(shape, values).map_err(|e| vec![format!("`{name}`: {e}")])
    }

    /// [`WeightFile::checked_tensor`] as a [`RowTable`]: a 16-bit tensor keeps its 16-bit values
    /// (checked finite, not widened).
    fn checked_table(
        &self,
        name: &str,
        info: &TensorInfo,
        shape: [usize; 2],
    ) -> std::result::Result<RowTable, Vec<String>> {
        let (rows, cols) = (shape[0], shape[1]);
        let values = match info.dtype {
            Dtype::F16 => {
                float_checks(name, info, &shape)?;
                let halves = halves(self.data(info), f16::from_le_bytes);
                check_finite(name, halves.iter().filter(|v| !v.is_finite()).count(), halves.len())?;
                TableValues::F16(halves)
            }
            Dtype::BF16 => {
                float_checks(name, info, &shape)?;
                let halves = halves(self.data(info), bf16::from_le_bytes);
                check_finite(name, halves.iter().filter(|v| !v.is_finite()).count(), halves.len())?;
                TableValues::Bf16(halves)
            }
            _ => TableValues::F32(self.checked_tensor(name, info, &shape)?.into_data()),
        };
        Ok(RowTable { rows, cols, values })
    }

    /// The integer tensor as `i64` if it has the expected shape and dtype `I32` or `I64`;
    /// otherwise every reason it does not.
    fn checked_indices(
        &self,
        name: &str,
        info: &TensorInfo,
        shape: &[usize],
    ) -> std::result::Result<Vec<i64>, Vec<String>> {
        let mut problems = Vec::new();
        let decoder = index_decoder(info.dtype);
        if decoder.is_none() {
            problems.push(format!(
                "wrong dtype: `{name}` is {}; integer tensors load from I32 and I64",
                info.dtype
            ));
        }
        if info.shape != shape {
            problems.push(format!("misshapen: `{name}` expected shape {shape:?}, found {:?}", info.shape));
        }
        match decoder.filter(|_| problems.is_empty()) {
            Some(decode) => Ok(decode(self.data(info))),
            None => Err(problems),
        }
    }
}

// The raw bytes would flood any debug output; the summary is what a reader needs.
impl fmt::Debug for WeightFile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WeightFile")
            .field("path", &self.path)
            .field("tensors", &self.tensors.len())
            .field("bytes", &self.bytes.len())
            .finish_non_exhaustive()
    }
}

/// Converts a tensor's little-endian bytes to `f32` values.
type Decoder = fn(&[u8]) -> Vec<f32>;

/// The decoder for the dtypes the engine loads; `None` for every other dtype.
fn float_decoder(dtype: Dtype) -> Option<Decoder> {
    // On a little-endian machine the bytes are the values: the whole slice is converted at once
    // (half converts 16-bit floats with F16C where the CPU has it). The element-wise path takes
    // what cannot be viewed in place (a big-endian machine, a misaligned tensor).
    match dtype {
        Dtype::F32 => Some(|bytes| match bytemuck::try_cast_slice::<u8, f32>(bytes) {
            Ok(values) if cfg!(target_endian = "little") => values.to_vec(),
            _ => bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        }),
        Dtype::F16 => Some(|bytes| match bytemuck::try_cast_slice::<u8, f16>(bytes) {
            Ok(halves) if cfg!(target_endian = "little") => widen(halves),
            _ => bytes.chunks_exact(2).map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        }),
        Dtype::BF16 => Some(|bytes| match bytemuck::try_cast_slice::<u8, bf16>(bytes) {
            Ok(halves) if cfg!(target_endian = "little") => widen(halves),
            _ => bytes.chunks_exact(2).map(|b| bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        }),
        _ => None,
    }
}

/// The decoder of a float tensor that has the expected shape and a loadable dtype; otherwise
/// every reason it has not.
fn float_checks(name: &str, info: &TensorInfo, shape: &[usize]) -> std::result::Result<Decoder, Vec<String>> {
    let mut problems = Vec::new();
    let decoder = float_decoder(info.dtype);
    if decoder.is_none() {
        problems.push(format!("wrong dtype: `{name}` is {}; only F32, F16 and BF16 load", info.dtype));
    }
    if info.shape != shape {
        problems.push(format!("misshapen: `{name}` expected shape {shape:?}, found {:?}", info.shape));
    }
    decoder.filter(|_| problems.is_empty()).ok_or(problems)
}

/// The problem of a tensor with `non_finite` NaN/Inf values out of `len`, if any.
fn check_finite(name: &str, non_finite: usize, len: usize) -> std::result::Result<(), Vec<String>> {
    match non_finite {
        0 => Ok(()),
        _ => Err(vec![format!("non-finite: `{name}` has {non_finite} NaN/Inf values out of {len}")]),
    }
}

/// A 16-bit tensor's little-endian bytes as its values (copied as they are where the bytes can
/// be viewed as values).
fn halves<H: bytemuck::Pod>(bytes: &[u8], from_le: fn([u8; 2]) -> H) -> Vec<H> {
    match bytemuck::try_cast_slice::<u8, H>(bytes) {
        Ok(values) if cfg!(target_endian = "little") => values.to_vec(),
        _ => bytes.chunks_exact(2).map(|b| from_le([b[0], b[1]])).collect(),
    }
}

/// A float matrix `[rows, cols]` held as its file stores it (f32, f16 or bf16) and widened to
/// `f32` a row at a time ([`RowTable::row_into`]): for lookup tables of which a request reads a
/// few rows, such as MiniLM's 30522 word embeddings, which load in about half the time and half
/// the memory of the widened matrix ([`WeightLoader::take_table`], docs/benchmarks.md).
#[derive(Clone, Debug, PartialEq)]
pub struct RowTable {
    rows: usize,
    cols: usize,
    values: TableValues,
}

#[derive(Clone, Debug, PartialEq)]
enum TableValues {
    F32(Vec<f32>),
    F16(Vec<f16>),
    Bf16(Vec<bf16>),
}

impl RowTable {
    /// The table of a 2-D tensor's rows.
    pub fn from_tensor(t: HostTensor) -> Result<Self> {
        let &[rows, cols] = t.shape() else {
            return Err(Error::shape("row table", format!("a table is 2-D, got {:?}", t.shape())));
        };
        Ok(Self { rows, cols, values: TableValues::F32(t.into_data()) })
    }

    /// `[rows, cols]`.
    pub fn shape(&self) -> [usize; 2] {
        [self.rows, self.cols]
    }

    /// Row `r` widened into `out` (`cols` long).
    ///
    /// # Panics
    /// If `r` is not below `rows` or `out` is not `cols` long.
    pub fn row_into(&self, r: usize, out: &mut [f32]) {
        use half::slice::HalfFloatSliceExt;
        assert!(
            r < self.rows && out.len() == self.cols,
            "row {r} of a {:?} table into {}",
            self.shape(),
            out.len()
        );
        let span = r * self.cols..(r + 1) * self.cols;
        match &self.values {
            TableValues::F32(v) => out.copy_from_slice(&v[span]),
            TableValues::F16(v) => v[span].convert_to_f32_slice(out),
            TableValues::Bf16(v) => v[span].convert_to_f32_slice(out),
        }
    }
}

/// 16-bit floats widened to `f32`, a slice at a time, large tensors (MiniLM's 11.7 M-value word
/// embeddings) in blocks spread over the thread pool.
fn widen<H>(halves: &[H]) -> Vec<f32>
where
    H: Sync,
    [H]: half::slice::HalfFloatSliceExt,
{
    use half::slice::HalfFloatSliceExt;
    use rayon::prelude::*;
    const BLOCK: usize = 1 << 16;
    let mut out = vec![0.0; halves.len()];
    out.par_chunks_mut(BLOCK).zip(halves.par_chunks(BLOCK)).for_each(|(o, h)| h.convert_to_f32_slice(o));
    out
}

/// Converts an integer tensor's little-endian bytes to `i64` values.
type IndexDecoder = fn(&[u8]) -> Vec<i64>;

/// The decoder for the integer dtypes the engine loads; `None` for every other dtype.
fn index_decoder(dtype: Dtype) -> Option<IndexDecoder> {
    match dtype {
        Dtype::I32 => Some(|bytes| {
            bytes.chunks_exact(4).map(|b| i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))).collect()
        }),
        Dtype::I64 => Some(|bytes| {
            bytes
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect()
        }),
        _ => None,
    }
}

/// Turns a safetensors parse error into a message that says what is wrong with this file, with
/// the numbers (lengths, offsets) and tensor names the crate's own error leaves out.
fn describe_format_error(bytes: &[u8], err: &SafeTensorError) -> String {
    let file_len = bytes.len();
    let header_len = bytes
        .get(..HEADER_LEN_BYTES)
        .and_then(|b| <[u8; HEADER_LEN_BYTES]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .unwrap_or(0);
    let header = header_text(bytes);
    match err {
        SafeTensorError::HeaderTooSmall => format!(
            "the file is {file_len} bytes, too short for the {HEADER_LEN_BYTES}-byte header length \
             (truncated, or not a safetensors file)"
        ),
        SafeTensorError::HeaderTooLarge => format!(
            "the header length field says {header_len} bytes, over safetensors' 100 MB limit \
             (corrupt, or not a safetensors file)"
        ),
        SafeTensorError::InvalidHeaderLength => format!(
            "the header length field says {header_len} bytes but only {} bytes follow it \
             (truncated, or not a safetensors file)",
            file_len.saturating_sub(HEADER_LEN_BYTES)
        ),
        SafeTensorError::InvalidHeader(e) => format!("the header is not UTF-8 text: {e}"),
        SafeTensorError::InvalidHeaderDeserialization(e) => {
            format!("the header is not a valid safetensors JSON header: {e}")
        }
        SafeTensorError::InvalidOffset(name) => {
            format!("tensor `{name}`: its data_offsets do not start where the previous tensor's data ends")
        }
        SafeTensorError::TensorInvalidInfo => header
            .and_then(describe_size_mismatch)
            .unwrap_or_else(|| "a tensor's data_offsets do not match its dtype and shape".to_owned()),
        SafeTensorError::MetadataIncompleteBuffer => {
            let described =
                header.and_then(|h| serde_json::from_str::<Metadata>(h).ok()).map(|m| m.data_len());
            let found = file_len.saturating_sub(HEADER_LEN_BYTES + header.map_or(0, str::len));
            match described {
                Some(expected) => format!(
                    "the header describes {expected} bytes of tensor data but the file holds {found} \
                     after the header ({})",
                    if found < expected { "truncated" } else { "unexpected trailing bytes" }
                ),
                None => err.to_string(),
            }
        }
        SafeTensorError::ValidationOverflow => {
            "a tensor's shape is so large that its byte size overflows".to_owned()
        }
        other => other.to_string(),
    }
}

/// The header JSON text, if the length field fits the file and the bytes are UTF-8.
fn header_text(bytes: &[u8]) -> Option<&str> {
    let len_bytes = <[u8; HEADER_LEN_BYTES]>::try_from(bytes.get(..HEADER_LEN_BYTES)?).ok()?;
    let len = usize::try_from(u64::from_le_bytes(len_bytes)).ok()?;
    std::str::from_utf8(bytes.get(HEADER_LEN_BYTES..HEADER_LEN_BYTES.checked_add(len)?)?).ok()
}

/// Names the first tensor (by name) whose byte range does not match its dtype and shape.
fn describe_size_mismatch(header: &str) -> Option<String> {
    let entries: BTreeMap<String, Value> = serde_json::from_str(header).ok()?;
    entries.into_iter().filter(|(name, _)| name != METADATA_HEADER_KEY).find_map(|(name, value)| {
        let info = TensorInfo::deserialize(value).ok()?;
        let (start, end) = info.data_offsets;
        let elements = info.shape.iter().try_fold(1usize, |n, &dim| n.checked_mul(dim))?;
        let needed = elements.checked_mul(info.dtype.bitsize())? / 8;
        let spanned = end.checked_sub(start)?;
        (needed != spanned).then(|| {
            format!(
                "tensor `{name}`: {} {:?} needs {needed} bytes but its data_offsets [{start}, {end}] \
                 span {spanned}",
                info.dtype, info.shape
            )
        })
    })
}

/// Hands a model the tensors of a [`WeightFile`] by name and expected shape, collecting every
/// problem instead of stopping at the first, so one load reports all of them.
///
/// ```no_run
/// # fn main() -> duethoi::Result<()> {
/// use duethoi::weights::{WeightFile, WeightLoader};
/// let file = WeightFile::open("duethoi-small.safetensors")?;
/// let mut loader = WeightLoader::new(&file);
/// let qkv = loader.take("blocks.0.attn.qkv.weight", &[384, 128]);
/// let bias = loader.take_optional("blocks.0.attn.qkv.bias", &[384]);
/// loader.finish()?; // Err lists every missing, unexpected, misshapen, wrong-dtype tensor
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct WeightLoader<'f> {
    file: &'f WeightFile,
    /// Names taken so far, including ones that had problems, so they are not also "unexpected".
    taken: HashSet<&'f str>,
    problems: Vec<String>,
    /// Bytes of the placeholders handed out so far for missing or misshapen tensors.
    placeholder_bytes: usize,
}

impl<'f> WeightLoader<'f> {
    /// A loader over `file` that has taken nothing yet.
    pub fn new(file: &'f WeightFile) -> Self {
        Self { file, taken: HashSet::new(), problems: Vec::new(), placeholder_bytes: 0 }
    }

    /// Like [`WeightLoader::take`], but bounded: a tensor the file lacks or holds in another
    /// shape would come back as zeros of `shape`, and once such placeholders would pass
    /// [`crate::limits::MAX_PLACEHOLDER_BYTES`] (a config that does not describe this file, such
    /// as a tampered `dim`), it stops with the [`Error::WeightMismatch`] of the problems so far
    /// instead of allocating them. What [`crate::nn::ParamSource`] uses.
    pub fn try_take(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor> {
        let sound = self.file.tensors.get(name).is_some_and(|info| info.shape == shape);
        if !sound {
            let bytes = shape.iter().try_fold(4usize, |n, &d| n.checked_mul(d)).unwrap_or(usize::MAX);
            self.placeholder_bytes = self.placeholder_bytes.saturating_add(bytes);
            if self.placeholder_bytes > crate::limits::MAX_PLACEHOLDER_BYTES {
                let found =
                    self.file.tensors.get(name).map_or("absent".to_owned(), |i| format!("{:?}", i.shape));
                let mut problems = self.problems.clone();
                problems.push(format!(
                    "stopped at `{name}`: expected shape {shape:?}, found {found}; the config asks for more \
                     than {} MiB of tensors the file does not hold (duethoi::limits::MAX_PLACEHOLDER_BYTES), \
                     so it does not describe this file",
                    crate::limits::MAX_PLACEHOLDER_BYTES >> 20
                ));
                return Err(Error::WeightMismatch { path: self.file.path.clone(), problems });
            }
        }
        Ok(self.take(name, shape))
    }

    /// The tensor `name` as `f32` with the expected `shape` (PyTorch layout, e.g. `[out, in]` for
    /// a `Linear.weight`). If it is missing, has another shape, an unloadable dtype or NaN/Inf
    /// values, the problem is recorded for [`WeightLoader::finish`] and zeros of `shape` are
    /// returned so the model can still be built. Taking a name twice is allowed (tied weights).
    pub fn take(&mut self, name: &str, shape: &[usize]) -> HostTensor {
        self.take_optional(name, shape).unwrap_or_else(|| {
            self.problems.push(format!("missing: `{name}` (expected shape {shape:?})"));
            HostTensor::zeros(shape)
        })
    }

    /// Like [`WeightLoader::take`], but a tensor absent from the file is not a problem: `None`.
    /// A tensor that is present but misshapen, of the wrong dtype or non-finite is still recorded
    /// (and comes back as zeros of `shape`).
    pub fn take_optional(&mut self, name: &str, shape: &[usize]) -> Option<HostTensor> {
        let (stored_name, info) = self.file.tensors.get_key_value(name)?;
        self.taken.insert(stored_name);
        Some(self.file.checked_tensor(name, info, shape).unwrap_or_else(|problems| {
            self.problems.extend(problems);
            HostTensor::zeros(shape)
        }))
    }

    /// The 2-D float tensor `name` as a [`RowTable`], kept in its stored width, with the checks
    /// and the problems of [`WeightLoader::try_take`] (a problem gives a table of zeros).
    pub fn take_table(&mut self, name: &str, shape: [usize; 2]) -> Result<RowTable> {
        if let Some((stored_name, info)) = self.file.tensors.get_key_value(name) {
            if info.shape == shape {
                self.taken.insert(stored_name);
                return Ok(self.file.checked_table(name, info, shape).unwrap_or_else(|problems| {
                    self.problems.extend(problems);
                    RowTable {
                        rows: shape[0],
                        cols: shape[1],
                        values: TableValues::F32(vec![0.0; shape[0] * shape[1]]),
                    }
                }));
            }
        }
        RowTable::from_tensor(self.try_take(name, &shape)?)
    }

    /// The integer tensor `name` (stored as `I32` or `I64`) as row-major `i64` values with the
    /// expected `shape`, e.g. a mesh's faces `[F, 3]`. Ranges are the caller's to check. If it is
    /// missing, has another shape or another dtype (floats included), the problem is recorded for
    /// [`WeightLoader::finish`] and zeros of `shape` are returned.
    pub fn take_indices(&mut self, name: &str, shape: &[usize]) -> Vec<i64> {
        let Some((stored_name, info)) = self.file.tensors.get_key_value(name) else {
            self.problems.push(format!("missing: `{name}` (integer tensor, expected shape {shape:?})"));
            return vec![0; numel(shape)];
        };
        self.taken.insert(stored_name);
        self.file.checked_indices(name, info, shape).unwrap_or_else(|problems| {
            self.problems.extend(problems);
            vec![0; numel(shape)]
        })
    }

    /// `Ok(())` if every tensor taken was present and sound and every tensor in the file was
    /// taken; otherwise one [`Error::WeightMismatch`] listing all problems, in the order taken,
    /// then the unexpected (never taken) tensors by name.
    pub fn finish(self) -> Result<()> {
        let mut problems = self.problems;
        problems.extend(self.file.tensors().filter(|entry| !self.taken.contains(entry.name)).map(|entry| {
            format!(
                "unexpected: `{}` ({} {:?}) is in the file but the model does not use it",
                entry.name, entry.dtype, entry.shape
            )
        }));
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::WeightMismatch { path: self.file.path.clone(), problems })
        }
    }
}

/// The element type [`save_weights`] stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StoreDtype {
    /// Exact.
    F32,
    /// Half the size; values round to the nearest f16 (about 3 significant digits).
    F16,
}

impl StoreDtype {
    fn dtype(self) -> Dtype {
        match self {
            StoreDtype::F32 => Dtype::F32,
            StoreDtype::F16 => Dtype::F16,
        }
    }

    fn encode(self, name: &str, tensor: &HostTensor) -> Result<Vec<u8>> {
        let values = tensor.data();
        match self {
            StoreDtype::F32 => Ok(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
            StoreDtype::F16 => f16_le_bytes(values).map_err(|v| {
                Error::invalid(
                    "save_weights",
                    format!("tensor `{name}`: {v} is outside the f16 range (±65504); store as F32"),
                )
            }),
        }
    }
}

/// `values` as little-endian f16, each rounded to nearest. NaN and Inf are kept as given; a
/// finite value that f16 would turn into Inf is refused (`Err` holds the first), since no
/// writer of f16 here may change a value beyond rounding.
pub(crate) fn f16_le_bytes(values: &[f32]) -> std::result::Result<Vec<u8>, f32> {
    let mut bytes = Vec::with_capacity(2 * values.len());
    for &v in values {
        let h = f16::from_f32(v);
        if v.is_finite() && h.is_infinite() {
            return Err(v);
        }
        bytes.extend_from_slice(&h.to_le_bytes());
    }
    Ok(bytes)
}

/// An integer tensor (indices, parents, faces) for [`save_weights_with_indices`]: a shape and its
/// row-major values, stored as `I64`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IndexTensor {
    shape: Vec<usize>,
    values: Vec<i64>,
}

impl IndexTensor {
    /// An integer tensor from its shape and row-major values; fails if the count does not match.
    pub fn new(shape: &[usize], values: Vec<i64>) -> Result<Self> {
        if numel(shape) != values.len() {
            return Err(Error::shape(
                "IndexTensor::new",
                format!("shape {shape:?} holds {} elements but {} were given", numel(shape), values.len()),
            ));
        }
        Ok(Self { shape: shape.to_vec(), values })
    }

    /// The shape, outermost axis first.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The row-major values.
    pub fn values(&self) -> &[i64] {
        &self.values
    }
}

/// Writes `tensors` (name → tensor, PyTorch layout) as a safetensors file at `path` with `config`
/// serialised as JSON under [`CONFIG_KEY`].
///
/// The file is written to a temporary file in the same directory, synced, then renamed over
/// `path`, so a reader never sees a half-written file and a failed save leaves `path` untouched.
/// Values are stored as given (NaN included); with [`StoreDtype::F16`] a finite value beyond the
/// f16 range is an [`Error::InvalidArgument`].
pub fn save_weights<C: Serialize + ?Sized>(
    path: impl AsRef<Path>,
    tensors: &BTreeMap<String, HostTensor>,
    config: &C,
    dtype: StoreDtype,
) -> Result<()> {
    save_weights_with_indices(path, tensors, &BTreeMap::new(), config, dtype)
}

/// Like [`save_weights`], with integer tensors `indices` (stored as `I64`) beside the float
/// `tensors` (stored as `dtype`). A name in both maps is an [`Error::InvalidArgument`].
pub fn save_weights_with_indices<C: Serialize + ?Sized>(
    path: impl AsRef<Path>,
    tensors: &BTreeMap<String, HostTensor>,
    indices: &BTreeMap<String, IndexTensor>,
    config: &C,
    dtype: StoreDtype,
) -> Result<()> {
    let path = path.as_ref();
    if let Some(name) = indices.keys().find(|name| tensors.contains_key(*name)) {
        return Err(Error::invalid(
            "save_weights",
            format!("tensor `{name}` is given both as a float and as an integer tensor"),
        ));
    }
    let config_json = serde_json::to_string(config).map_err(|e| Error::Config {
        path: path.to_path_buf(),
        message: format!("cannot serialise the config: {e}"),
    })?;
    let format_error = |e: SafeTensorError| Error::WeightFormat {
        path: path.to_path_buf(),
        message: format!("cannot serialise: {e}"),
    };
    let mut encoded = tensors
        .iter()
        .map(|(name, tensor)| Ok((name.as_str(), dtype.dtype(), tensor.shape(), dtype.encode(name, tensor)?)))
        .collect::<Result<Vec<_>>>()?;
    encoded.extend(indices.iter().map(|(name, t)| {
        (name.as_str(), Dtype::I64, t.shape(), t.values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }));
    let views = encoded
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.to_vec(), bytes).map(|view| (*name, view))
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(format_error)?;
    let metadata = HashMap::from([(CONFIG_KEY.to_owned(), config_json)]);
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(format_error)?;
    crate::files::write_atomically(path, &bytes)
}

/// The whole-model file in the weights folder: the trained `duethoi-small` (`weights/README.md`).
pub const DEFAULT_MODEL_FILE: &str = "duethoi-small.safetensors";

/// The shipped procedural hand rig, relative to the weights folder.
pub const DEFAULT_HAND_RIG: &str = "hand/duethoi_right.safetensors";

/// The text encoder's folder, relative to the weights folder.
pub const TEXT_ENCODER_DIR: &str = "text";
/// The text encoder's weight file in [`TEXT_ENCODER_DIR`].
pub const TEXT_WEIGHTS_FILE: &str = "minilm-l6-v2.safetensors";
/// The text encoder's tokenizer in [`TEXT_ENCODER_DIR`].
pub const TOKENIZER_FILE: &str = "tokenizer.json";

/// The hand rig to load: `rig` if given, else the shipped one ([`DEFAULT_HAND_RIG`]) in the
/// weights folder `weights` (by default [`default_dir`]).
pub fn hand_rig_path(rig: Option<&Path>, weights: Option<&Path>) -> PathBuf {
    match rig {
        Some(rig) => rig.to_path_buf(),
        None => weights.map_or_else(default_dir, Path::to_path_buf).join(DEFAULT_HAND_RIG),
    }
}

/// The folder with the shipped weights: `$DUETHOI_WEIGHTS` if set, otherwise this checkout's
/// `weights/` (where `text/`, `hand/` and the model files live).
pub fn default_dir() -> PathBuf {
    std::env::var_os("DUETHOI_WEIGHTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/weights")))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    /// The whole-slice conversion of an aligned tensor and the element-wise path of a
    /// misaligned one give the same bits, for every float dtype the engine loads.
    #[test]
    fn float_tensors_decode_the_same_aligned_or_not() {
        use super::{float_decoder, Dtype};
        use half::{bf16, f16};
        let values = [0.0f32, -0.0, -1.5, 3.25, 65504.0, 1e-7, -2e-5, 1e30, f32::INFINITY];
        let le = |bytes: Vec<u8>| {
            // Offset by one byte: a tensor that cannot be viewed in place.
            let mut shifted = vec![0u8];
            shifted.extend_from_slice(&bytes);
            (bytes, shifted)
        };
        let cases = [
            (Dtype::F32, le(values.iter().flat_map(|v| v.to_le_bytes()).collect())),
            (Dtype::F16, le(values.iter().flat_map(|&v| f16::from_f32(v).to_le_bytes()).collect())),
            (Dtype::BF16, le(values.iter().flat_map(|&v| bf16::from_f32(v).to_le_bytes()).collect())),
        ];
        for (dtype, (aligned, shifted)) in cases {
            let decode = float_decoder(dtype).expect("a float dtype");
            let (a, b) = (decode(&aligned), decode(&shifted[1..]));
            assert_eq!(a.len(), values.len(), "{dtype:?}");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{dtype:?}");
            if dtype == Dtype::F32 {
                assert_eq!(bits(&a), bits(&values), "f32 decodes to itself");
            }
        }
    }

    #[test]
    fn the_hand_rig_is_the_given_file_or_the_shipped_one_in_the_weights_folder() {
        let given = Path::new("/data/mano_right.safetensors");
        assert_eq!(super::hand_rig_path(Some(given), Some(Path::new("/w"))), given);
        assert_eq!(
            super::hand_rig_path(None, Some(Path::new("/w"))),
            Path::new("/w/hand/duethoi_right.safetensors")
        );
        assert_eq!(super::hand_rig_path(None, None), super::default_dir().join(super::DEFAULT_HAND_RIG));
    }
}
