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
//! | 3 | 1 | u8 | kind: 1 `StateBatchMsg`, 2 `ScanMsg`, 3 `SetpointMsg`, 4 `EventMsg`, 5 `MissionMsg`, 6 `ClockMsg`, 7 `CommandMsg` |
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

use crate::msg::{
    ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DroneStateMsg, EventKindMsg, EventMsg,
    MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, YawMsg,
};
use crate::DecodeError;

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

// ---------------------------------------------------------------------------------------------
// Writing

fn put_u8(out: &mut Vec<u8>, v: u8) {
    out.push(v);
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_i32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f64(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f64s(out: &mut Vec<u8>, vs: &[f64]) {
    for &v in vs {
        put_f64(out, v);
    }
}

fn put_bool(out: &mut Vec<u8>, v: bool) {
    out.push(u8::from(v));
}

fn put_opt_u32(out: &mut Vec<u8>, v: Option<u32>) {
    put_u8(out, u8::from(v.is_some()));
    put_u32(out, v.unwrap_or(0));
}

/// Writes a length as `u32`. Lengths beyond `u32::MAX` cannot be represented; they are clamped
/// and only that many items are written, so the payload stays self-consistent.
fn put_len(out: &mut Vec<u8>, len: usize) -> usize {
    let n = u32::try_from(len).unwrap_or(u32::MAX);
    put_u32(out, n);
    n as usize
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    let bytes = s.as_bytes();
    let mut n = put_len(out, bytes.len());
    // Never cut inside a UTF-8 character (only relevant past 4 GiB).
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    if n != bytes.len() {
        let cut = out.len() - 4;
        out[cut..].copy_from_slice(&(n as u32).to_le_bytes());
    }
    out.extend_from_slice(&bytes[..n]);
}

fn put_header<M: WireMsg>(out: &mut Vec<u8>) {
    out.extend_from_slice(&MAGIC);
    put_u8(out, WIRE_VERSION);
    put_u8(out, M::KIND);
}

// ---------------------------------------------------------------------------------------------
// Reading

/// A cursor over an untrusted payload.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    message: &'static str,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], message: &'static str) -> Reader<'a> {
        Reader {
            bytes,
            pos: 0,
            message,
        }
    }

    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        if n > self.remaining() {
            return Err(DecodeError::Truncated {
                message: self.message,
                field,
                needed: n,
                available: self.remaining(),
            });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, field)?);
        Ok(a)
    }

    fn magic_and_version(&mut self) -> Result<(), DecodeError> {
        let magic = self.array::<2>("magic")?;
        if magic != MAGIC {
            return Err(DecodeError::BadMagic {
                message: self.message,
                got: magic,
            });
        }
        let version = self.u8("version")?;
        if version != WIRE_VERSION {
            return Err(DecodeError::WrongVersion {
                message: self.message,
                got: version,
                expected: WIRE_VERSION,
            });
        }
        Ok(())
    }

    /// A reader positioned after a checked header of message type `M`.
    fn header<M: WireMsg>(bytes: &'a [u8]) -> Result<Reader<'a>, DecodeError> {
        let mut r = Reader::new(bytes, M::NAME);
        r.magic_and_version()?;
        let kind = r.u8("kind")?;
        if kind != M::KIND {
            return Err(DecodeError::WrongKind {
                message: M::NAME,
                got: kind,
                expected: M::KIND,
            });
        }
        Ok(r)
    }

    fn finish(self) -> Result<(), DecodeError> {
        match self.remaining() {
            0 => Ok(()),
            extra => Err(DecodeError::TrailingBytes {
                message: self.message,
                extra,
            }),
        }
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        let v = f64::from_le_bytes(self.array(field)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(DecodeError::NonFinite {
                message: self.message,
                field,
                value: v,
            })
        }
    }

    fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], DecodeError> {
        // Check the length of the whole array first so a truncation names it once.
        if N * 8 > self.remaining() {
            return Err(DecodeError::Truncated {
                message: self.message,
                field,
                needed: N * 8,
                available: self.remaining(),
            });
        }
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(field)?;
        }
        Ok(a)
    }

    fn unit_quaternion(&mut self, field: &'static str) -> Result<[f64; 4], DecodeError> {
        let q = self.f64s::<4>(field)?;
        let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        if (norm - 1.0).abs() <= QUATERNION_NORM_TOLERANCE {
            Ok(q)
        } else {
            Err(DecodeError::NotUnitQuaternion {
                message: self.message,
                field,
                norm,
            })
        }
    }

    fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(DecodeError::InvalidBool {
                message: self.message,
                field,
                value,
            }),
        }
    }

    fn opt_u32(&mut self, field: &'static str) -> Result<Option<u32>, DecodeError> {
        // Flag and value are read together so a truncation inside them names the field once.
        let raw = self.array::<5>(field)?;
        let value = u32::from_le_bytes([raw[1], raw[2], raw[3], raw[4]]);
        match raw[0] {
            0 => Ok(None),
            1 => Ok(Some(value)),
            tag => Err(DecodeError::UnknownTag {
                message: self.message,
                field,
                tag,
            }),
        }
    }

    fn tag(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        self.u8(field)
    }

    fn unknown_tag(&self, field: &'static str, tag: u8) -> DecodeError {
        DecodeError::UnknownTag {
            message: self.message,
            field,
            tag,
        }
    }

    /// Reads a `u32` count of items of `item_len` bytes each and checks that the rest of the
    /// payload can hold them, before anyone allocates from it.
    fn count(&mut self, field: &'static str, item_len: usize) -> Result<usize, DecodeError> {
        let n = self.u32(field)? as usize;
        let needed = n.saturating_mul(item_len);
        if needed > self.remaining() {
            return Err(DecodeError::Truncated {
                message: self.message,
                field,
                needed,
                available: self.remaining(),
            });
        }
        Ok(n)
    }

    fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let n = self.count(field, 1)?;
        let bytes = self.take(n, field)?;
        match std::str::from_utf8(bytes) {
            Ok(s) => Ok(s.to_owned()),
            Err(_) => Err(DecodeError::InvalidUtf8 {
                message: self.message,
                field,
            }),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Messages

fn put_drone(out: &mut Vec<u8>, d: &DroneStateMsg) {
    put_u32(out, d.id);
    put_bool(out, d.flying);
    put_f64s(out, &d.position_enu_m);
    put_f64s(out, &d.velocity_enu_m_s);
    put_f64s(out, &d.attitude_wxyz);
    put_f64s(out, &d.angular_velocity_flu_rad_s);
    put_f64(out, d.stamp_s);
}

fn read_drone(r: &mut Reader<'_>) -> Result<DroneStateMsg, DecodeError> {
    Ok(DroneStateMsg {
        id: r.u32("states.id")?,
        flying: r.bool("states.flying")?,
        position_enu_m: r.f64s("states.position_enu_m")?,
        velocity_enu_m_s: r.f64s("states.velocity_enu_m_s")?,
        attitude_wxyz: r.unit_quaternion("states.attitude_wxyz")?,
        angular_velocity_flu_rad_s: r.f64s("states.angular_velocity_flu_rad_s")?,
        stamp_s: r.f64("states.stamp_s")?,
    })
}

impl WireMsg for StateBatchMsg {
    const KIND: u8 = 1;
    const NAME: &'static str = "StateBatchMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(36 + DRONE_STATE_LEN * self.states.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_f64(out, self.time_s);
        put_i32(out, self.cell.0);
        put_i32(out, self.cell.1);
        let n = put_len(out, self.states.len());
        for d in &self.states[..n] {
            put_drone(out, d);
        }
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let time_s = r.f64("time_s")?;
        let cell = (r.i32("cell.0")?, r.i32("cell.1")?);
        let n = r.count("states", DRONE_STATE_LEN)?;
        let mut states = Vec::with_capacity(n);
        for _ in 0..n {
            states.push(read_drone(&mut r)?);
        }
        r.finish()?;
        Ok(StateBatchMsg {
            episode,
            tick,
            time_s,
            cell,
            states,
        })
    }
}

