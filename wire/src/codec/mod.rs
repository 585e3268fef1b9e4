//! The binary codec: [`WireMsg`], its implementations, and the byte layout of every message.
//!
//! # Layout
//!
//! Every payload is little-endian, with no padding and no alignment:
//!
//! - a 4-byte header: magic `b"ST"`, the version byte [`WIRE_VERSION`] (= 2), the kind byte of
//!   the message type ([`WireMsg::KIND`]);
//! - then the fields in declaration order: `u32`/`u64`/`i32` little-endian, `f64` little-endian
//!   IEEE-754 (always finite), `bool` as one byte 0/1, `Option<u32>` as a flag byte (0 = `None`,
//!   1 = `Some`) followed by a `u32` that is always present (0 when `None`, ignored on decode),
//!   an enum as its one-byte code followed by the variant's payload, `Vec<T>` as a `u32` count and
//!   the items, `String` as a `u32` byte length and the UTF-8 bytes.
//!
//! Offsets are in bytes from the start of the payload. The Python `struct` format strings decode
//! the fixed parts (`<` = little-endian, no padding).
//!
//! ## Header (all messages) — `"<2sBB"`, 4 bytes
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 0 | 2 | bytes | magic `b"ST"` (0x53 0x54) |
//! | 2 | 1 | u8 | version = 2 |
//! | 3 | 1 | u8 | kind: 1 `StateBatchMsg`, 2 `ScanMsg`, 3 `SetpointMsg`, 4 `EventMsg`, 5 `MissionMsg`, 6 `ClockMsg`, 7 `CommandMsg`, 8 `ViewMsg` |
//!
//! ## `StateBatchMsg` (kind 1) — `"<2sBBIQdiiI"` (36 bytes) then n × `"<IB3d3d4d3dd"` (117 bytes)
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 8 | f64 | `time_s` |
//! | 24 | 4 | i32 | `cell.0` (cx) |
//! | 28 | 4 | i32 | `cell.1` (cy) |
//! | 32 | 4 | u32 | n = number of states |
//! | 36 + 117·i | 117 | drone | `states[i]`, below |
//!
//! One drone (`DroneStateMsg`), offsets inside its 117 bytes:
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 0 | 4 | u32 | `id` |
//! | 4 | 1 | u8 (bool) | `flying` |
//! | 5 | 24 | 3 × f64 | `position_enu_m` (x east, y north, z up) |
//! | 29 | 24 | 3 × f64 | `velocity_enu_m_s` |
//! | 53 | 32 | 4 × f64 | `attitude_wxyz` (w, x, y, z; body FLU → world ENU; unit norm) |
//! | 85 | 24 | 3 × f64 | `angular_velocity_flu_rad_s` |
//! | 109 | 8 | f64 | `stamp_s` (UNIX time of the measurement, s) |
//!
//! Total `36 + 117·n` bytes.
//!
//! ## `ScanMsg` (kind 2) — `"<2sBBIQII"` (24 bytes) then `f"<{n}d"`
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 4 | u32 | `id` |
//! | 20 | 4 | u32 | n = number of rays |
//! | 24 | 8·n | n × f64 | `rays_m` |
//!
//! ## `ViewMsg` (kind 8) — `"<2sBBIQdIiiI"` (40 bytes), n × 117-byte drones, then `"<I"` and `f"<{m}d"`
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 8 | f64 | `time_s` |
//! | 24 | 4 | u32 | `id` |
//! | 28 | 4 | i32 | `cell.0` (cx) |
//! | 32 | 4 | i32 | `cell.1` (cy) |
//! | 36 | 4 | u32 | n = number of states |
//! | 40 + 117·i | 117 | drone | `states[i]`, as in `StateBatchMsg` |
//! | 40 + 117·n | 4 | u32 | m = number of rays |
//! | 44 + 117·n | 8·m | m × f64 | `rays_m` |
//!
//! Total `44 + 117·n + 8·m` bytes.
//!
//! ## `SetpointMsg` (kind 3) — `"<2sBBIQIB"` (21 bytes) then the variant
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 4 | u32 | `id` |
//! | 20 | 1 | u8 | `setpoint` tag: 0 = `Velocity`, 1 = `Attitude` |
//!
//! `Velocity` (tag 0) — `"<3dB"` (25 bytes), then `"<d"` for yaw tags 1 and 2:
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 21 | 24 | 3 × f64 | `velocity_enu_m_s` |
//! | 45 | 1 | u8 | `yaw` tag: 0 = `FollowVelocity`, 1 = `Angle`, 2 = `Rate` |
//! | 46 | 8 | f64 | `yaw` value, rad or rad/s (tags 1 and 2 only) |
//!
//! Total 46 bytes (`FollowVelocity`) or 54 bytes (`Angle`, `Rate`).
//!
//! `Attitude` (tag 1) — `"<4dd"` (40 bytes), total 61 bytes:
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 21 | 32 | 4 × f64 | `attitude_wxyz` (unit norm) |
//! | 53 | 8 | f64 | `thrust_normalised` |
//!
//! ## `EventMsg` (kind 4) — `"<2sBBIQIBBI3d"`, 50 bytes
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 4 | u32 | `id` |
//! | 20 | 1 | u8 | `kind`, code of [`EventKindMsg`] (0 `Arrival` … 14 `Ready`, 15 `CorridorReentry`) |
//! | 21 | 1 | u8 | `other` flag (0 = none, 1 = some) |
//! | 22 | 4 | u32 | `other` drone id (0 when none) |
//! | 26 | 24 | 3 × f64 | `position_enu_m` |
//!
//! ## `MissionMsg` (kind 5) — `"<2sBBIQIIBI"` (29 bytes), then the strings
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `episode_seed` |
//! | 16 | 4 | u32 | `agents` |
//! | 20 | 4 | u32 | `control_hz` |
//! | 24 | 1 | u8 (bool) | `lockstep` |
//! | 25 | 4 | u32 | a = byte length of `scenario_toml` |
//! | 29 | a | UTF-8 | `scenario_toml` |
//! | 29 + a | 4 | u32 | b = byte length of `airframe_toml` |
//! | 33 + a | b | UTF-8 | `airframe_toml` |
//!
//! ## `ClockMsg` (kind 6) — `"<2sBBIQdB"`, 25 bytes
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 4 | u32 | `episode` |
//! | 8 | 8 | u64 | `tick` |
//! | 16 | 8 | f64 | `time_s` |
//! | 24 | 1 | u8 | `phase`: 0 `Running`, 1 `EpisodeEnd`, 2 `Shutdown` |
//!
//! ## `CommandMsg` (kind 7) — `"<2sBBBIB"`, 10 bytes
//!
//! | offset | size | type | field |
//! |---|---|---|---|
//! | 4 | 1 | u8 | `target` flag (0 = whole swarm, 1 = one drone) |
//! | 5 | 4 | u32 | `target` drone id (0 when whole swarm) |
//! | 9 | 1 | u8 | `command`: 0 `Arm`, 1 `Takeoff`, 2 `Start`, 3 `Hold`, 4 `Land` |
//!
//! ## Decoding from Python
//!
//! ```python
//! import struct
//! HDR = struct.Struct("<2sBBIQdiiI")      # StateBatchMsg fixed part, 36 bytes
//! DRONE = struct.Struct("<IB3d3d4d3dd")   # one drone, 117 bytes
//! magic, version, kind, episode, tick, time_s, cx, cy, n = HDR.unpack_from(buf, 0)
//! assert (magic, version, kind) == (b"ST", 2, 1)
//! for i in range(n):
//!     d = DRONE.unpack_from(buf, HDR.size + i * DRONE.size)
//!     drone_id, flying, pos, vel, att_wxyz, rates = d[0], d[1], d[2:5], d[5:8], d[8:12], d[12:15]
//!     stamp_s = d[15]
//! ```
//!
//! # Validation
//!
//! [`WireMsg::decode`] never panics and never allocates more than the payload's own size. It
//! rejects, with a [`DecodeError`] naming the message and field: a bad magic, another version, the
//! kind of another message, a payload that ends early ([`DecodeError::Truncated`], also for a list
//! or string whose count the remaining bytes cannot hold — checked before allocating), trailing
//! bytes, NaN or infinite `f64`s, unknown enum codes or `Option` flags, invalid UTF-8, `bool`
//! bytes other than 0/1, and attitude quaternions (`DroneStateMsg::attitude_wxyz`, the
//! `Attitude` setpoint) whose norm is more than [`QUATERNION_NORM_TOLERANCE`] away from 1.
//! Encoding does not validate: a sender that encodes a NaN gets its message rejected by every
//! receiver.
//!
//! # Zenoh encoding
//!
//! Every put carries [`encoding()`]: zenoh's predefined `application/octet-stream` with the
//! schema `starling-v2`, written [`ENCODING`] as a string. The predefined id keeps the header
//! small on the wire; Python builds the same value with
//! `zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("starling-v2")`.
//!
//! ```
//! use wire::{ClockMsg, ClockPhase, WireMsg};
//! let clock = ClockMsg { episode: 3, tick: 120, time_s: 2.4, phase: ClockPhase::Running };
//! let bytes = clock.to_bytes();
//! assert_eq!(&bytes[..4], b"ST\x02\x06");
//! assert_eq!(bytes.len(), 25);
//! assert_eq!(ClockMsg::decode(&bytes).unwrap(), clock);
//! ```

