//! One vehicle's bridge settings ([`BridgeConfig`]), the strict `--vehicles` TOML file, and
//! the signing-key file.
//!
//! A vehicles file has one `[[vehicle]]` table per drone. `uav` and `mavlink` are required;
//! every other key defaults to the command-line value:
//!
//! ```toml
//! [[vehicle]]
//! uav = 0
//! mavlink = "udpin:127.0.0.1:14540"
//! origin_enu = [0.0, 0.0, 0.0]
//!
//! [[vehicle]]
//! uav = 1
//! mavlink = "udpin:127.0.0.1:14541"
//! origin_enu = [4.0, 0.0, 0.0]
//! autopilot = "px4"        # or "ardupilot"
//! takeoff_alt_m = 5.0
//! arm = true
//! # signing_key = "keys/uav1.key", cell_side_m, agent_hold_s, agent_land_s, rate_hz,
//! # max_speed_m_s, system_id, link_timeout_s, record = "uav1.tlog" (its own: never
//! # taken from the command line)
//! ```
//!
//! Unknown keys are errors that name the file and the key; so are out-of-range values,
//! duplicate `uav`s and duplicate `mavlink` addresses.
//!
//! ```
//! use bridge_mavlink::config::{parse_vehicles, BridgeConfig};
//! let defaults = BridgeConfig::default();
//! let text = "[[vehicle]]\nuav = 1\nmavlink = \"udpin:127.0.0.1:14541\"\n";
//! let v = parse_vehicles(text, "v.toml", &defaults).unwrap();
//! assert_eq!((v[0].uav, v[0].rate_hz), (1, defaults.rate_hz));
//! let err = parse_vehicles("[[vehicle]]\nuav = 1\nmavlink = \"udpin:x:1\"\norigin = [0, 0, 0]\n", "v.toml", &defaults).unwrap_err();
//! assert!(err.to_string().contains("v.toml") && err.to_string().contains("origin"));
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::handshake::Autopilot;

/// A configuration error; every variant names the file or flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("reading {path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The TOML does not parse or has unknown keys.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// toml's message (names the key and the line).
        reason: String,
    },
    /// A value is out of range.
    #[error("{source_name}: `{key}` = {value}: {reason}")]
    Invalid {
        /// The file (or `command line`).
        source_name: String,
        /// The key or flag.
        key: String,
        /// The value.
        value: String,
        /// The allowed range.
        reason: String,
    },
    /// A signing key file that is not exactly 32 bytes.
    #[error("signing key file {path}: {len} bytes; it must hold exactly 32 raw key bytes")]
    KeyLength {
        /// The file.
        path: String,
        /// Its length.
        len: usize,
    },
}

/// Everything one vehicle's bridge needs (besides the shared zenoh session and keys).
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeConfig {
    /// Drone id on the Zenoh side.
    pub uav: u32,
    /// rust-mavlink address: `udpin:127.0.0.1:14540`, `udpout:…`, `tcpout:…`,
    /// `serial:/dev/ttyACM0:921600`.
    pub mavlink: String,
    /// PX4 or ArduPilot.
    pub autopilot: Autopilot,
    /// Take-off altitude, world ENU z, m.
    pub takeoff_alt_m: f64,
    /// A 32-byte MAVLink 2 signing key file.
    pub signing_key: Option<PathBuf>,
    /// Arm, switch mode, take off and start as soon as the link is up.
    pub arm: bool,
    /// World ENU position of the vehicle's local NED origin, m.
    pub origin_enu_m: [f64; 3],
    /// Side of the state cells, m (default: the mission's d_com_m).
    pub cell_side_m: Option<f64>,
    /// Agent silence before the position hold, s.
    pub agent_hold_s: f64,
    /// Agent silence before landing, s.
    pub agent_land_s: f64,
    /// Setpoint stream rate, Hz.
    pub rate_hz: f64,
    /// Setpoints faster than this are rejected, m/s.
    pub max_speed_m_s: f64,
    /// The bridge's own MAVLink system id.
    pub system_id: u8,
    /// No autopilot heartbeat for this long = link lost, s.
    pub link_timeout_s: f64,
    /// Record the link's raw MAVLink traffic in this telemetry log (`.tlog`; see
    /// [`crate::tlog`]), or (`.mcap`) the vehicle's recording there and the telemetry
    /// log beside it ([`BridgeConfig::record_paths`]).
    pub record: Option<PathBuf>,
}

