//! Protobuf encoding of Foxglove's well-known schemas (the visual channels).
//!
//! Foxglove reads a protobuf channel through the schema record's `FileDescriptorSet`:
//! [`descriptor_set`] builds it for a root message from [`DEFS`], one file per message
//! as Foxglove's own `.proto` files are laid out (`foxglove/SceneEntity.proto`, ...),
//! with `google/protobuf/timestamp.proto` and `duration.proto`. Field names and numbers
//! are Foxglove's (schemas/proto/foxglove in foxglove-sdk); every field of each message
//! is declared, written or not, so a reader sees the whole type.
//!
//! Two encoders share the wire rules: [`Pb`], hand-written for the per-tick messages
//! (the drones' scene and transforms, no intermediate values), and [`encode_json`],
//! which encodes a JSON object by the table (the per-episode world scene, log lines),
//! refusing a field the schema does not have. Proto3 rules: a scalar equal to its
//! default (0, 0.0, false, "") is not written; a double −0.0 is.

use anyhow::{anyhow, bail};
use serde_json::Value;

/// A field's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ty {
    F64,
    Fixed32,
    Bool,
    Str,
    Bytes,
    Int64,
    Int32,
    /// A nested enum of the message (its short name).
    Enum(&'static str),
    /// A message (full name).
    Msg(&'static str),
}

/// One field: name, number, type, repeated.
pub(crate) type Field = (&'static str, u32, Ty, bool);

/// One message: its full name, fields and nested enums (name, values).
pub(crate) struct MsgDef {
    pub name: &'static str,
    pub fields: &'static [Field],
    pub enums: &'static [(&'static str, &'static [(&'static str, i32)])],
}

use Ty::*;

const XYZ: &[Field] = &[
    ("x", 1, F64, false),
    ("y", 2, F64, false),
    ("z", 3, F64, false),
];
const SECONDS_NANOS: &[Field] = &[("seconds", 1, Int64, false), ("nanos", 2, Int32, false)];