use zenoh::bytes::Encoding;

use crate::DecodeError;

mod control;
mod prim;
mod vehicle;

use prim::Reader;

/// Version byte of this layout.
pub const WIRE_VERSION: u8 = 2;

/// The two magic bytes that start every payload.
pub const MAGIC: [u8; 2] = *b"ST";

/// Size of the header (magic, version, kind).
pub const HEADER_LEN: usize = 4;

/// Largest accepted distance of a quaternion's norm from 1.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

/// Size of one encoded [`DroneStateMsg`] inside a [`StateBatchMsg`].
pub const DRONE_STATE_LEN: usize = 4 + 1 + 3 * 8 + 3 * 8 + 4 * 8 + 3 * 8 + 8;

/// Schema part of [`encoding()`].
pub const ENCODING_SCHEMA: &str = "starling-v2";

/// [`encoding()`] as a string (`zenoh::bytes::Encoding::from(ENCODING) == encoding()`).
pub const ENCODING: &str = "application/octet-stream;starling-v2";

/// The zenoh encoding set on every put of a wire message.
pub fn encoding() -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(ENCODING_SCHEMA)
}

/// Whether `encoding` is [`encoding()`] (another version's schema is not).
pub fn is_wire_encoding(encoding: &Encoding) -> bool {
    *encoding == self::encoding()
}

/// A message with a binary encoding (layout in the [module docs](self)).
pub trait WireMsg: Sized {
    /// The kind byte at offset 3.
    const KIND: u8;
    /// The type name, used in error messages.
    const NAME: &'static str;

    /// Appends the whole payload (header included) to `out`.
    fn encode(&self, out: &mut Vec<u8>);

    /// Decodes a whole payload, rejecting anything malformed (see the [module docs](self)).
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError>;

    /// The payload as a new vector.
    fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.encode(&mut out);
        out
    }
}

/// Checks the magic and version of a payload and returns its kind byte, to dispatch on it.
pub fn peek_kind(bytes: &[u8]) -> Result<u8, DecodeError> {
    let mut r = Reader::new(bytes, "message");
    r.magic_and_version()?;
    r.u8("kind")
}
