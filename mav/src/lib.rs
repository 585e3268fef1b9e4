//! Starling's MAVLink conventions, shared by `bridge-mavlink` and the simulated
//! PX4-style vehicles of `sim-server`.
//!
//! - [`frames`]: the one place where MAVLink's NED world / FRD body frames meet
//!   Starling's ENU world / FLU body frames (DESIGN.md §3). Every conversion is a
//!   proper rotation, tested against hand-computed values.
//! - [`px4`]: PX4's `custom_mode` encoding (main mode << 16 | sub mode << 24), the
//!   base-mode flags PX4 reports, and ArduPilot Copter's mode numbers.
//! - [`masks`]: the `type_mask`s Starling streams (velocity + yaw rate in
//!   SET_POSITION_TARGET_LOCAL_NED, attitude + thrust in SET_ATTITUDE_TARGET).
//!
//! It also re-exports the one trimmed build of rust-mavlink every crate uses
//! (`mavlink::common`, MAVLink 2 extensions and signing, UDP/TCP/serial).

pub mod frames;
pub mod masks;
pub mod px4;

pub use mavlink;