impl WireMsg for ScanMsg {
    const KIND: u8 = 2;
    const NAME: &'static str = "ScanMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(24 + 8 * self.rays_m.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        let n = put_len(out, self.rays_m.len());
        put_f64s(out, &self.rays_m[..n]);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let n = r.count("rays_m", 8)?;
        let mut rays_m = Vec::with_capacity(n);
        for _ in 0..n {
            rays_m.push(r.f64("rays_m")?);
        }
        r.finish()?;
        Ok(ScanMsg {
            episode,
            tick,
            id,
            rays_m,
        })
    }
}

impl WireMsg for SetpointMsg {
    const KIND: u8 = 3;
    const NAME: &'static str = "SetpointMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        put_u8(out, self.setpoint.code());
        match &self.setpoint {
            SetpointKindMsg::Velocity {
                velocity_enu_m_s,
                yaw,
            } => {
                put_f64s(out, velocity_enu_m_s);
                put_u8(out, yaw.code());
                match *yaw {
                    YawMsg::FollowVelocity => {}
                    YawMsg::Angle(v) | YawMsg::Rate(v) => put_f64(out, v),
                }
            }
            SetpointKindMsg::Attitude {
                attitude_wxyz,
                thrust_normalised,
            } => {
                put_f64s(out, attitude_wxyz);
                put_f64(out, *thrust_normalised);
            }
        }
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let setpoint = match r.tag("setpoint")? {
            0 => {
                let velocity_enu_m_s = r.f64s("setpoint.velocity_enu_m_s")?;
                let yaw = match r.tag("setpoint.yaw")? {
                    0 => YawMsg::FollowVelocity,
                    1 => YawMsg::Angle(r.f64("setpoint.yaw.angle")?),
                    2 => YawMsg::Rate(r.f64("setpoint.yaw.rate")?),
                    tag => return Err(r.unknown_tag("setpoint.yaw", tag)),
                };
                SetpointKindMsg::Velocity {
                    velocity_enu_m_s,
                    yaw,
                }
            }
            1 => SetpointKindMsg::Attitude {
                attitude_wxyz: r.unit_quaternion("setpoint.attitude_wxyz")?,
                thrust_normalised: r.f64("setpoint.thrust_normalised")?,
            },
            tag => return Err(r.unknown_tag("setpoint", tag)),
        };
        r.finish()?;
        Ok(SetpointMsg {
            episode,
            tick,
            id,
            setpoint,
        })
    }
}

