//! One vehicle's recording, made by its MAVLink bridge (`bridge-mavlink --record
//! FILE.mcap`): what the bridge saw and did, in the same Foxglove schemas as the world
//! server's recording, so the two open side by side (Foxglove opens several files as one).
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/vehicles` | `foxglove.SceneUpdate` | at most 10 Hz of the states (and the first): entity `uavI`, a sphere at the vehicle (blue flying, grey on the ground), its velocity and its last streamed setpoint (arrows, 1 s long; a position hold as a line to the point held) |
//! | `/tf` | `foxglove.FrameTransforms` | with `/vehicles`: `world` → `uavI` |
//! | `/bridge/log` | `foxglove.Log` | every line the bridge logs (mode changes, arming, readiness, holds, link loss, failsafes, rejected setpoints); events of the link and the failsafe at WARNING |
//! | `/starling/vehicle/state` | `starling.VehicleState` | every state the bridge published: swarm-frame ENU position, velocity, attitude, angular velocity, the autopilot's timestamp (UNIX s), episode and tick |
//! | `/starling/vehicle/setpoint` | `starling.VehicleSetpoint` | every setpoint streamed to the autopilot that went out (velocity, attitude or position, swarm-frame ENU) |
//!
//! Log times are UNIX time when the bridge made the message. The `starling` metadata
//! record says which vehicle and link (`format` = `starling-vehicle-record 2`: Foxglove's
//! schemas in protobuf, Starling's own in JSON); a vehicle
//! recording has no world, so `trainer replay` refuses it and says so. The file is written
//! as `FILE.partial` and renamed when the bridge stops (an unfinished file keeps its
//! chunks but no summary).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use anyhow::{anyhow, Context};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::fox::{self, Color, Pose, Time, V3};
use super::pb::{self, Pb};
use super::schemas;

/// The `format` of a vehicle recording's metadata.
pub const FORMAT: &str = "starling-vehicle-record 2";

/// The visual channels' rate limit: at most one scene per this many nanoseconds.
const VISUAL_PERIOD_NS: u64 = 100_000_000;

/// Sphere diameter of the vehicle in the scene, m (the model's 0.3 m collision radius:
/// the bridge does not know the airframe).
const SPHERE_M: f64 = 0.6;

/// One state as the bridge published it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct VehicleState {
    /// Episode of the world server's clock (0 before one came).
    pub episode: u32,
    /// Tick of the clock (the bridge's own count before one came).
    pub tick: u64,
    /// The autopilot's timestamp of the state, UNIX s.
    pub stamp_s: f64,
    /// Airborne and under control.
    pub flying: bool,
    /// Position, swarm-frame ENU, m.
    pub position_enu_m: [f64; 3],
    /// Velocity, swarm-frame ENU, m/s.
    pub velocity_enu_m_s: [f64; 3],
    /// Attitude `[w, x, y, z]`, body FLU → ENU.
    pub attitude_wxyz: [f64; 4],
    /// Angular velocity, body FLU, rad/s.
    pub angular_velocity_flu_rad_s: [f64; 3],
}

/// One setpoint as the bridge streamed it (swarm-frame ENU).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum VehicleSetpoint {
    /// A velocity, m/s, and the yaw sent with it (absolute, rad ENU) or its rate (rad/s).
    Velocity {
        /// Velocity, m/s.
        velocity_enu_m_s: [f64; 3],
        /// Absolute yaw, rad ENU, when one was sent.
        yaw_enu_rad: Option<f64>,
        /// Yaw rate, rad/s (counter-clockwise), when one was sent.
        yaw_rate_rad_s: Option<f64>,
    },
    /// An attitude and a normalised collective thrust.
    Attitude {
        /// `[w, x, y, z]`, body FLU → ENU.
        attitude_wxyz: [f64; 4],
        /// 0 = none, 1 = the airframe's maximum.
        thrust_normalised: f64,
    },
    /// A position to hold, m, with a heading when known.
    Position {
        /// Position, m.
        position_enu_m: [f64; 3],
        /// Heading, rad ENU.
        yaw_enu_rad: Option<f64>,
    },
}

/// A `foxglove.Log` level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// INFO (2).
    Info = 2,
    /// WARNING (3).
    Warning = 3,
    /// ERROR (4).
    Error = 4,
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Ch {
    Vehicles,
    Tf,
    Log,
    State,
    Setpoint,
}

const CHANNELS: [(Ch, &str, &str); 5] = [
    (Ch::Vehicles, "/vehicles", "foxglove.SceneUpdate"),
    (Ch::Tf, "/tf", "foxglove.FrameTransforms"),
    (Ch::Log, "/bridge/log", "foxglove.Log"),
    (
        Ch::State,
        "/starling/vehicle/state",
        "starling.VehicleState",
    ),
    (
        Ch::Setpoint,
        "/starling/vehicle/setpoint",
        "starling.VehicleSetpoint",
    ),
];

struct Inner {
    w: Option<mcap::Writer<BufWriter<File>>>,
    channels: BTreeMap<Ch, u16>,
    seq: u32,
    counts: [u64; 5],
    last_visual_ns: Option<u64>,
    last_setpoint: Option<VehicleSetpoint>,
    error: Option<String>,
}

/// A vehicle's recording, shared by the bridge's threads.
pub struct VehicleRecorder {
    uav: u32,
    id: String,
    path: PathBuf,
    partial: PathBuf,
    inner: Mutex<Inner>,
}

/// What a finished vehicle recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VehicleCounts {
    /// `/starling/vehicle/state` messages.
    pub states: u64,
    /// `/starling/vehicle/setpoint` messages.
    pub setpoints: u64,
    /// `/bridge/log` messages.
    pub logs: u64,
    /// `/vehicles` scenes (and as many `/tf`).
    pub scenes: u64,
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// The attitude of a recorded `[w, x, y, z]` (normalised: the wire checks only a tolerance).
fn attitude(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

impl VehicleRecorder {
    /// Starts `path` (written as `path.partial` until [`VehicleRecorder::finish`]) for
    /// vehicle `uav`; `meta` goes into the `starling` metadata record (the link, the
    /// origin, ...).
    pub fn create(path: &Path, uav: u32, meta: &[(&str, String)]) -> anyhow::Result<Self> {
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        let f =
            File::create(&partial).with_context(|| format!("creating {}", partial.display()))?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .library(concat!("starling-record ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(f))
            .map_err(|e| anyhow!("{}: {e}", partial.display()))?;
        let mut channels = BTreeMap::new();
        for (ch, name, schema) in CHANNELS {
            // Foxglove's schemas in protobuf, as in the world server's recording.
            let (enc, sid) = if schema.starts_with("foxglove.") {
                let sid = w.add_schema(schema, "protobuf", &pb::descriptor_set(schema));
                ("protobuf", sid)
            } else {
                let text = schemas::json_schema(schema);
                let sid = w.add_schema(schema, "jsonschema", text.as_bytes());
                ("json", sid)
            };
            let sid = sid.map_err(|e| anyhow!("schema {schema}: {e}"))?;
            let cid = w
                .add_channel(sid, name, enc, &BTreeMap::new())
                .map_err(|e| anyhow!("channel {name}: {e}"))?;
            channels.insert(ch, cid);
        }
        let mut md = BTreeMap::new();
        md.insert("format".to_string(), FORMAT.to_string());
        md.insert("source".to_string(), "bridge-mavlink".to_string());
        md.insert("uav".to_string(), uav.to_string());
        for (k, v) in meta {
            md.insert((*k).to_string(), v.clone());
        }
        w.write_metadata(&mcap::records::Metadata {
            name: "starling".to_string(),
            metadata: md,
        })
        .map_err(|e| anyhow!("metadata: {e}"))?;
        Ok(Self {
            uav,
            id: format!("uav{uav}"),
            path: path.to_path_buf(),
            partial,
            inner: Mutex::new(Inner {
                w: Some(w),
                channels,
                seq: 0,
                counts: [0; 5],
                last_visual_ns: None,
                last_setpoint: None,
                error: None,
            }),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&self, g: &mut Inner, ch: Ch, t: u64, bytes: &[u8]) {
        let Some(w) = g.w.as_mut() else { return };
        g.seq = g.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: g.channels[&ch],
            sequence: g.seq,
            log_time: t,
            publish_time: t,
        };
        match w.write_to_known_channel(&header, bytes) {
            Ok(()) => g.counts[ch as usize] += 1,
            Err(e) => {
                // The error is reported by `finish`; the file keeps what came before.
                g.error = Some(format!("writing {}: {e}", self.partial.display()));
                g.w = None;
            }
        }
    }

    /// A published state; the scene and transform at most every 100 ms.
    pub fn state(&self, s: &VehicleState) {
        let t = unix_ns();
        let mut g = self.lock();
        #[derive(serde::Serialize)]
        struct Msg<'a> {
            uav: u32,
            #[serde(flatten)]
            s: &'a VehicleState,
        }
        // Plain data always serialises.
        let bytes = serde_json::to_vec(&Msg { uav: self.uav, s }).unwrap_or_default();
        self.write(&mut g, Ch::State, t, &bytes);
        if g.last_visual_ns
            .is_some_and(|l| t.saturating_sub(l) < VISUAL_PERIOD_NS)
        {
            return;
        }
        g.last_visual_ns = Some(t);
        let (tf, scene) = self.visuals(s, g.last_setpoint.as_ref(), t);
        self.write(&mut g, Ch::Tf, t, &tf);
        self.write(&mut g, Ch::Vehicles, t, &scene);
    }

    fn visuals(
        &self,
        s: &VehicleState,
        sp: Option<&VehicleSetpoint>,
        t: u64,
    ) -> (Vec<u8>, Vec<u8>) {
        let ts = Time::of(t);
        let p = Vector3::from(s.position_enu_m);
        let q = attitude(s.attitude_wxyz);
        let tf = fox::FrameTransforms {
            transforms: vec![fox::FrameTransform {
                timestamp: ts,
                parent_frame_id: "world",
                child_frame_id: &self.id,
                translation: V3::of(&p),
                rotation: fox::Q::of(&q),
            }],
        };
        let color = if s.flying {
            Color::new(0.15, 0.45, 1.0, 1.0)
        } else {
            Color::new(0.5, 0.5, 0.5, 1.0)
        };
        let mut arrows = Vec::with_capacity(2);
        arrows.extend(fox::Arrow::along(
            &p,
            &Vector3::from(s.velocity_enu_m_s),
            Color::new(0.15, 0.45, 1.0, 0.8),
        ));
        let mut lines = Vec::new();
        let orange = Color::new(1.0, 0.55, 0.0, 0.8);
        let status = match sp {
            Some(VehicleSetpoint::Velocity {
                velocity_enu_m_s, ..
            }) => {
                arrows.extend(fox::Arrow::along(
                    &p,
                    &Vector3::from(*velocity_enu_m_s),
                    orange,
                ));
                "velocity"
            }
            Some(VehicleSetpoint::Position { position_enu_m, .. }) => {
                let to = Vector3::from(*position_enu_m);
                lines.push(fox::Line::list(vec![V3::of(&p), V3::of(&to)], 0.03, orange));
                "position hold"
            }
            Some(VehicleSetpoint::Attitude { .. }) => "attitude",
            None => "none",
        };
        let entity = fox::Entity {
            timestamp: ts,
            frame_id: "world".into(),
            id: std::borrow::Cow::Borrowed(&self.id),
            lifetime: Time::default(),
            frame_locked: false,
            metadata: Some(fox::KeyValue {
                key: "setpoint",
                value: status.into(),
            }),
            spheres: Some(fox::Sphere {
                pose: Pose::of(&p, &q),
                size: V3 {
                    x: SPHERE_M,
                    y: SPHERE_M,
                    z: SPHERE_M,
                },
                color,
            }),
            arrows,
            lines,
        };
        let scene = fox::SceneUpdate {
            deletions: [],
            entities: vec![entity],
        };
        (tf.encode(), scene.encode())
    }

    /// A setpoint that went out to the autopilot.
    pub fn setpoint(&self, sp: &VehicleSetpoint) {
        let t = unix_ns();
        let mut g = self.lock();
        g.last_setpoint = Some(*sp);
        #[derive(serde::Serialize)]
        struct Msg<'a> {
            uav: u32,
            #[serde(flatten)]
            sp: &'a VehicleSetpoint,
        }
        // Plain data always serialises.
        let bytes = serde_json::to_vec(&Msg { uav: self.uav, sp }).unwrap_or_default();
        self.write(&mut g, Ch::Setpoint, t, &bytes);
    }

    /// A line of the bridge's log.
    pub fn log(&self, level: Level, line: &str) {
        let t = unix_ns();
        let mut g = self.lock();
        #[derive(serde::Serialize)]
        struct Log<'a> {
            timestamp: Time,
            level: u8,
            message: &'a str,
            name: &'a str,
            file: &'a str,
            line: u32,
        }
        let log = serde_json::to_value(Log {
            timestamp: Time::of(t),
            level: level as u8,
            message: line,
            name: &self.id,
            file: "",
            line: 0,
        });
        // Plain data always serialises, and a Log fits its schema (tested).
        let bytes = log.map_or_else(
            |_| Vec::new(),
            |v| pb::encode_json("foxglove.Log", &v).unwrap_or_default(),
        );
        self.write(&mut g, Ch::Log, t, &bytes);
    }

    /// Finishes the file and renames it; the counts, or the first error (the `.partial`
    /// file then keeps what was written).
    pub fn finish(&self) -> Result<VehicleCounts, String> {
        let mut g = self.lock();
        if let Some(e) = &g.error {
            return Err(e.clone());
        }
        let Some(mut w) = g.w.take() else {
            return Err(format!("{} was already finished", self.path.display()));
        };
        w.finish()
            .map_err(|e| format!("finishing {}: {e}", self.partial.display()))?;
        drop(w);
        std::fs::rename(&self.partial, &self.path).map_err(|e| {
            format!(
                "renaming {} to {}: {e}",
                self.partial.display(),
                self.path.display()
            )
        })?;
        let c = g.counts;
        Ok(VehicleCounts {
            states: c[Ch::State as usize],
            setpoints: c[Ch::Setpoint as usize],
            logs: c[Ch::Log as usize],
            scenes: c[Ch::Vehicles as usize],
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn state(x: f64, flying: bool) -> VehicleState {
        VehicleState {
            episode: 1,
            tick: 7,
            stamp_s: 1.7e9 + 0.125,
            flying,
            position_enu_m: [x, 2.0, 3.0],
            velocity_enu_m_s: [1.0, 0.0, 0.0],
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            angular_velocity_flu_rad_s: [0.0, 0.0, 0.1],
        }
    }

    #[test]
    fn a_vehicle_recording_holds_every_state_and_setpoint_and_throttles_the_scene() {
        let dir = std::env::temp_dir().join(format!("vehicle-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("uav3.mcap");
        let r = VehicleRecorder::create(&path, 3, &[("mavlink", "udpin:x".into())]).unwrap();
        for k in 0..5 {
            r.state(&state(f64::from(k) + 0.1, k > 0));
        }
        r.setpoint(&VehicleSetpoint::Position {
            position_enu_m: [1.0, 2.0, 3.0],
            yaw_enu_rad: None,
        });
        r.log(Level::Warning, "link lost");
        assert!(!path.exists());
        let c = r.finish().unwrap();
        // Five states within 100 ms: one scene.
        assert_eq!(
            c,
            VehicleCounts {
                states: 5,
                setpoints: 1,
                logs: 1,
                scenes: 1
            }
        );
        assert!(r.finish().is_err(), "finishing twice is an error");
        let bytes = std::fs::read(&path).unwrap();
        let mut states = Vec::new();
        let mut topics = std::collections::BTreeSet::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            topics.insert(m.channel.topic.clone());
            if m.channel.topic == "/bridge/log" {
                // foxglove.Log in protobuf: level 3 (field 2), message (field 3), name
                // (field 4), in that order.
                assert_eq!(m.channel.message_encoding, "protobuf");
                let d = &m.data[..];
                let at = |x: &[u8]| d.windows(x.len()).position(|w| w == x).unwrap();
                assert!(at(&[0x10, 3, 0x1A, 9]) < at(b"link lost"));
                assert!(at(b"link lost") < at(&[0x22, 4, b'u', b'a', b'v', b'3']));
            }
            if m.channel.message_encoding == "protobuf" {
                continue;
            }
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            match m.channel.topic.as_str() {
                "/starling/vehicle/state" => states.push(v),
                "/starling/vehicle/setpoint" => {
                    assert_eq!(v["kind"], "position");
                    assert_eq!(v["uav"], 3);
                    assert_eq!(v["position_enu_m"][2], 3.0);
                }
                _ => {}
            }
        }
        assert_eq!(topics.len(), 5, "{topics:?}");
        assert_eq!(states.len(), 5);
        assert_eq!(states[4]["position_enu_m"][0].as_f64(), Some(4.1));
        assert_eq!(states[0]["flying"], false);
        assert_eq!(states[0]["stamp_s"].as_f64(), Some(1.7e9 + 0.125));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
