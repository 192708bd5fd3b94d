//! Errors of loading and running a policy. Every variant names the file, field or tensor it is
//! about, so a bad checkpoint is diagnosed from the message alone.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: invalid JSON at line {line}, column {column}: {message}", path.display())]
    Json {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    /// A configuration value is out of range or inconsistent with another one.
    #[error("{}config field `{field}`: {message}", display_prefix(path))]
    Config {
        path: Option<PathBuf>,
        field: String,
        message: String,
    },
    #[error("{}: normalization field `{field}`: {message}", path.display())]
    Normalization {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// The file is not a readable safetensors file (truncated, bad header, ...).
    #[error("{}: not a valid safetensors file: {message}", path.display())]
    Weights { path: PathBuf, message: String },
    #[error("{}: missing tensor `{tensor}` (expected shape {expected:?})", path.display())]
    MissingTensor {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
    },
    #[error("{}: unexpected tensor `{tensor}` (shape {shape:?}) not used by this config", path.display())]
    UnexpectedTensor {
        path: PathBuf,
        tensor: String,
        shape: Vec<usize>,
    },
    #[error("{}: tensor `{tensor}` has shape {found:?}, expected {expected:?}", path.display())]
    ShapeMismatch {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{}: tensor `{tensor}` has unsupported dtype {dtype} (supported: F32, F16, BF16)", path.display())]
    UnsupportedDtype {
        path: PathBuf,
        tensor: String,
        dtype: String,
    },
    /// A field of a lerobot checkpoint (or of ours, on export) that the other side cannot run or
    /// represent; `field` is the field's (or tensor's) name in that file.
    #[error("{}: `{field}`: {message}", path.display())]
    Interop {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// NaN or infinity in weights or in a warm-up output.
    #[error("non-finite values in {what}")]
    NonFinite { what: String },
    /// A caller's input tensor has the wrong shape.
    #[error("input `{input}`: {message}")]
    Input { input: String, message: String },
    #[error("{context}: {source}")]
    Candle {
        context: String,
        #[source]
        source: candle_core::Error,
    },
}

fn display_prefix(path: &Option<PathBuf>) -> String {
    match path {
        Some(p) => format!("{}: ", p.display()),
        None => String::new(),
    }
}

impl PolicyError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        PolicyError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn json(path: impl Into<PathBuf>, e: &serde_json::Error) -> Self {
        PolicyError::Json {
            path: path.into(),
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        }
    }

    pub(crate) fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        PolicyError::Config {
            path: None,
            field: field.into(),
            message: message.into(),
        }
    }

    /// Attaches the config file to a validation error.
    pub(crate) fn in_file(self, file: impl Into<PathBuf>) -> Self {
        match self {
            PolicyError::Config { field, message, .. } => PolicyError::Config {
                path: Some(file.into()),
                field,
                message,
            },
            other => other,
        }
    }
}

impl PolicyError {
    /// Names the checkpoint folder in an error of building the networks from it.
    pub(crate) fn in_dir(self, dir: &std::path::Path) -> Self {
        match self {
            PolicyError::Candle { context, source } => PolicyError::Candle {
                context: format!("{}: {context}", dir.display()),
                source,
            },
            other => other,
        }
    }
}

/// Adds what was being done to a candle error.
pub(crate) trait CandleContext<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, PolicyError>;
}

impl<T> CandleContext<T> for candle_core::Result<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, PolicyError> {
        self.map_err(|source| PolicyError::Candle {
            context: context(),
            source,
        })
    }
}

impl From<candle_core::Error> for PolicyError {
    fn from(source: candle_core::Error) -> Self {
        PolicyError::Candle {
            context: "candle".to_string(),
            source,
        }
    }
}
