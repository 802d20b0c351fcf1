//! The engine's one error type. Every fallible public function returns [`Result`]; each variant
//! carries the context a user needs to fix the input (which file, which tensor, which shape).

use std::path::PathBuf;

/// Result alias used across the engine.
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can go wrong in the engine, by cause.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Tensor shapes that do not fit the operation (op name, what was expected, what was given).
    #[error("{op}: {message}")]
    Shape { op: &'static str, message: String },

    /// An argument outside its valid range (for example 0 attention heads, a dim that heads do not divide).
    #[error("{what}: {message}")]
    InvalidArgument { what: &'static str, message: String },

    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A weight file that is not valid safetensors (truncated, corrupt header, bad offsets).
    #[error("{}: not a valid safetensors file: {message}", path.display())]
    WeightFormat { path: PathBuf, message: String },

    /// A weight file whose tensors do not match what the model expects; lists every problem at once.
    #[error("{}: the weights do not match the model:\n{}", path.display(), problems.join("\n"))]
    WeightMismatch { path: PathBuf, problems: Vec<String> },

    /// A weight file whose embedded config is missing or malformed.
    #[error("{}: config: {message}", path.display())]
    Config { path: PathBuf, message: String },

    /// No GPU adapter could be found or the device could not be created.
    #[error("GPU unavailable: {0}")]
    GpuUnavailable(String),

    /// A GPU device that lacks a feature or limit the engine needs (for `from_wgpu`).
    #[error("GPU device does not meet the engine's requirements: {0}")]
    GpuRequirements(String),

    /// A GPU operation failed at run time (mapping a buffer, a lost device).
    #[error("GPU error: {0}")]
    Gpu(String),

    /// An OBJ file that cannot be read as a triangle mesh (`line` counts from 1; `None` when the
    /// problem is the file as a whole, such as having no faces).
    #[error("{}: {}{message}", path.display(), line.map(|l| format!("line {l}: ")).unwrap_or_default())]
    ObjFormat { path: PathBuf, line: Option<usize>, message: String },

    /// A user object's file (its JSON joint spec or one of its part meshes) that does not define
    /// a valid object.
    #[error("{}: {problem}", path.display())]
    ObjectFile { path: PathBuf, problem: crate::object::ObjectProblem },

    /// A generation request that cannot be run: its index in the batch (from 0), the field at
    /// fault and what is wrong with it.
    #[error("request {index}: {field}: {message}")]
    InvalidRequest { index: usize, field: &'static str, message: String },

    /// A motion file (`duethoi.motion/1`) that cannot be read: malformed JSON, a missing or
    /// unknown field, or values that do not form a motion.
    #[error("{}: not a valid duethoi.motion/1 file: {message}", path.display())]
    MotionFormat { path: PathBuf, message: String },

    /// An object built in code that is not valid (its name, then what is wrong).
    #[error("object '{object}': {problem}")]
    InvalidObject { object: String, problem: crate::object::ObjectProblem },

    /// A size above one of the engine's resource limits ([`crate::limits`]): what was given
    /// (a config field, an option, a file), its value, the limit and the constant that sets it.
    #[error(
        "{what} = {value} is above the limit of {max} (duethoi::limits::{limit} in src/limits.rs; \
         raise it there if you need more)"
    )]
    Limit { what: String, value: String, max: String, limit: &'static str },

    /// Work that would need more memory than the system has available ([`crate::limits::check_memory`]).
    #[error("{what} needs about {needed_mib} MiB, but only {available_mib} MiB of memory is available")]
    OutOfMemory { what: String, needed_mib: u64, available_mib: u64 },

    /// The run was stopped by SIGINT or SIGTERM (Ctrl-C) before it finished; what it had
    /// written was removed.
    #[error("interrupted: {0}")]
    Interrupted(String),
}

impl Error {
    pub(crate) fn shape(op: &'static str, message: impl Into<String>) -> Self {
        Error::Shape { op, message: message.into() }
    }

    pub(crate) fn invalid(what: &'static str, message: impl Into<String>) -> Self {
        Error::InvalidArgument { what, message: message.into() }
    }
}
