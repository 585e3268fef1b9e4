//! Typed errors of the `wire` crate.
//!
//! [`DecodeError`] is what a receiver gets for a payload it cannot trust; every variant names the
//! message type and, where there is one, the field. [`WireError`] covers everything else: key
//! names, endpoints, zenoh configuration and session opening.

use thiserror::Error;

/// Why a payload could not be decoded into a message.
///
/// `message` is the Rust type name of the message being decoded (`"StateBatchMsg"`, ...);
/// `field` is the field as written in the layout table of the crate docs (`"states.attitude_wxyz"`
/// for a field of one drone inside a batch).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DecodeError {
    /// The first two bytes are not `b"ST"`.
    #[error("{message}: bad magic {got:02x?}, expected \"ST\" (54 53)")]
    BadMagic {
        /// Message type being decoded.
        message: &'static str,
        /// The two bytes found.
        got: [u8; 2],
    },
    /// The version byte is not [`crate::WIRE_VERSION`].
    #[error("{message}: wire version {got}, this build speaks version {expected}")]
    WrongVersion {
        /// Message type being decoded.
        message: &'static str,
        /// Version byte found.
        got: u8,
        /// Version this build understands.
        expected: u8,
    },
    /// The kind byte belongs to another message type.
    #[error("{message}: message kind {got}, expected {expected}")]
    WrongKind {
        /// Message type being decoded.
        message: &'static str,
        /// Kind byte found.
        got: u8,
        /// Kind of `message`.
        expected: u8,
    },
    /// The payload ends before `field` (or, for a list or string, before the items its count
    /// announces). Raised before anything is allocated from that count.
    #[error(
        "{message}: truncated at field `{field}`: needs {needed} more bytes, {available} left"
    )]
    Truncated {
        /// Message type being decoded.
        message: &'static str,
        /// Field that did not fit.
        field: &'static str,
        /// Bytes the field needs from the current offset (saturated at `usize::MAX`).
        needed: usize,
        /// Bytes left from the current offset.
        available: usize,
    },
    /// Bytes remain after the last field.
    #[error("{message}: {extra} trailing bytes after the last field")]
    TrailingBytes {
        /// Message type being decoded.
        message: &'static str,
        /// Number of unread bytes.
        extra: usize,
    },
    /// An `f64` field is NaN or infinite.
    #[error("{message}: field `{field}` is not finite ({value})")]
    NonFinite {
        /// Message type being decoded.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// The value read.
        value: f64,
    },
    /// An enum tag (or an `Option` flag) has no meaning.
    #[error("{message}: field `{field}` has unknown tag {tag}")]
    UnknownTag {
        /// Message type being decoded.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Tag byte found.
        tag: u8,
    },
    /// A string field is not valid UTF-8.
    #[error("{message}: field `{field}` is not valid UTF-8")]
    InvalidUtf8 {
        /// Message type being decoded.
        message: &'static str,
        /// Offending field.
        field: &'static str,
    },
    /// A `bool` byte is neither 0 nor 1.
    #[error("{message}: field `{field}` is a bool but holds {value} (expected 0 or 1)")]
    InvalidBool {
        /// Message type being decoded.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Byte found.
        value: u8,
    },
    /// A quaternion's norm differs from 1 by more than [`crate::QUATERNION_NORM_TOLERANCE`].
    #[error("{message}: field `{field}` is not a unit quaternion (norm {norm})")]
    NotUnitQuaternion {
        /// Message type being decoded.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Norm found.
        norm: f64,
    },
}

/// Errors of key building, endpoint parsing and zenoh session set-up.
#[derive(Debug, Error)]
pub enum WireError {
    /// A key prefix or swarm name cannot be used as one key-expression chunk.
    #[error("invalid {what} name {name:?}: {reason}")]
    InvalidName {
        /// `"prefix"` or `"swarm"`.
        what: &'static str,
        /// The name given.
        name: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// An endpoint string is not `<protocol>/<address>` with a supported protocol.
    #[error("invalid endpoint {endpoint:?}: {reason}")]
    InvalidEndpoint {
        /// The endpoint given.
        endpoint: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A session mode other than `peer`, `client` or `router`.
    #[error("invalid zenoh mode {mode:?}: expected \"peer\", \"client\" or \"router\"")]
    InvalidMode {
        /// The mode given.
        mode: String,
    },
    /// The zenoh configuration file could not be read or parsed.
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile {
        /// Path of the file.
        path: String,
        /// zenoh's error message.
        reason: String,
    },
    /// zenoh refused a configuration value.
    #[error("zenoh config key `{key}` = {value}: {reason}")]
    Config {
        /// Configuration key (`"listen/endpoints"`, ...).
        key: &'static str,
        /// The JSON5 value that was set.
        value: String,
        /// zenoh's error message.
        reason: String,
    },
    /// zenoh could not open the session (e.g. a listen port already in use).
    #[error(
        "opening zenoh session ({mode} mode, listen {listen:?}, connect {connect:?}): {reason}"
    )]
    Open {
        /// Mode requested.
        mode: String,
        /// Listen endpoints requested (empty: those of the config file or none).
        listen: Vec<String>,
        /// Connect endpoints requested.
        connect: Vec<String>,
        /// zenoh's error message.
        reason: String,
    },
    /// A payload could not be decoded.
    #[error(transparent)]
    Decode(#[from] DecodeError),
}
