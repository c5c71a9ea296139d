//! Errors of the generator. Nothing in the generator panics on user input:
//! every problem with a model becomes a [`Diagnostic`] naming the ONNX node and
//! its operator, and all problems found in one stage are reported together.

use std::fmt;
use std::path::PathBuf;

/// One problem with the model, located at a node where possible.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// ONNX node name (or a synthesised `#index` when the node has none).
    pub node: Option<String>,
    /// ONNX operator type of that node.
    pub op: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl Diagnostic {
    /// A problem not tied to one node (inputs, outputs, resolution).
    pub fn model(message: impl Into<String>) -> Self {
        Diagnostic { node: None, op: None, message: message.into() }
    }

    /// A problem at a node.
    pub fn node(node: &str, op: &str, message: impl Into<String>) -> Self {
        Diagnostic { node: Some(node.to_string()), op: Some(op.to_string()), message: message.into() }
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.node, &self.op) {
            (Some(n), Some(op)) => write!(f, "node '{n}' ({op}): {}", self.message),
            (Some(n), None) => write!(f, "node '{n}': {}", self.message),
            _ => write!(f, "{}", self.message),
        }
    }
}

/// Why generation failed.
#[derive(Debug)]
pub enum Error {
    /// Reading or writing a file failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid ONNX protobuf.
    Decode {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        message: String,
    },
    /// The model has problems; all of them, in graph order.
    Model(Vec<Diagnostic>),
    /// The builder configuration is invalid (for example the resolution).
    Config(String),
    /// Rendering the output templates failed.
    Template(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Decode { path, message } => write!(f, "{}: not a valid ONNX model: {message}", path.display()),
            Error::Model(diags) => {
                write!(f, "{} problem(s) in the model:", diags.len())?;
                for d in diags {
                    write!(f, "\n  - {d}")?;
                }
                Ok(())
            }
            Error::Config(m) => write!(f, "invalid configuration: {m}"),
            Error::Template(m) => write!(f, "template rendering failed: {m}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl From<Diagnostic> for Error {
    fn from(d: Diagnostic) -> Self {
        Error::Model(vec![d])
    }
}

/// Result of the generator.
pub type Result<T> = std::result::Result<T, Error>;

/// Collects diagnostics of a stage so they are reported together.
#[derive(Debug, Default)]
pub struct Diagnostics(Vec<Diagnostic>);

impl Diagnostics {
    /// Record a problem.
    pub fn push(&mut self, d: Diagnostic) {
        self.0.push(d);
    }

    /// Keep the value of `r`, or record its error and return `None`.
    pub fn take<T>(&mut self, r: std::result::Result<T, Diagnostic>) -> Option<T> {
        match r {
            Ok(v) => Some(v),
            Err(d) => {
                self.0.push(d);
                None
            }
        }
    }

    /// `Ok(v)` when nothing was recorded, else all the problems.
    pub fn finish<T>(self, v: T) -> Result<T> {
        if self.0.is_empty() {
            Ok(v)
        } else {
            Err(Error::Model(self.0))
        }
    }
}