impl BridgeConfig {
    /// Where `record` puts the telemetry log and the vehicle's MCAP recording (none for
    /// a `.tlog`): `uav1.mcap` → (`uav1.tlog`, `uav1.mcap`).
    pub fn record_paths(&self) -> (Option<PathBuf>, Option<PathBuf>) {
        match &self.record {
            Some(r) if r.extension().and_then(|e| e.to_str()) == Some("mcap") => {
                (Some(r.with_extension("tlog")), Some(r.clone()))
            }
            Some(r) => (Some(r.clone()), None),
            None => (None, None),
        }
    }
}

/// Default MAVLink system id of the bridge: 245, the companion-computer id MAVSDK uses
/// (not 255, which ground stations use, so a GCS can share the link).
pub const DEFAULT_SYSTEM_ID: u8 = 245;

impl Default for BridgeConfig {
    /// Drone 0 on PX4's first offboard port, take-off to 5 m, 20 Hz stream, hold after 0.5 s
    /// and land after 5 s of agent silence, 15 m/s speed limit, link lost after 3 s.
    fn default() -> BridgeConfig {
        BridgeConfig {
            uav: 0,
            mavlink: "udpin:127.0.0.1:14540".into(),
            autopilot: Autopilot::Px4,
            takeoff_alt_m: 5.0,
            signing_key: None,
            arm: false,
            origin_enu_m: [0.0; 3],
            cell_side_m: None,
            agent_hold_s: 0.5,
            agent_land_s: 5.0,
            rate_hz: 20.0,
            max_speed_m_s: 15.0,
            system_id: DEFAULT_SYSTEM_ID,
            link_timeout_s: 3.0,
            record: None,
        }
    }
}

fn invalid(src: &str, key: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        source_name: src.to_owned(),
        key: key.to_owned(),
        value: value.to_string(),
        reason: reason.to_owned(),
    }
}

