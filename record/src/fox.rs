//! Foxglove's message types as plain structs: the per-tick channels encode these
//! straight to protobuf ([`pb::Pb`]; no intermediate values). Numbers are exact.

use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use super::pb::{self, Pb};

#[derive(Serialize, Clone, Copy, Default)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

impl Time {
    pub fn of(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: ns % 1_000_000_000,
        }
    }
}

#[derive(Serialize, Clone, Copy, Debug)]
pub struct V3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl V3 {
    pub const ZERO: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    pub fn of(v: &Vector3<f64>) -> Self {
        Self {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

#[derive(Serialize, Clone, Copy)]
pub struct Q {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Q {
    /// The rotation taking the x axis onto the unit vector `u` (the shortest one: the
    /// half-way quaternion (1 + x·u, x × u), normalised; a half turn about z for
    /// u = −x).
    pub fn x_to(u: &Vector3<f64>) -> Self {
        let (w, y, z) = (1.0 + u.x, -u.z, u.y);
        let n = (w * w + y * y + z * z).sqrt();
        if n < 1e-9 {
            return Self {
                x: 0.0,
                y: 0.0,
                z: 1.0,
                w: 0.0,
            };
        }
        Self {
            x: 0.0,
            y: y / n,
            z: z / n,
            w: w / n,
        }
    }

    pub fn of(q: &UnitQuaternion<f64>) -> Self {
        Self {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }
    }
}

#[derive(Serialize, Clone, Copy)]
pub struct Pose {
    pub position: V3,
    pub orientation: Q,
}

impl Pose {
    pub fn of(p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> Self {
        Self {
            position: V3::of(p),
            orientation: Q::of(q),
        }
    }
}

#[derive(Serialize, Clone, Copy)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    pub fn new(r: f64, g: f64, b: f64, a: f64) -> Self {
        Self { r, g, b, a }
    }
}

#[derive(Serialize)]
pub struct Sphere {
    pub pose: Pose,
    pub size: V3,
    pub color: Color,
}

#[derive(Serialize)]
pub struct Arrow {
    pub pose: Pose,
    pub shaft_length: f64,
    pub shaft_diameter: f64,
    pub head_length: f64,
    pub head_diameter: f64,
    pub color: Color,
}

impl Arrow {
    /// From `p` along `v`, `|v|` long (1 s of a velocity); none for a null `v`.
    pub fn along(p: &Vector3<f64>, v: &Vector3<f64>, color: Color) -> Option<Self> {
        let n = v.norm();
        if n.is_nan() || n <= 1e-6 {
            return None;
        }
        Some(Self {
            pose: Pose {
                position: V3::of(p),
                orientation: Q::x_to(&(v / n)),
            },
            shaft_length: 0.75 * n,
            shaft_diameter: 0.08,
            head_length: 0.25 * n,
            head_diameter: 0.2,
            color,
        })
    }
}

#[derive(Serialize)]
pub struct Line<'a> {
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: std::borrow::Cow<'a, [V3]>,
    pub color: Color,
    pub colors: [Color; 0],
    /// Segments between `points[indices[2k]]` and `points[indices[2k + 1]]` (empty:
    /// between consecutive pairs of points).
    pub indices: Vec<u32>,
}

impl<'a> Line<'a> {
    /// Segments between consecutive pairs of `points` (LINE_LIST), in `world`.
    pub fn list(
        points: impl Into<std::borrow::Cow<'a, [V3]>>,
        thickness: f64,
        color: Color,
    ) -> Self {
        Self::at(&Vector3::zeros(), points, thickness, color)
    }

    /// Segments between consecutive pairs of `points` given from `origin` (world
    /// axes): a drone's rays and neighbours from the drone, whose own point is then
    /// the empty message (2 bytes in protobuf, not 29).
    pub fn at(
        origin: &Vector3<f64>,
        points: impl Into<std::borrow::Cow<'a, [V3]>>,
        thickness: f64,
        color: Color,
    ) -> Self {
        Self {
            kind: 2,
            pose: Pose::of(origin, &UnitQuaternion::identity()),
            thickness,
            scale_invariant: false,
            points: points.into(),
            color,
            colors: [],
            indices: Vec::new(),
        }
    }
}

#[derive(Serialize)]
pub struct KeyValue {
    pub key: &'static str,
    pub value: std::borrow::Cow<'static, str>,
}

#[derive(Serialize)]
pub struct Entity<'a> {
    pub timestamp: Time,
    pub frame_id: std::borrow::Cow<'a, str>,
    pub id: std::borrow::Cow<'a, str>,
    pub lifetime: Time,
    pub frame_locked: bool,
    #[serde(serialize_with = "as_list")]
    pub metadata: Option<KeyValue>,
    pub arrows: Vec<Arrow>,
    #[serde(serialize_with = "as_list")]
    pub spheres: Option<Sphere>,
    pub lines: Vec<Line<'a>>,
}

/// A field of at most one element (a repeated field in the schema) as a list.
fn as_list<T: Serialize, S: serde::Serializer>(o: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
    o.as_slice().serialize(s)
}

#[derive(Serialize)]
pub struct SceneUpdate<'a> {
    pub deletions: [u8; 0],
    pub entities: Vec<Entity<'a>>,
}