impl WireMsg for EventMsg {
    const KIND: u8 = 4;
    const NAME: &'static str = "EventMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        put_u8(out, self.kind.code());
        put_opt_u32(out, self.other);
        put_f64s(out, &self.position_enu_m);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let tag = r.tag("kind")?;
        let kind = EventKindMsg::from_code(tag).ok_or_else(|| r.unknown_tag("kind", tag))?;
        let other = r.opt_u32("other")?;
        let position_enu_m = r.f64s("position_enu_m")?;
        r.finish()?;
        Ok(EventMsg {
            episode,
            tick,
            id,
            kind,
            other,
            position_enu_m,
        })
    }
}

impl WireMsg for MissionMsg {
    const KIND: u8 = 5;
    const NAME: &'static str = "MissionMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(33 + self.scenario_toml.len() + self.airframe_toml.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.episode_seed);
        put_u32(out, self.agents);
        put_u32(out, self.control_hz);
        put_bool(out, self.lockstep);
        put_str(out, &self.scenario_toml);
        put_str(out, &self.airframe_toml);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let episode_seed = r.u64("episode_seed")?;
        let agents = r.u32("agents")?;
        let control_hz = r.u32("control_hz")?;
        let lockstep = r.bool("lockstep")?;
        let scenario_toml = r.string("scenario_toml")?;
        let airframe_toml = r.string("airframe_toml")?;
        r.finish()?;
        Ok(MissionMsg {
            episode,
            episode_seed,
            agents,
            control_hz,
            lockstep,
            scenario_toml,
            airframe_toml,
        })
    }
}

impl WireMsg for ClockMsg {
    const KIND: u8 = 6;
    const NAME: &'static str = "ClockMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_f64(out, self.time_s);
        put_u8(out, self.phase.code());
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let time_s = r.f64("time_s")?;
        let tag = r.tag("phase")?;
        let phase = ClockPhase::from_code(tag).ok_or_else(|| r.unknown_tag("phase", tag))?;
        r.finish()?;
        Ok(ClockMsg {
            episode,
            tick,
            time_s,
            phase,
        })
    }
}

impl WireMsg for CommandMsg {
    const KIND: u8 = 7;
    const NAME: &'static str = "CommandMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_opt_u32(out, self.target);
        put_u8(out, self.command.code());
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let target = r.opt_u32("target")?;
        let tag = r.tag("command")?;
        let command =
            CommandKindMsg::from_code(tag).ok_or_else(|| r.unknown_tag("command", tag))?;
        r.finish()?;
        Ok(CommandMsg { target, command })
    }
}
