//! Typed errors of the model crate.
//!
//! Configuration errors always name the file, the key (a dotted path such as
//! `sensing.d_com_m`) and what was expected, so a typo or an out-of-range value
//! is found without reading the source.

use std::path::PathBuf;

/// An error in a configuration file or value.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or has an unknown key, a missing key or a wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// The parser's message (it names the key and the line).
        message: String,
    },
    /// A value parsed but is outside its allowed range or inconsistent with another.
    #[error("{file}: key `{key}`: {message}")]
    Invalid {
        /// The file (or `<inline>` for configs built in code).
        file: PathBuf,
        /// Dotted path of the offending key.
        key: String,
        /// What is wrong and what is allowed.
        message: String,
    },
}

impl ConfigError {
    /// Builds an [`ConfigError::Invalid`] for `key` in `file`.
    pub fn invalid(
        file: impl Into<PathBuf>,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            file: file.into(),
            key: key.into(),
            message: message.into(),
        }
    }

    /// Replaces the file name of this error (used when a config built from text is
    /// attributed to the file it came from).
    pub fn with_file(self, new_file: impl Into<PathBuf>) -> Self {
        let f = new_file.into();
        match self {
            Self::Io { source, .. } => Self::Io { file: f, source },
            Self::Parse { message, .. } => Self::Parse { file: f, message },
            Self::Invalid { key, message, .. } => Self::Invalid {
                file: f,
                key,
                message,
            },
        }
    }
}

/// Checks helpers used by every config's `validate`.
pub(crate) struct Check<'a> {
    pub file: &'a std::path::Path,
}

impl Check<'_> {
    /// `lo <= v <= hi` and finite.
    pub fn range(&self, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(ConfigError::invalid(
                self.file,
                key,
                format!("must be a finite number in [{lo}, {hi}], got {v}"),
            ))
        }
    }

    /// `v > 0` and finite.
    pub fn positive(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(ConfigError::invalid(
                self.file,
                key,
                format!("must be a finite number > 0, got {v}"),
            ))
        }
    }

    /// Integer range check.
    pub fn range_usize(
        &self,
        key: &str,
        v: usize,
        lo: usize,
        hi: usize,
    ) -> Result<(), ConfigError> {
        if v >= lo && v <= hi {
            Ok(())
        } else {
            Err(ConfigError::invalid(
                self.file,
                key,
                format!("must be an integer in [{lo}, {hi}], got {v}"),
            ))
        }
    }
}

/// Reads and parses a strict TOML file into `T` (which should use
/// `#[serde(deny_unknown_fields)]`).
pub(crate) fn load_toml<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
) -> Result<T, ConfigError> {
    parse_toml(&read_text(path)?, path)
}

/// Reads a config file's text; an error names the file.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// Parses strict TOML text; `path` is used in error messages only.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &std::path::Path,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: path.to_path_buf(),
        message: e.to_string().trim_end().replace('\n', " | "),
    })
}