#[derive(Serialize)]
pub struct FrameTransform<'a> {
    pub timestamp: Time,
    pub parent_frame_id: &'static str,
    pub child_frame_id: &'a str,
    pub translation: V3,
    pub rotation: Q,
}

#[derive(Serialize)]
pub struct FrameTransforms<'a> {
    pub transforms: Vec<FrameTransform<'a>>,
}

// Protobuf, by Foxglove's field numbers (`pb::DEFS` declares the same).

/// `google.protobuf.Timestamp` / `Duration`: seconds 1, nanos 2.
impl Pb for Time {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_uint(b, 1, self.sec);
        pb::put_uint(b, 2, self.nsec);
    }
    fn len(&self) -> usize {
        pb::uint_len(1, self.sec) + pb::uint_len(2, self.nsec)
    }
}

/// `foxglove.Vector3` and `foxglove.Point3`.
impl Pb for V3 {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_f64(b, 1, self.x);
        pb::put_f64(b, 2, self.y);
        pb::put_f64(b, 3, self.z);
    }
    fn len(&self) -> usize {
        pb::f64_len(1, self.x) + pb::f64_len(2, self.y) + pb::f64_len(3, self.z)
    }
}

impl Pb for Q {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_f64(b, 1, self.x);
        pb::put_f64(b, 2, self.y);
        pb::put_f64(b, 3, self.z);
        pb::put_f64(b, 4, self.w);
    }
    fn len(&self) -> usize {
        pb::f64_len(1, self.x)
            + pb::f64_len(2, self.y)
            + pb::f64_len(3, self.z)
            + pb::f64_len(4, self.w)
    }
}

impl Pb for Pose {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msg(b, 1, &self.position);
        pb::put_msg(b, 2, &self.orientation);
    }
    fn len(&self) -> usize {
        pb::msg_len(1, &self.position) + pb::msg_len(2, &self.orientation)
    }
}

impl Pb for Color {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_f64(b, 1, self.r);
        pb::put_f64(b, 2, self.g);
        pb::put_f64(b, 3, self.b);
        pb::put_f64(b, 4, self.a);
    }
    fn len(&self) -> usize {
        pb::f64_len(1, self.r)
            + pb::f64_len(2, self.g)
            + pb::f64_len(3, self.b)
            + pb::f64_len(4, self.a)
    }
}

impl Pb for Sphere {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msg(b, 1, &self.pose);
        pb::put_msg(b, 2, &self.size);
        pb::put_msg(b, 3, &self.color);
    }
    fn len(&self) -> usize {
        pb::msg_len(1, &self.pose) + pb::msg_len(2, &self.size) + pb::msg_len(3, &self.color)
    }
}

