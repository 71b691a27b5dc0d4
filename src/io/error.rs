//! One error type for every reader and writer: it always names the file, and
//! where inside it the problem is (line, byte offset or key).

use std::fmt;
use std::path::{Path, PathBuf};

/// Where inside a file a problem was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    /// The file as a whole (e.g. a missing required entry).
    File,
    /// 1-based line of a text file.
    Line(usize),
    /// 0-based byte offset of a binary file.
    Byte(usize),
    /// A key path in a structured file, e.g. `camera_matrix.data`.
    Key(String),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File => Ok(()),
            Location::Line(n) => write!(f, "line {n}: "),
            Location::Byte(n) => write!(f, "byte offset {n}: "),
            Location::Key(k) => write!(f, "key `{k}`: "),
        }
    }
}

/// A malformed input, before the file name is known (parsers work on bytes).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{location}{message}")]
pub struct ParseError {
    pub location: Location,
    pub message: String,
}

impl ParseError {
    pub fn new(location: Location, message: impl Into<String>) -> Self {
        Self { location, message: message.into() }
    }

    pub fn at_line(line: usize, message: impl Into<String>) -> Self {
        Self::new(Location::Line(line), message)
    }

    pub fn at_byte(offset: usize, message: impl Into<String>) -> Self {
        Self::new(Location::Byte(offset), message)
    }

    pub fn at_key(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(Location::Key(key.into()), message)
    }

    pub fn in_file(message: impl Into<String>) -> Self {
        Self::new(Location::File, message)
    }

    /// Attaches the file the bytes came from.
    pub fn in_path(self, path: &Path) -> Error {
        Error::Malformed { path: path.to_path_buf(), error: self }
    }
}

/// An error reading or writing a file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {error}", path.display())]
    Malformed { path: PathBuf, error: ParseError },
    #[error("{}: {source}", path.display())]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{}: {message}", dir.display())]
    FrameDirectory { dir: PathBuf, message: String },
}

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Reads a whole file, naming it in the error.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads a whole UTF-8 text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes)
        .map_err(|e| ParseError::at_byte(e.utf8_error().valid_up_to(), "not valid UTF-8 text").in_path(path))
}

/// Writes a file atomically enough for tools: to a temporary sibling, then rename,
/// so a reader never sees half a file.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
