//! Typed errors of lcbc-core.
//!
//! One top-level [`Error`] with three families: [`RuntimeError`] (finding and
//! loading the ONNX Runtime shared library), [`BundleError`] (a wrong or damaged
//! bundle, always naming the file and the field) and the run-time variants
//! (bad inputs, inference failures, bad configuration). The Python binding maps
//! each family onto one exception class.
//!
//! The error enums are `#[non_exhaustive]`: a later version may add a variant
//! without a breaking release, so a `match` outside this crate needs a `_`
//! arm. [`crate::Reason`], the reason code of a decision, is exhaustive on
//! purpose: a controller that matches on it should fail to compile when a
//! new reason appears.

use std::path::PathBuf;

/// Result alias of lcbc-core.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Any error of lcbc-core.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// ONNX Runtime could not be found or loaded.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The bundle is wrong or damaged.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// An input (frame, proprio, action, batch) has the wrong size or value.
    #[error("invalid input `{what}`: {reason}")]
    InvalidInput {
        /// Which input.
        what: String,
        /// What is wrong with it.
        reason: String,
        /// Whether it holds NaN or Inf ([`crate::Reason::NonFiniteInput`]).
        non_finite: bool,
    },
    /// ONNX Runtime failed while running a model.
    #[error("inference failed in `{model}`: {message}")]
    Inference {
        /// The model role (`encoder`, `dynamics`, `barrier`, `policy`).
        model: &'static str,
        /// ONNX Runtime's message.
        message: String,
    },
    /// A model returned an output of a shape other than the bundle declares.
    #[error("model `{model}` returned `{output}` with {got} values, expected {expected}")]
    OutputShape {
        /// The model role.
        model: &'static str,
        /// The output name.
        output: String,
        /// Number of values expected.
        expected: usize,
        /// Number of values returned.
        got: usize,
    },
    /// The monitor or runtime configuration is invalid.
    #[error("invalid configuration `{field}`: {reason}")]
    Config {
        /// The configuration field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

impl Error {
    pub(crate) fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            what: what.into(),
            reason: reason.into(),
            non_finite: false,
        }
    }

    /// An [`Error::InvalidInput`] with `non_finite` set.
    pub(crate) fn non_finite_input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            what: what.into(),
            reason: reason.into(),
            non_finite: true,
        }
    }
}

