//! Codec tests through the public API: round trips, the documented byte layout built by hand,
//! and rejection of every kind of malformed payload (never a panic). One test binary, a
//! module per concern.
#![allow(clippy::unwrap_used)]

mod common;
mod layout;
mod rejects;
mod roundtrip;