impl BridgeConfig {
    /// Checks every value; `src` names the file or "command line" in the error.
    pub fn validate(&self, src: &str) -> Result<(), ConfigError> {
        mav::mavlink::ConnectionAddress::parse_address(&self.mavlink).map_err(|e| {
            invalid(
                src,
                "mavlink",
                &self.mavlink,
                &format!("{e}; expected udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD"),
            )
        })?;
        if self.mavlink.starts_with("file:") {
            return Err(invalid(
                src,
                "mavlink",
                &self.mavlink,
                "file: is not a link to an autopilot",
            ));
        }
        if !self.takeoff_alt_m.is_finite() {
            return Err(invalid(
                src,
                "takeoff_alt_m",
                self.takeoff_alt_m,
                "must be finite",
            ));
        }
        if !self.origin_enu_m.iter().all(|x| x.is_finite()) {
            return Err(invalid(
                src,
                "origin_enu",
                format!("{:?}", self.origin_enu_m),
                "must be finite",
            ));
        }
        if let Some(s) = self.cell_side_m {
            if !(s.is_finite() && s > 0.0) {
                return Err(invalid(
                    src,
                    "cell_side_m",
                    s,
                    "must be positive and finite",
                ));
            }
        }
        if !(self.agent_hold_s.is_finite() && self.agent_hold_s > 0.0) {
            return Err(invalid(
                src,
                "agent_hold_s",
                self.agent_hold_s,
                "must be positive",
            ));
        }
        if !(self.agent_land_s.is_finite() && self.agent_land_s > self.agent_hold_s) {
            return Err(invalid(
                src,
                "agent_land_s",
                self.agent_land_s,
                "must be larger than agent_hold_s",
            ));
        }
        if !(5.0..=200.0).contains(&self.rate_hz) {
            return Err(invalid(
                src,
                "rate_hz",
                self.rate_hz,
                "must be in 5..=200 Hz (PX4 needs > 2 Hz)",
            ));
        }
        if !(self.max_speed_m_s.is_finite() && self.max_speed_m_s > 0.0) {
            return Err(invalid(
                src,
                "max_speed_m_s",
                self.max_speed_m_s,
                "must be positive",
            ));
        }
        if self.system_id == 0 {
            return Err(invalid(src, "system_id", 0, "must be in 1..=255"));
        }
        if !(self.link_timeout_s.is_finite() && self.link_timeout_s >= 1.5) {
            return Err(invalid(
                src,
                "link_timeout_s",
                self.link_timeout_s,
                "must be ≥ 1.5 s (heartbeats come at 1 Hz)",
            ));
        }
        if let Some(r) = &self.record {
            if !matches!(
                r.extension().and_then(|e| e.to_str()),
                Some("tlog" | "mcap")
            ) {
                return Err(invalid(
                    src,
                    "record",
                    r.display(),
                    "give a FILE.tlog (the link's raw MAVLink traffic) or a FILE.mcap (the vehicle's states, setpoints and log for Foxglove, and FILE.tlog beside it)",
                ));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VehicleEntry {
    uav: u32,
    mavlink: String,
    autopilot: Option<Autopilot>,
    takeoff_alt_m: Option<f64>,
    signing_key: Option<PathBuf>,
    arm: Option<bool>,
    origin_enu: Option<[f64; 3]>,
    cell_side_m: Option<f64>,
    agent_hold_s: Option<f64>,
    agent_land_s: Option<f64>,
    rate_hz: Option<f64>,
    max_speed_m_s: Option<f64>,
    system_id: Option<u8>,
    link_timeout_s: Option<f64>,
    record: Option<PathBuf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VehiclesFile {
    vehicle: Vec<VehicleEntry>,
}

/// Parses a vehicles file's text (`path` is for messages); keys not given take the value of
/// `defaults`.
pub fn parse_vehicles(
    text: &str,
    path: &str,
    defaults: &BridgeConfig,
) -> Result<Vec<BridgeConfig>, ConfigError> {
    let file: VehiclesFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    if file.vehicle.is_empty() {
        return Err(invalid(
            path,
            "vehicle",
            "[]",
            "at least one [[vehicle]] table is needed",
        ));
    }
    let mut out: Vec<BridgeConfig> = Vec::new();
    for (i, e) in file.vehicle.into_iter().enumerate() {
        let d = defaults.clone();
        let c = BridgeConfig {
            uav: e.uav,
            mavlink: e.mavlink,
            autopilot: e.autopilot.unwrap_or(d.autopilot),
            takeoff_alt_m: e.takeoff_alt_m.unwrap_or(d.takeoff_alt_m),
            signing_key: e.signing_key.or(d.signing_key),
            arm: e.arm.unwrap_or(d.arm),
            origin_enu_m: e.origin_enu.unwrap_or(d.origin_enu_m),
            cell_side_m: e.cell_side_m.or(d.cell_side_m),
            agent_hold_s: e.agent_hold_s.unwrap_or(d.agent_hold_s),
            agent_land_s: e.agent_land_s.unwrap_or(d.agent_land_s),
            rate_hz: e.rate_hz.unwrap_or(d.rate_hz),
            max_speed_m_s: e.max_speed_m_s.unwrap_or(d.max_speed_m_s),
            system_id: e.system_id.unwrap_or(d.system_id),
            link_timeout_s: e.link_timeout_s.unwrap_or(d.link_timeout_s),
            // Each vehicle its own log: never the command line's.
            record: e.record,
        };
        let src = format!("{path} (vehicle {i})");
        c.validate(&src)?;
        if out.iter().any(|o| o.uav == c.uav) {
            return Err(invalid(&src, "uav", c.uav, "appears twice"));
        }
        if out.iter().any(|o| o.mavlink == c.mavlink) {
            return Err(invalid(&src, "mavlink", &c.mavlink, "appears twice"));
        }
        if let Some(r) = &c.record {
            // `a.mcap` also writes `a.tlog`: two vehicles may not share either file.
            let tlog = c.record_paths().0;
            if out.iter().any(|o| o.record_paths().0 == tlog) {
                return Err(invalid(
                    &src,
                    "record",
                    r.display(),
                    "appears twice (FILE.mcap also writes FILE.tlog)",
                ));
            }
        }
        out.push(c);
    }
    Ok(out)
}

/// Reads and parses a vehicles file.
pub fn load_vehicles(
    path: &Path,
    defaults: &BridgeConfig,
) -> Result<Vec<BridgeConfig>, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        path: name.clone(),
        reason: e.to_string(),
    })?;
    parse_vehicles(&text, &name, defaults)
}

/// Reads a signing key: exactly 32 raw bytes.
pub fn load_signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ConfigError::Read {
        path: name.clone(),
        reason: e.to_string(),
    })?;
    <[u8; 32]>::try_from(bytes.as_slice()).map_err(|_| ConfigError::KeyLength {
        path: name,
        len: bytes.len(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const TWO: &str = r#"
[[vehicle]]
uav = 0
mavlink = "udpin:127.0.0.1:14540"

[[vehicle]]
uav = 1
mavlink = "udpin:127.0.0.1:14541"
origin_enu = [4.0, -2.0, 0.5]
autopilot = "ardupilot"
rate_hz = 30.0
arm = true
"#;

    #[test]
    fn parses_with_defaults() {
        let d = BridgeConfig {
            takeoff_alt_m: 3.0,
            ..BridgeConfig::default()
        };
        let v = parse_vehicles(TWO, "v.toml", &d).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].takeoff_alt_m, 3.0);
        assert_eq!(v[0].autopilot, Autopilot::Px4);
        assert_eq!(v[1].origin_enu_m, [4.0, -2.0, 0.5]);
        assert_eq!(v[1].autopilot, Autopilot::Ardupilot);
        assert_eq!((v[1].rate_hz, v[1].arm), (30.0, true));
        // A log is per vehicle, never inherited from the command line.
        let d = BridgeConfig {
            record: Some("cli.tlog".into()),
            ..BridgeConfig::default()
        };
        let text = TWO.replace("arm = true", "arm = true\nrecord = \"logs/uav1.tlog\"");
        let v = parse_vehicles(&text, "v.toml", &d).unwrap();
        assert_eq!(v[0].record, None);
        assert_eq!(v[1].record, Some(PathBuf::from("logs/uav1.tlog")));
    }

    #[test]
    fn strict() {
        let d = BridgeConfig::default();
        let cases = [
            (TWO.replace("rate_hz", "rate"), "rate"),
            (
                TWO.replace("autopilot = \"ardupilot\"", "autopilot = \"apm\""),
                "apm",
            ),
            (TWO.replace("uav = 1", "uav = 0"), "uav"),
            (TWO.replace("14541", "14540"), "appears twice"),
            (TWO.replace("rate_hz = 30.0", "rate_hz = 1.0"), "rate_hz"),
            (
                TWO.replace("udpin:127.0.0.1:14541", "carrier-pigeon:1"),
                "mavlink",
            ),
            (format!("{TWO}\n[extra]\nx = 1\n"), "extra"),
            ("vehicle = []".to_string(), "at least one"),
            (TWO.replace("uav = 1\n", ""), "uav"),
            (
                TWO.replace("arm = true", "arm = true\nrecord = \"uav1.csv\""),
                "FILE.tlog",
            ),
            (
                TWO.replace("uav = 0\n", "uav = 0\nrecord = \"a.tlog\"\n")
                    .replace("arm = true", "arm = true\nrecord = \"a.tlog\""),
                "record",
            ),
            (
                TWO.replace("uav = 0\n", "uav = 0\nrecord = \"a.mcap\"\n")
                    .replace("arm = true", "arm = true\nrecord = \"a.tlog\""),
                "also writes",
            ),
        ];
        for (text, needle) in cases {
            let e = parse_vehicles(&text, "cfg/v.toml", &d)
                .unwrap_err()
                .to_string();
            assert!(e.contains("cfg/v.toml"), "{e}");
            assert!(e.contains(needle), "{needle}: {e}");
        }
    }

    #[test]
    fn signing_key_must_be_32_bytes() {
        let dir = std::env::temp_dir().join(format!("bridge-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.key");
        std::fs::write(&good, [7u8; 32]).unwrap();
        assert_eq!(load_signing_key(&good).unwrap(), [7u8; 32]);
        let bad = dir.join("bad.key");
        std::fs::write(&bad, [7u8; 31]).unwrap();
        let e = load_signing_key(&bad).unwrap_err().to_string();
        assert!(
            e.contains("bad.key") && e.contains("31 bytes") && e.contains("32"),
            "{e}"
        );
        let e = load_signing_key(&dir.join("none.key"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.key"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn defaults_are_valid() {
        BridgeConfig::default().validate("defaults").unwrap();
        let c = BridgeConfig {
            agent_land_s: 0.4,
            ..BridgeConfig::default()
        };
        assert!(c
            .validate("cli")
            .unwrap_err()
            .to_string()
            .contains("agent_land_s"));
    }
}