/// Every message the recordings write, and what they contain.
pub(crate) const DEFS: &[MsgDef] = &[
    MsgDef {
        name: "google.protobuf.Timestamp",
        fields: SECONDS_NANOS,
        enums: &[],
    },
    MsgDef {
        name: "google.protobuf.Duration",
        fields: SECONDS_NANOS,
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Vector3",
        fields: XYZ,
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Point3",
        fields: XYZ,
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Quaternion",
        fields: &[
            ("x", 1, F64, false),
            ("y", 2, F64, false),
            ("z", 3, F64, false),
            ("w", 4, F64, false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Pose",
        fields: &[
            ("position", 1, Msg("foxglove.Vector3"), false),
            ("orientation", 2, Msg("foxglove.Quaternion"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Color",
        fields: &[
            ("r", 1, F64, false),
            ("g", 2, F64, false),
            ("b", 3, F64, false),
            ("a", 4, F64, false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.KeyValuePair",
        fields: &[("key", 1, Str, false), ("value", 2, Str, false)],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.ArrowPrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("shaft_length", 2, F64, false),
            ("shaft_diameter", 3, F64, false),
            ("head_length", 4, F64, false),
            ("head_diameter", 5, F64, false),
            ("color", 6, Msg("foxglove.Color"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.CubePrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("size", 2, Msg("foxglove.Vector3"), false),
            ("color", 3, Msg("foxglove.Color"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.SpherePrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("size", 2, Msg("foxglove.Vector3"), false),
            ("color", 3, Msg("foxglove.Color"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.CylinderPrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("size", 2, Msg("foxglove.Vector3"), false),
            ("bottom_scale", 3, F64, false),
            ("top_scale", 4, F64, false),
            ("color", 5, Msg("foxglove.Color"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.LinePrimitive",
        fields: &[
            ("type", 1, Enum("Type"), false),
            ("pose", 2, Msg("foxglove.Pose"), false),
            ("thickness", 3, F64, false),
            ("scale_invariant", 4, Bool, false),
            ("points", 5, Msg("foxglove.Point3"), true),
            ("color", 6, Msg("foxglove.Color"), false),
            ("colors", 7, Msg("foxglove.Color"), true),
            ("indices", 8, Fixed32, true),
        ],
        enums: &[(
            "Type",
            &[("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)],
        )],
    },
    MsgDef {
        name: "foxglove.TriangleListPrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("points", 2, Msg("foxglove.Point3"), true),
            ("color", 3, Msg("foxglove.Color"), false),
            ("colors", 4, Msg("foxglove.Color"), true),
            ("indices", 5, Fixed32, true),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.TextPrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("billboard", 2, Bool, false),
            ("font_size", 3, F64, false),
            ("scale_invariant", 4, Bool, false),
            ("color", 5, Msg("foxglove.Color"), false),
            ("text", 6, Str, false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.ModelPrimitive",
        fields: &[
            ("pose", 1, Msg("foxglove.Pose"), false),
            ("scale", 2, Msg("foxglove.Vector3"), false),
            ("color", 3, Msg("foxglove.Color"), false),
            ("override_color", 4, Bool, false),
            ("url", 5, Str, false),
            ("media_type", 6, Str, false),
            ("data", 7, Bytes, false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.SceneEntity",
        fields: &[
            ("timestamp", 1, Msg("google.protobuf.Timestamp"), false),
            ("frame_id", 2, Str, false),
            ("id", 3, Str, false),
            ("lifetime", 4, Msg("google.protobuf.Duration"), false),
            ("frame_locked", 5, Bool, false),
            ("metadata", 6, Msg("foxglove.KeyValuePair"), true),
            ("arrows", 7, Msg("foxglove.ArrowPrimitive"), true),
            ("cubes", 8, Msg("foxglove.CubePrimitive"), true),
            ("spheres", 9, Msg("foxglove.SpherePrimitive"), true),
            ("cylinders", 10, Msg("foxglove.CylinderPrimitive"), true),
            ("lines", 11, Msg("foxglove.LinePrimitive"), true),
            ("triangles", 12, Msg("foxglove.TriangleListPrimitive"), true),
            ("texts", 13, Msg("foxglove.TextPrimitive"), true),
            ("models", 14, Msg("foxglove.ModelPrimitive"), true),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.SceneEntityDeletion",
        fields: &[
            ("timestamp", 1, Msg("google.protobuf.Timestamp"), false),
            ("type", 2, Enum("Type"), false),
            ("id", 3, Str, false),
        ],
        enums: &[("Type", &[("MATCHING_ID", 0), ("ALL", 1)])],
    },
    MsgDef {
        name: "foxglove.SceneUpdate",
        fields: &[
            ("deletions", 1, Msg("foxglove.SceneEntityDeletion"), true),
            ("entities", 2, Msg("foxglove.SceneEntity"), true),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.FrameTransform",
        fields: &[
            ("timestamp", 1, Msg("google.protobuf.Timestamp"), false),
            ("parent_frame_id", 2, Str, false),
            ("child_frame_id", 3, Str, false),
            ("translation", 4, Msg("foxglove.Vector3"), false),
            ("rotation", 5, Msg("foxglove.Quaternion"), false),
        ],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.FrameTransforms",
        fields: &[("transforms", 1, Msg("foxglove.FrameTransform"), true)],
        enums: &[],
    },
    MsgDef {
        name: "foxglove.Log",
        fields: &[
            ("timestamp", 1, Msg("google.protobuf.Timestamp"), false),
            ("level", 2, Enum("Level"), false),
            ("message", 3, Str, false),
            ("name", 4, Str, false),
            ("file", 5, Str, false),
            ("line", 6, Fixed32, false),
        ],
        enums: &[(
            "Level",
            &[
                ("UNKNOWN", 0),
                ("DEBUG", 1),
                ("INFO", 2),
                ("WARNING", 3),
                ("ERROR", 4),
                ("FATAL", 5),
            ],
        )],
    },
];

fn def(name: &str) -> Option<&'static MsgDef> {
    DEFS.iter().find(|d| d.name == name)
}

// --- wire primitives -------------------------------------------------------------------

/// Bytes of `x` as a varint.
#[inline]
pub(crate) fn varint_len(x: u64) -> usize {
    (64 - (x | 1).leading_zeros() as usize).div_ceil(7)
}

#[inline]
pub(crate) fn put_varint(b: &mut Vec<u8>, mut x: u64) {
    while x >= 0x80 {
        b.push(x as u8 | 0x80);
        x >>= 7;
    }
    b.push(x as u8);
}

#[inline]
fn put_key(b: &mut Vec<u8>, field: u32, wire: u32) {
    put_varint(b, u64::from(field << 3 | wire));
}

/// A message written by hand, straight into the buffer. `len` is its encoded size,
/// computed from its fields without writing them, so a nested message's length goes
/// before it and nothing written is moved ([`put_msg`]).
pub(crate) trait Pb {
    fn put(&self, b: &mut Vec<u8>);

    /// The bytes [`Pb::put`] writes.
    fn len(&self) -> usize;

    /// The message on its own (a channel's payload), in a buffer of its size.
    fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(self.len());
        self.put(&mut b);
        b
    }
}

#[inline]
pub(crate) fn put_f64(b: &mut Vec<u8>, field: u32, x: f64) {
    if x.to_bits() != 0 {
        if field < 16 {
            // The key is one byte: key and value in one copy.
            let mut f = [(field << 3 | 1) as u8, 0, 0, 0, 0, 0, 0, 0, 0];
            f[1..].copy_from_slice(&x.to_le_bytes());
            b.extend_from_slice(&f);
        } else {
            put_key(b, field, 1);
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
}

#[inline]
fn key_len(field: u32) -> usize {
    varint_len(u64::from(field << 3))
}

/// The bytes of [`put_f64`].
#[inline]
pub(crate) fn f64_len(field: u32, x: f64) -> usize {
    if x.to_bits() != 0 {
        key_len(field) + 8
    } else {
        0
    }
}

/// A varint field (int64, int32 ≥ 0, bool, enum).
#[inline]
pub(crate) fn put_uint(b: &mut Vec<u8>, field: u32, x: u64) {
    if x != 0 {
        put_key(b, field, 0);
        put_varint(b, x);
    }
}

/// The bytes of [`put_uint`].
#[inline]
pub(crate) fn uint_len(field: u32, x: u64) -> usize {
    if x != 0 {
        key_len(field) + varint_len(x)
    } else {
        0
    }
}

#[inline]
pub(crate) fn put_str(b: &mut Vec<u8>, field: u32, s: &str) {
    if !s.is_empty() {
        put_key(b, field, 2);
        put_varint(b, s.len() as u64);
        b.extend_from_slice(s.as_bytes());
    }
}

/// The bytes of [`put_str`].
#[inline]
pub(crate) fn str_len(field: u32, s: &str) -> usize {
    if s.is_empty() {
        0
    } else {
        key_len(field) + varint_len(s.len() as u64) + s.len()
    }
}

/// A message field (always written: a present message, even if empty), its length
/// first.
#[inline]
pub(crate) fn put_msg<M: Pb + ?Sized>(b: &mut Vec<u8>, field: u32, m: &M) {
    let n = m.len();
    put_key(b, field, 2);
    put_varint(b, n as u64);
    let at = b.len();
    m.put(b);
    debug_assert_eq!(b.len() - at, n, "Pb::len of a message field {field}");
}

/// The bytes of [`put_msg`].
#[inline]
pub(crate) fn msg_len<M: Pb + ?Sized>(field: u32, m: &M) -> usize {
    let n = m.len();
    key_len(field) + varint_len(n as u64) + n
}

/// A packed repeated `fixed32` field (nothing when empty).
pub(crate) fn put_packed_u32(b: &mut Vec<u8>, field: u32, xs: &[u32]) {
    if !xs.is_empty() {
        put_key(b, field, 2);
        put_varint(b, 4 * xs.len() as u64);
        for x in xs {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// The bytes of [`put_packed_u32`].
pub(crate) fn packed_u32_len(field: u32, xs: &[u32]) -> usize {
    if xs.is_empty() {
        0
    } else {
        key_len(field) + varint_len(4 * xs.len() as u64) + 4 * xs.len()
    }
}

/// Repeated message fields.
pub(crate) fn put_msgs<M: Pb>(b: &mut Vec<u8>, field: u32, ms: &[M]) {
    for m in ms {
        put_msg(b, field, m);
    }
}

/// The bytes of [`put_msgs`].
pub(crate) fn msgs_len<M: Pb>(field: u32, ms: &[M]) -> usize {
    ms.iter().map(|m| msg_len(field, m)).sum()
}

// --- JSON objects by the table ---------------------------------------------------------

/// Encodes the JSON object `v` as the message `msg` of [`DEFS`]. Times
/// (`google.protobuf.Timestamp` / `Duration`) are given as Foxglove's JSON writes them,
/// `{"sec", "nsec"}`; enums as their numbers. A field the message does not have, or a
/// value of the wrong kind, is an error naming it.
pub(crate) fn encode_json(msg: &str, v: &Value) -> anyhow::Result<Vec<u8>> {
    let mut b = Vec::new();
    put_json(&mut b, msg, v, msg)?;
    Ok(b)
}

fn put_json(b: &mut Vec<u8>, msg: &str, v: &Value, at: &str) -> anyhow::Result<()> {
    let d = def(msg).ok_or_else(|| anyhow!("{at}: no message {msg}"))?;
    let obj = v
        .as_object()
        .ok_or_else(|| anyhow!("{at}: {msg} must be an object"))?;
    if d.fields == SECONDS_NANOS {
        for k in obj.keys() {
            if k != "sec" && k != "nsec" {
                bail!("{at}: {msg} has no field `{k}` (sec, nsec)");
            }
        }
        let part = |k: &str| -> anyhow::Result<u64> {
            obj.get(k)
                .map_or(Some(0), Value::as_u64)
                .ok_or_else(|| anyhow!("{at}.{k}: not a non-negative integer"))
        };
        put_uint(b, 1, part("sec")?);
        put_uint(b, 2, part("nsec")?);
        return Ok(());
    }
    // Fields in number order, as protobuf writers do.
    for &(name, num, ty, repeated) in d.fields {
        let Some(x) = obj.get(name) else { continue };
        let at = format!("{at}.{name}");
        if repeated {
            let items = x
                .as_array()
                .ok_or_else(|| anyhow!("{at}: a repeated field must be an array"))?;
            if ty == Fixed32 {
                // Packed, as proto3 writes repeated scalars.
                if !items.is_empty() {
                    put_key(b, num, 2);
                    put_varint(b, 4 * items.len() as u64);
                    for i in items {
                        let n = i.as_u64().filter(|n| *n <= u64::from(u32::MAX));
                        let n = n.ok_or_else(|| anyhow!("{at}: not a u32"))?;
                        b.extend_from_slice(&(n as u32).to_le_bytes());
                    }
                }
                continue;
            }
            for (k, i) in items.iter().enumerate() {
                put_one(b, num, ty, i, &format!("{at}[{k}]"), true)?;
            }
        } else {
            put_one(b, num, ty, x, &at, false)?;
        }
    }
    for k in obj.keys() {
        if !d.fields.iter().any(|f| f.0 == k) {
            bail!("{at}: {msg} has no field `{k}`");
        }
    }
    Ok(())
}

fn put_one(
    b: &mut Vec<u8>,
    num: u32,
    ty: Ty,
    x: &Value,
    at: &str,
    repeated: bool,
) -> anyhow::Result<()> {
    match ty {
        F64 => {
            let f = x.as_f64().ok_or_else(|| anyhow!("{at}: not a number"))?;
            if repeated || f.to_bits() != 0 {
                put_key(b, num, 1);
                b.extend_from_slice(&f.to_le_bytes());
            }
        }
        Fixed32 => {
            let n = x.as_u64().filter(|n| *n <= u64::from(u32::MAX));
            let n = n.ok_or_else(|| anyhow!("{at}: not a u32"))?;
            if n != 0 {
                put_key(b, num, 5);
                b.extend_from_slice(&(n as u32).to_le_bytes());
            }
        }
        Bool => {
            let f = x.as_bool().ok_or_else(|| anyhow!("{at}: not a boolean"))?;
            put_uint(b, num, u64::from(f));
        }
        Int64 | Int32 | Enum(_) => {
            let n = x
                .as_u64()
                .ok_or_else(|| anyhow!("{at}: not a non-negative integer"))?;
            put_uint(b, num, n);
        }
        Str => {
            let s = x.as_str().ok_or_else(|| anyhow!("{at}: not a string"))?;
            put_str(b, num, s);
        }
        Bytes => bail!("{at}: bytes are not written from JSON"),
        Msg(m) => {
            let mut inner = Vec::new();
            put_json(&mut inner, m, x, at)?;
            put_key(b, num, 2);
            put_varint(b, inner.len() as u64);
            b.extend_from_slice(&inner);
        }
    }
    Ok(())
}

// --- descriptors -----------------------------------------------------------------------

/// `google.protobuf.FileDescriptorSet` of `root` and every message it uses, dependencies
/// first: what a protobuf channel's schema record holds.
pub(crate) fn descriptor_set(root: &str) -> Vec<u8> {
    let mut order: Vec<&'static MsgDef> = Vec::new();
    visit(root, &mut order);
    let mut b = Vec::new();
    for d in order {
        let file = file_descriptor(d);
        put_key(&mut b, 1, 2);
        put_varint(&mut b, file.len() as u64);
        b.extend_from_slice(&file);
    }
    b
}

/// Post-order: a message after everything it refers to.
fn visit(name: &str, order: &mut Vec<&'static MsgDef>) {
    if order.iter().any(|d| d.name == name) {
        return;
    }
    let Some(d) = def(name) else {
        return;
    };
    for f in d.fields {
        if let Msg(m) = f.2 {
            visit(m, order);
        }
    }
    order.push(d);
}

/// `foxglove.Pose` → (`foxglove`, `Pose`); file `foxglove/Pose.proto` (Google's
/// well-known types keep their own file names).
fn split(name: &str) -> (&str, &str) {
    name.rsplit_once('.').unwrap_or(("", name))
}

fn file_name(name: &str) -> String {
    match name {
        "google.protobuf.Timestamp" => "google/protobuf/timestamp.proto".to_string(),
        "google.protobuf.Duration" => "google/protobuf/duration.proto".to_string(),
        _ => {
            let (pkg, short) = split(name);
            format!("{}/{short}.proto", pkg.replace('.', "/"))
        }
    }
}

fn bytes_field(b: &mut Vec<u8>, field: u32, data: &[u8]) {
    put_key(b, field, 2);
    put_varint(b, data.len() as u64);
    b.extend_from_slice(data);
}

fn file_descriptor(d: &MsgDef) -> Vec<u8> {
    let (pkg, short) = split(d.name);
    let mut f = Vec::new();
    put_str(&mut f, 1, &file_name(d.name));
    put_str(&mut f, 2, pkg);
    let mut deps: Vec<String> = Vec::new();
    for fd in d.fields {
        if let Msg(m) = fd.2 {
            let n = file_name(m);
            if !deps.contains(&n) {
                deps.push(n);
            }
        }
    }
    for n in &deps {
        put_str(&mut f, 3, n);
    }
    // DescriptorProto.
    let mut m = Vec::new();
    put_str(&mut m, 1, short);
    for &(name, num, ty, repeated) in d.fields {
        let mut fp = Vec::new();
        put_str(&mut fp, 1, name);
        put_uint(&mut fp, 3, u64::from(num));
        put_uint(&mut fp, 4, if repeated { 3 } else { 1 });
        let (t, type_name) = match ty {
            F64 => (1, None),
            Int64 => (3, None),
            Int32 => (5, None),
            Fixed32 => (7, None),
            Bool => (8, None),
            Str => (9, None),
            Msg(n) => (11, Some(format!(".{n}"))),
            Bytes => (12, None),
            Enum(e) => (14, Some(format!(".{}.{e}", d.name))),
        };
        put_uint(&mut fp, 5, t);
        if let Some(n) = type_name {
            put_str(&mut fp, 6, &n);
        }
        put_str(&mut fp, 10, &json_name(name));
        bytes_field(&mut m, 2, &fp);
    }
    for (ename, values) in d.enums {
        let mut e = Vec::new();
        put_str(&mut e, 1, ename);
        for (vname, n) in *values {
            let mut v = Vec::new();
            put_str(&mut v, 1, vname);
            put_uint(&mut v, 2, *n as u64);
            bytes_field(&mut e, 2, &v);
        }
        bytes_field(&mut m, 4, &e);
    }
    bytes_field(&mut f, 4, &m);
    put_str(&mut f, 12, "proto3");
    f
}

/// protoc's JSON name: lowerCamelCase of the field name.
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut up = false;
    for c in name.chars() {
        if c == '_' {
            up = true;
        } else if up {
            out.extend(c.to_uppercase());
            up = false;
        } else {
            out.push(c);
        }
    }
    out
}

/// Standard base64 (RFC 4648, padded): a protobuf schema in the live view's
/// `advertise`.
pub(crate) fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn varints_and_doubles_by_hand() {
        let mut b = Vec::new();
        put_varint(&mut b, 300);
        assert_eq!(b, [0xAC, 0x02]);
        assert_eq!(varint_len(0), 1);
        assert_eq!(varint_len(127), 1);
        assert_eq!(varint_len(128), 2);
        assert_eq!(varint_len(u64::MAX), 10);
        // Vector3 {x: 1, y: 0, z: -2}: y is its default and is left out.
        let v = encode_json("foxglove.Vector3", &json!({"x": 1.0, "y": 0.0, "z": -2.0}))
            .expect("a Vector3");
        let mut want = vec![0x09];
        want.extend_from_slice(&1.0f64.to_le_bytes());
        want.push(0x19);
        want.extend_from_slice(&(-2.0f64).to_le_bytes());
        assert_eq!(v, want);
        // A Log: timestamp {1 s, 5 ns}, level WARNING, message "hi", line 7 (fixed32).
        let l = encode_json(
            "foxglove.Log",
            &json!({"timestamp": {"sec": 1, "nsec": 5}, "level": 3, "message": "hi", "line": 7}),
        )
        .expect("a Log");
        assert_eq!(
            l,
            [0x0A, 4, 0x08, 1, 0x10, 5, 0x10, 3, 0x1A, 2, b'h', b'i', 0x35, 7, 0, 0, 0]
        );
    }

    #[test]
    fn a_field_the_schema_lacks_is_named() {
        let e = encode_json("foxglove.Pose", &json!({"position": {"x": 1, "w": 2}}))
            .expect_err("no w in a Vector3");
        assert_eq!(
            e.to_string(),
            "foxglove.Pose.position: foxglove.Vector3 has no field `w`"
        );
        let e = encode_json("foxglove.Log", &json!({"level": "high"}))
            .expect_err("a level is a number");
        assert!(e.to_string().contains("foxglove.Log.level"), "{e}");
    }

    #[test]
    fn every_referenced_type_is_defined_and_sets_list_dependencies_first() {
        for d in DEFS {
            for f in d.fields {
                match f.2 {
                    Msg(m) => assert!(def(m).is_some(), "{}.{}: {m}", d.name, f.0),
                    Enum(e) => assert!(d.enums.iter().any(|x| x.0 == e), "{}.{}", d.name, f.0),
                    _ => {}
                }
            }
        }
        let mut order = Vec::new();
        visit("foxglove.SceneUpdate", &mut order);
        let names: Vec<&str> = order.iter().map(|d| d.name).collect();
        assert_eq!(names.last(), Some(&"foxglove.SceneUpdate"));
        let pos = |n: &str| names.iter().position(|x| *x == n).expect("listed");
        assert!(pos("foxglove.Vector3") < pos("foxglove.Pose"));
        assert!(pos("google.protobuf.Timestamp") < pos("foxglove.SceneEntity"));
        assert!(pos("foxglove.SceneEntity") < pos("foxglove.SceneUpdate"));
        assert_eq!(names.len(), 19, "{names:?}");
    }

    #[test]
    fn base64_by_the_rfc_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn json_names_are_lower_camel_case() {
        assert_eq!(json_name("shaft_length"), "shaftLength");
        assert_eq!(json_name("x"), "x");
    }
}