impl Pb for Arrow {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msg(b, 1, &self.pose);
        pb::put_f64(b, 2, self.shaft_length);
        pb::put_f64(b, 3, self.shaft_diameter);
        pb::put_f64(b, 4, self.head_length);
        pb::put_f64(b, 5, self.head_diameter);
        pb::put_msg(b, 6, &self.color);
    }
    fn len(&self) -> usize {
        pb::msg_len(1, &self.pose)
            + pb::f64_len(2, self.shaft_length)
            + pb::f64_len(3, self.shaft_diameter)
            + pb::f64_len(4, self.head_length)
            + pb::f64_len(5, self.head_diameter)
            + pb::msg_len(6, &self.color)
    }
}

/// `foxglove.LinePrimitive` (no per-point colours, no indices).
impl Pb for Line<'_> {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_uint(b, 1, u64::from(self.kind));
        pb::put_msg(b, 2, &self.pose);
        pb::put_f64(b, 3, self.thickness);
        pb::put_uint(b, 4, u64::from(self.scale_invariant));
        pb::put_msgs(b, 5, &self.points);
        pb::put_msg(b, 6, &self.color);
        pb::put_packed_u32(b, 8, &self.indices);
    }
    fn len(&self) -> usize {
        pb::uint_len(1, u64::from(self.kind))
            + pb::msg_len(2, &self.pose)
            + pb::f64_len(3, self.thickness)
            + pb::uint_len(4, u64::from(self.scale_invariant))
            + pb::msgs_len(5, &self.points)
            + pb::msg_len(6, &self.color)
            + pb::packed_u32_len(8, &self.indices)
    }
}

impl Pb for KeyValue {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_str(b, 1, self.key);
        pb::put_str(b, 2, &self.value);
    }
    fn len(&self) -> usize {
        pb::str_len(1, self.key) + pb::str_len(2, &self.value)
    }
}

/// `foxglove.SceneEntity`.
impl Pb for Entity<'_> {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msg(b, 1, &self.timestamp);
        pb::put_str(b, 2, &self.frame_id);
        pb::put_str(b, 3, &self.id);
        pb::put_msg(b, 4, &self.lifetime);
        pb::put_uint(b, 5, u64::from(self.frame_locked));
        pb::put_msgs(b, 6, self.metadata.as_slice());
        pb::put_msgs(b, 7, &self.arrows);
        pb::put_msgs(b, 9, self.spheres.as_slice());
        pb::put_msgs(b, 11, &self.lines);
    }
    fn len(&self) -> usize {
        pb::msg_len(1, &self.timestamp)
            + pb::str_len(2, &self.frame_id)
            + pb::str_len(3, &self.id)
            + pb::msg_len(4, &self.lifetime)
            + pb::uint_len(5, u64::from(self.frame_locked))
            + pb::msgs_len(6, self.metadata.as_slice())
            + pb::msgs_len(7, &self.arrows)
            + pb::msgs_len(9, self.spheres.as_slice())
            + pb::msgs_len(11, &self.lines)
    }
}

/// `foxglove.SceneUpdate` (entities only).
impl Pb for SceneUpdate<'_> {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msgs(b, 2, &self.entities);
    }
    fn len(&self) -> usize {
        pb::msgs_len(2, &self.entities)
    }
}

impl Pb for FrameTransform<'_> {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msg(b, 1, &self.timestamp);
        pb::put_str(b, 2, self.parent_frame_id);
        pb::put_str(b, 3, self.child_frame_id);
        pb::put_msg(b, 4, &self.translation);
        pb::put_msg(b, 5, &self.rotation);
    }
    fn len(&self) -> usize {
        pb::msg_len(1, &self.timestamp)
            + pb::str_len(2, self.parent_frame_id)
            + pb::str_len(3, self.child_frame_id)
            + pb::msg_len(4, &self.translation)
            + pb::msg_len(5, &self.rotation)
    }
}

impl Pb for FrameTransforms<'_> {
    fn put(&self, b: &mut Vec<u8>) {
        pb::put_msgs(b, 1, &self.transforms);
    }
    fn len(&self) -> usize {
        pb::msgs_len(1, &self.transforms)
    }
}
