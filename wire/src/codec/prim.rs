//! The primitives every message is written and read with: little-endian writers and
//! [`Reader`], a cursor over an untrusted payload that names the message and field of
//! every error and checks counts against the bytes left before anything is allocated.

use super::{DecodeError, WireMsg, MAGIC, QUATERNION_NORM_TOLERANCE, WIRE_VERSION};

// ---------------------------------------------------------------------------------------------
// Writing

pub(super) fn put_u8(out: &mut Vec<u8>, v: u8) {
    out.push(v);
}

pub(super) fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

pub(super) fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

pub(super) fn put_i32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_le_bytes());
}

pub(super) fn put_f64(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_le_bytes());
}

pub(super) fn put_f64s(out: &mut Vec<u8>, vs: &[f64]) {
    for &v in vs {
        put_f64(out, v);
    }
}

pub(super) fn put_bool(out: &mut Vec<u8>, v: bool) {
    out.push(u8::from(v));
}

pub(super) fn put_opt_u32(out: &mut Vec<u8>, v: Option<u32>) {
    put_u8(out, u8::from(v.is_some()));
    put_u32(out, v.unwrap_or(0));
}

/// Writes a length as `u32`. Lengths beyond `u32::MAX` cannot be represented; they are clamped
/// and only that many items are written, so the payload stays self-consistent.
pub(super) fn put_len(out: &mut Vec<u8>, len: usize) -> usize {
    let n = u32::try_from(len).unwrap_or(u32::MAX);
    put_u32(out, n);
    n as usize
}

pub(super) fn put_str(out: &mut Vec<u8>, s: &str) {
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

pub(super) fn put_header<M: WireMsg>(out: &mut Vec<u8>) {
    out.extend_from_slice(&MAGIC);
    put_u8(out, WIRE_VERSION);
    put_u8(out, M::KIND);
}

/// A cursor over an untrusted payload.
pub(super) struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    message: &'static str,
}

impl<'a> Reader<'a> {
    pub(super) fn new(bytes: &'a [u8], message: &'static str) -> Reader<'a> {
        Reader {
            bytes,
            pos: 0,
            message,
        }
    }

    pub(super) fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    pub(super) fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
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

    pub(super) fn array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[u8; N], DecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, field)?);
        Ok(a)
    }

    pub(super) fn magic_and_version(&mut self) -> Result<(), DecodeError> {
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
    pub(super) fn header<M: WireMsg>(bytes: &'a [u8]) -> Result<Reader<'a>, DecodeError> {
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

    pub(super) fn finish(self) -> Result<(), DecodeError> {
        match self.remaining() {
            0 => Ok(()),
            extra => Err(DecodeError::TrailingBytes {
                message: self.message,
                extra,
            }),
        }
    }

    pub(super) fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    pub(super) fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub(super) fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    pub(super) fn i32(&mut self, field: &'static str) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }

    pub(super) fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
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

    pub(super) fn f64s<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[f64; N], DecodeError> {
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

    pub(super) fn unit_quaternion(&mut self, field: &'static str) -> Result<[f64; 4], DecodeError> {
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

    pub(super) fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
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

    pub(super) fn opt_u32(&mut self, field: &'static str) -> Result<Option<u32>, DecodeError> {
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

    pub(super) fn tag(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        self.u8(field)
    }

    pub(super) fn unknown_tag(&self, field: &'static str, tag: u8) -> DecodeError {
        DecodeError::UnknownTag {
            message: self.message,
            field,
            tag,
        }
    }

    /// Reads a `u32` count of items of `item_len` bytes each and checks that the rest of the
    /// payload can hold them, before anyone allocates from it.
    pub(super) fn count(
        &mut self,
        field: &'static str,
        item_len: usize,
    ) -> Result<usize, DecodeError> {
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

    pub(super) fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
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
