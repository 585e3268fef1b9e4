//! Typed errors of checkpoint reading and policy inference: every problem names the
//! file and what was wrong with it.

use std::path::PathBuf;

/// What can go wrong reading, checking or writing a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file could not be read or written.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause (in the message, not chained, so it prints once).
        cause: std::io::Error,
    },
    /// The JSON metadata is not a checkpoint of this format.
    #[error("{}: bad checkpoint metadata: {msg}", path.display())]
    Metadata {
        /// The metadata file.
        path: PathBuf,
        /// What was wrong.
        msg: String,
    },
    /// The weights file is shorter or longer than the metadata says.
    #[error(
        "{}: weights file is {actual} bytes but the metadata says {expected}: truncated or torn write, re-save the checkpoint",
        path.display()
    )]
    Truncated {
        /// The weights file.
        path: PathBuf,
        /// Bytes recorded in the metadata.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// The weights file does not match the checksum in the metadata.
    #[error("{}: checksum {actual} does not match the metadata's {expected}: corrupt weights", path.display())]
    Checksum {
        /// The weights file.
        path: PathBuf,
        /// Checksum recorded in the metadata.
        expected: String,
        /// Checksum of the file.
        actual: String,
    },
    /// The weights file is not valid safetensors.
    #[error("{}: not a valid safetensors file: {msg}", path.display())]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// The decoder's message.
        msg: String,
    },
    /// A tensor is missing or has the wrong shape or element type.
    #[error("{}: tensor `{name}`: {msg}", path.display())]
    Tensor {
        /// The weights file.
        path: PathBuf,
        /// Tensor name.
        name: String,
        /// What was wrong (missing, shape, element type).
        msg: String,
    },
    /// The checkpoint was trained with another observation layout version.
    #[error(
        "{}: trained with observation layout version {found}, this build reads versions 2 to {expected}: retrain the policy or use a build with that layout",
        path.display()
    )]
    LayoutVersion {
        /// The metadata file.
        path: PathBuf,
        /// Version in the checkpoint.
        found: u32,
        /// `flock::obs::OBS_LAYOUT_VERSION` (the newest version this build reads).
        expected: u32,
    },
    /// The scenario's observation length differs from the checkpoint's.
    #[error(
        "{}: expects observations of length {found}, scenario `{scenario}` gives {expected} (its K neighbours or R rays differ from training)",
        path.display()
    )]
    ObsLen {
        /// The metadata file.
        path: PathBuf,
        /// Length in the checkpoint.
        found: usize,
        /// Length of the scenario's layout.
        expected: usize,
        /// Scenario name.
        scenario: String,
    },
}

/// Result with [`CheckpointError`].
pub type Result<T> = std::result::Result<T, CheckpointError>;
