//! Typed errors of the policy crate: a checkpoint problem
//! ([`policy_infer::CheckpointError`], naming the file and what was wrong with it) or a
//! candle operation that failed.

pub use policy_infer::CheckpointError;

/// What can go wrong building, training, saving or loading a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A checkpoint could not be read, checked or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A candle operation failed (shapes, dtypes).
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Result with [`PolicyError`].
pub type Result<T> = std::result::Result<T, PolicyError>;