/// Finding or loading the ONNX Runtime shared library failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RuntimeError {
    /// `ORT_DYLIB_PATH` names a path that does not exist.
    #[error("ORT_DYLIB_PATH is set to `{path}`, which does not exist; point it at libonnxruntime or the folder holding it (e.g. .../site-packages/onnxruntime/capi) or unset it to use the installed `onnxruntime` Python package")]
    EnvPathMissing {
        /// The value of `ORT_DYLIB_PATH`.
        path: PathBuf,
    },
    /// `ORT_DYLIB_PATH` (`env_var`) or an explicit library path names a folder
    /// that holds no ONNX Runtime library (nor does its `capi/` subfolder).
    #[error("{} `{path}`, a folder that holds no ONNX Runtime library (libonnxruntime.so*, libonnxruntime*.dylib or onnxruntime.dll), nor does its capi/ folder; point it at the library or at the folder holding it (e.g. .../site-packages/onnxruntime/capi)", dir_subject(.env_var))]
    NoLibraryInDir {
        /// The folder.
        path: PathBuf,
        /// Whether the folder came from `ORT_DYLIB_PATH` (else from an explicit path).
        env_var: bool,
    },
    /// A library path given explicitly does not exist.
    #[error("ONNX Runtime library `{path}` does not exist")]
    PathMissing {
        /// The path.
        path: PathBuf,
    },
    /// No library was found anywhere.
    #[error("ONNX Runtime not found: set ORT_DYLIB_PATH to libonnxruntime's path, or run `pip install onnxruntime==1.31.1` in the Python environment on PATH (or the active $VIRTUAL_ENV); searched: {searched}")]
    NotFound {
        /// What was searched, for the message.
        searched: String,
    },
    /// The library exists but could not be loaded (wrong file, wrong version, ...).
    #[error("could not load ONNX Runtime from `{path}`: {message} (install onnxruntime==1.31.1 or set ORT_DYLIB_PATH to a compatible libonnxruntime)")]
    Load {
        /// The library path.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// A different library was requested after one was already loaded in this process.
    #[error("ONNX Runtime is already loaded from `{loaded}` in this process; cannot switch to `{requested}`")]
    AlreadyLoaded {
        /// The library loaded first.
        loaded: PathBuf,
        /// The library requested now.
        requested: PathBuf,
    },
    /// Creating the ONNX Runtime environment failed.
    #[error("could not create the ONNX Runtime environment: {0}")]
    Environment(String),
    /// The requested execution provider is not in the loaded library, or
    /// registering it failed (no device, missing CUDA libraries).
    #[error("the {provider} execution provider is not usable with ONNX Runtime at {}: {reason}; for CUDA install the onnxruntime-gpu wheel (and the CUDA and cuDNN libraries it needs) instead of onnxruntime, or run on the CPU (--provider cpu)", library.display())]
    Provider {
        /// The provider asked for (`cuda`).
        provider: &'static str,
        /// The loaded library.
        library: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// The start of [`RuntimeError::NoLibraryInDir`]'s message.
fn dir_subject(env_var: &bool) -> &'static str {
    if *env_var {
        "ORT_DYLIB_PATH is set to"
    } else {
        "the ONNX Runtime library path is"
    }
}

/// A bundle failed its checks. Every variant names the file and the field.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BundleError {
    /// The bundle folder does not exist or is not a folder.
    #[error(
        "bundle folder `{path}` does not exist or is not a folder (lcbc-core opens folders; a \
         shipped bundle's name such as `pendulum` is resolved by lcbc-eval's \
         `bundles::Search::locate`, as the CLI and Python do)"
    )]
    NotAFolder {
        /// The path given.
        path: PathBuf,
    },
    /// A file the bundle needs is missing or unreadable.
    #[error("bundle file `{file}` is missing or unreadable: {message}")]
    MissingFile {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        message: String,
    },
    /// A file is empty.
    #[error("bundle file `{file}` is empty")]
    EmptyFile {
        /// The file.
        file: PathBuf,
    },
    /// A file is not a regular file (after symlinks): a FIFO, a device, a
    /// folder. It is refused without being read.
    #[error("bundle file `{file}` is not a regular file (a FIFO, device or folder is never read)")]
    NotARegularFile {
        /// The file.
        file: PathBuf,
    },
    /// A file is larger than its limit (see [`crate::bundle`], "Limits").
    #[error("bundle file `{file}` has {size} bytes, more than the limit of {limit}")]
    TooLarge {
        /// The file.
        file: PathBuf,
        /// Its size (or the bytes read before the limit was passed).
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A JSON file does not parse.
    #[error("`{file}` is not valid JSON: {message}")]
    Json {
        /// The file.
        file: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A required manifest field is absent.
    #[error("`{file}`: missing field `{field}`")]
    MissingField {
        /// The file.
        file: PathBuf,
        /// Dotted path of the field.
        field: String,
    },
    /// A manifest field has the wrong type or value.
    #[error("`{file}`: field `{field}` is invalid: {reason}")]
    InvalidField {
        /// The file.
        file: PathBuf,
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The manifest's format version is not supported.
    #[error("`{file}`: format_version {found} is not supported (this build reads {supported})")]
    UnsupportedVersion {
        /// The file.
        file: PathBuf,
        /// The version found.
        found: i64,
        /// The version supported.
        supported: u32,
    },
    /// The env id is not one lcbc knows.
    #[error("`{file}`: field `env.id` is `{found}`, expected one of \"pendulum\", \"dubins\"")]
    UnknownEnv {
        /// The file.
        file: PathBuf,
        /// The id found.
        found: String,
    },
    /// A file's sha256 differs from the manifest.
    #[error("`{file}`: sha256 {actual} does not match manifest field `files.{name}` = {expected}")]
    HashMismatch {
        /// The file.
        file: PathBuf,
        /// The manifest key.
        name: String,
        /// The manifest's hash.
        expected: String,
        /// The file's hash.
        actual: String,
    },
    /// ONNX Runtime could not parse the model file.
    #[error("`{file}` is not a loadable ONNX model: {message}")]
    BadModel {
        /// The file.
        file: PathBuf,
        /// ONNX Runtime's message.
        message: String,
    },
    /// A model's inputs or outputs differ from the manifest.
    #[error("`{file}`: {field} {reason}")]
    Signature {
        /// The model file.
        file: PathBuf,
        /// Which manifest field (e.g. `models.barrier.outputs[0].shape`).
        field: String,
        /// What differs.
        reason: String,
    },
    /// The parity set is malformed.
    #[error("`{file}`: parity field `{field}` is invalid: {reason}")]
    Parity {
        /// The parity file.
        file: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}
