//! Key expressions of the Starling key space (DESIGN.md §7).
//!
//! Every key is built here, by a function, from a validated prefix and swarm name; call sites
//! never paste strings together. The layout is
//!
//! | function | key |
//! |---|---|
//! | [`Keys::cell_state`] | `<prefix>/<swarm>/cell/<cx>/<cy>/state` |
//! | [`Keys::scan`] | `<prefix>/<swarm>/uav/<id>/scan` |
//! | [`Keys::view`] | `<prefix>/<swarm>/uav/<id>/view` |
//! | [`Keys::setpoint`] | `<prefix>/<swarm>/uav/<id>/setpoint` |
//! | [`Keys::event`] | `<prefix>/<swarm>/uav/<id>/event` |
//! | [`Keys::mission`] | `<prefix>/<swarm>/mission` |
//! | [`Keys::clock`] | `<prefix>/<swarm>/clock` |
//! | [`Keys::command`] | `<prefix>/<swarm>/command` |
//! | [`Keys::alive`] | `<prefix>/<swarm>/alive/<sim\|agent\|bridge>/<id>` |
//!
//! Ids and cell indices are written in plain decimal (`-3`, `0`, `17`); the parsers accept only
//! that canonical form, so `format → parse` is the identity and `parse → format` gives the key
//! back.
//!
//! ```
//! use wire::{Keys, Role};
//! let keys = Keys::new("starling", "demo").unwrap();
//! assert_eq!(keys.cell_state(-1, 2), "starling/demo/cell/-1/2/state");
//! assert_eq!(keys.parse_uav_id(&keys.setpoint(7)), Some(7));
//! assert_eq!(keys.parse_alive(&keys.alive(Role::Agent, 3)), Some((Role::Agent, 3)));
//! ```

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::WireError;

/// Default first chunk of every key.
pub const DEFAULT_PREFIX: &str = "starling";

/// Who holds a liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The simulation server (`sim`).
    Sim,
    /// One agent process per drone (`agent`).
    Agent,
    /// A MAVLink bridge (`bridge`).
    Bridge,
}

impl Role {
    /// Every role, in key order.
    pub const ALL: [Role; 3] = [Role::Sim, Role::Agent, Role::Bridge];

    /// The key chunk: `"sim"`, `"agent"` or `"bridge"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Agent => "agent",
            Role::Bridge => "bridge",
        }
    }

    /// Inverse of [`Role::as_str`].
    pub fn from_chunk(chunk: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.as_str() == chunk)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Key builder for one swarm under one prefix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Keys {
    prefix: String,
    swarm: String,
}

/// Checks that `name` can be one key-expression chunk with no special meaning.
fn validate_chunk(what: &'static str, name: &str) -> Result<(), WireError> {
    let reason = if name.is_empty() {
        Some("must not be empty")
    } else if name.contains('/') {
        Some("must not contain '/' (one key chunk only)")
    } else if name.contains(['*', '$', '?', '#']) {
        Some("must not contain the key-expression characters '*', '$', '?' or '#'")
    } else if name.chars().any(|c| c.is_whitespace() || c.is_control()) {
        Some("must not contain whitespace or control characters")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(WireError::InvalidName {
            what,
            name: name.to_owned(),
            reason,
        }),
        None => Ok(()),
    }
}

/// Parses a canonical decimal `u32` (no sign, no leading zeros except `"0"`).
fn parse_canonical_u32(s: &str) -> Option<u32> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) || (s.len() > 1 && s.starts_with('0'))
    {
        return None;
    }
    s.parse().ok()
}

/// Parses a canonical decimal `i32` (as written by `i32`'s `Display`).
fn parse_canonical_i32(s: &str) -> Option<i32> {
    let v: i32 = s.parse().ok()?;
    (v.to_string() == s).then_some(v)
}

impl Keys {
    /// Keys under `prefix` for the swarm `swarm`.
    ///
    /// Both must be one non-empty key chunk: no `/`, `*`, `$`, `?`, `#`, whitespace or control
    /// characters.
    pub fn new(prefix: &str, swarm: &str) -> Result<Keys, WireError> {
        validate_chunk("prefix", prefix)?;
        validate_chunk("swarm", swarm)?;
        Ok(Keys {
            prefix: prefix.to_owned(),
            swarm: swarm.to_owned(),
        })
    }

    /// Keys under [`DEFAULT_PREFIX`] for the swarm `swarm`.
    pub fn with_default_prefix(swarm: &str) -> Result<Keys, WireError> {
        Keys::new(DEFAULT_PREFIX, swarm)
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The swarm name.
    pub fn swarm(&self) -> &str {
        &self.swarm
    }

    fn root(&self) -> String {
        format!("{}/{}", self.prefix, self.swarm)
    }

    /// States of the drones inside cell `(cx, cy)`: `<p>/<s>/cell/<cx>/<cy>/state`.
    pub fn cell_state(&self, cx: i32, cy: i32) -> String {
        format!("{}/cell/{cx}/{cy}/state", self.root())
    }

    /// Every cell's states: `<p>/<s>/cell/*/*/state`.
    pub fn cell_state_all(&self) -> String {
        format!("{}/cell/*/*/state", self.root())
    }

    /// Range rays of drone `id`: `<p>/<s>/uav/<id>/scan`.
    pub fn scan(&self, id: u32) -> String {
        format!("{}/uav/{id}/scan", self.root())
    }

    /// View of drone `id` (its block's states and its scan, [`crate::ViewMsg`]):
    /// `<p>/<s>/uav/<id>/view`.
    pub fn view(&self, id: u32) -> String {
        format!("{}/uav/{id}/view", self.root())
    }

    /// Every drone's scan: `<p>/<s>/uav/*/scan`.
    pub fn scan_all(&self) -> String {
        format!("{}/uav/*/scan", self.root())
    }

    /// Setpoint of drone `id`: `<p>/<s>/uav/<id>/setpoint`.
    pub fn setpoint(&self, id: u32) -> String {
        format!("{}/uav/{id}/setpoint", self.root())
    }

    /// Every drone's setpoint: `<p>/<s>/uav/*/setpoint`.
    pub fn setpoint_all(&self) -> String {
        format!("{}/uav/*/setpoint", self.root())
    }

    /// Events of drone `id`: `<p>/<s>/uav/<id>/event`.
    pub fn event(&self, id: u32) -> String {
        format!("{}/uav/{id}/event", self.root())
    }

    /// Every drone's events: `<p>/<s>/uav/*/event`.
    pub fn event_all(&self) -> String {
        format!("{}/uav/*/event", self.root())
    }

    /// The mission queryable: `<p>/<s>/mission`.
    pub fn mission(&self) -> String {
        format!("{}/mission", self.root())
    }

    /// The lockstep clock: `<p>/<s>/clock`.
    pub fn clock(&self) -> String {
        format!("{}/clock", self.root())
    }

    /// Operator commands: `<p>/<s>/command`.
    pub fn command(&self) -> String {
        format!("{}/command", self.root())
    }

    /// Liveliness token of `role` number `id`: `<p>/<s>/alive/<role>/<id>`.
    pub fn alive(&self, role: Role, id: u32) -> String {
        format!("{}/alive/{role}/{id}", self.root())
    }

    /// Every liveliness token of `role`: `<p>/<s>/alive/<role>/*`.
    pub fn alive_all(&self, role: Role) -> String {
        format!("{}/alive/{role}/*", self.root())
    }

    /// The chunks of `key` after `<prefix>/<swarm>/`, or `None` for another swarm.
    fn rest<'k>(&self, key: &'k str) -> Option<std::str::Split<'k, char>> {
        let rest = key
            .strip_prefix(self.prefix.as_str())?
            .strip_prefix('/')?
            .strip_prefix(self.swarm.as_str())?
            .strip_prefix('/')?;
        Some(rest.split('/'))
    }

    /// The drone id of a `<p>/<s>/uav/<id>/<topic>` key (any topic), `None` for anything else.
    pub fn parse_uav_id(&self, key: &str) -> Option<u32> {
        let mut chunks = self.rest(key)?;
        if chunks.next()? != "uav" {
            return None;
        }
        let id = parse_canonical_u32(chunks.next()?)?;
        let topic = chunks.next()?;
        (!topic.is_empty() && chunks.next().is_none()).then_some(id)
    }

    /// The cell of a `<p>/<s>/cell/<cx>/<cy>/state` key, `None` for anything else.
    pub fn parse_cell(&self, key: &str) -> Option<(i32, i32)> {
        let mut chunks = self.rest(key)?;
        if chunks.next()? != "cell" {
            return None;
        }
        let cx = parse_canonical_i32(chunks.next()?)?;
        let cy = parse_canonical_i32(chunks.next()?)?;
        (chunks.next()? == "state" && chunks.next().is_none()).then_some((cx, cy))
    }

    /// Role and id of a `<p>/<s>/alive/<role>/<id>` key, `None` for anything else.
    pub fn parse_alive(&self, key: &str) -> Option<(Role, u32)> {
        let mut chunks = self.rest(key)?;
        if chunks.next()? != "alive" {
            return None;
        }
        let role = Role::from_chunk(chunks.next()?)?;
        let id = parse_canonical_u32(chunks.next()?)?;
        chunks.next().is_none().then_some((role, id))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn keys() -> Keys {
        Keys::new("starling", "s1").unwrap()
    }

    #[test]
    fn formats() {
        let k = keys();
        assert_eq!(k.cell_state(3, -4), "starling/s1/cell/3/-4/state");
        assert_eq!(k.cell_state_all(), "starling/s1/cell/*/*/state");
        assert_eq!(k.scan(5), "starling/s1/uav/5/scan");
        assert_eq!(k.view(5), "starling/s1/uav/5/view");
        assert_eq!(k.scan_all(), "starling/s1/uav/*/scan");
        assert_eq!(k.setpoint(0), "starling/s1/uav/0/setpoint");
        assert_eq!(k.setpoint_all(), "starling/s1/uav/*/setpoint");
        assert_eq!(k.event(12), "starling/s1/uav/12/event");
        assert_eq!(k.event_all(), "starling/s1/uav/*/event");
        assert_eq!(k.mission(), "starling/s1/mission");
        assert_eq!(k.clock(), "starling/s1/clock");
        assert_eq!(k.command(), "starling/s1/command");
        assert_eq!(k.alive(Role::Sim, 0), "starling/s1/alive/sim/0");
        assert_eq!(k.alive(Role::Agent, 9), "starling/s1/alive/agent/9");
        assert_eq!(k.alive(Role::Bridge, 2), "starling/s1/alive/bridge/2");
        assert_eq!(k.alive_all(Role::Agent), "starling/s1/alive/agent/*");
        let d = Keys::with_default_prefix("x").unwrap();
        assert_eq!(d.clock(), "starling/x/clock");
        assert_eq!((d.prefix(), d.swarm()), ("starling", "x"));
    }

    #[test]
    fn every_key_is_a_valid_zenoh_key_expression() {
        let k = keys();
        let all = [
            k.cell_state(i32::MIN, i32::MAX),
            k.cell_state_all(),
            k.scan(u32::MAX),
            k.setpoint_all(),
            k.event_all(),
            k.mission(),
            k.clock(),
            k.command(),
            k.alive(Role::Bridge, 1),
            k.alive_all(Role::Sim),
        ];
        for key in all {
            assert!(zenoh::key_expr::KeyExpr::new(key.clone()).is_ok(), "{key}");
        }
    }

    #[test]
    fn parse_round_trips() {
        let k = keys();
        for id in [0, 1, 42, u32::MAX] {
            assert_eq!(k.parse_uav_id(&k.scan(id)), Some(id));
            assert_eq!(k.parse_uav_id(&k.setpoint(id)), Some(id));
            assert_eq!(k.parse_uav_id(&k.event(id)), Some(id));
            for role in Role::ALL {
                assert_eq!(k.parse_alive(&k.alive(role, id)), Some((role, id)));
            }
        }
        for c in [(0, 0), (-1, 5), (i32::MIN, i32::MAX)] {
            assert_eq!(k.parse_cell(&k.cell_state(c.0, c.1)), Some(c));
        }
    }

    #[test]
    fn parse_rejects_other_keys() {
        let k = keys();
        let other = Keys::new("starling", "s2").unwrap();
        assert_eq!(k.parse_uav_id(&other.scan(1)), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/01/scan"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/+1/scan"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/-1/scan"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/4294967296/scan"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/1"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/1/"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/1/scan/x"), None);
        assert_eq!(k.parse_uav_id("starling/s1/uav/*/scan"), None);
        assert_eq!(k.parse_uav_id("starling/s10/uav/1/scan"), None);
        assert_eq!(k.parse_uav_id("starlingx/s1/uav/1/scan"), None);
        assert_eq!(k.parse_uav_id(&k.clock()), None);
        assert_eq!(k.parse_alive("starling/s1/alive/pilot/1"), None);
        assert_eq!(k.parse_alive("starling/s1/alive/agent/1/x"), None);
        assert_eq!(k.parse_alive("starling/s1/alive/agent"), None);
        assert_eq!(k.parse_alive(&k.alive_all(Role::Agent)), None);
        assert_eq!(k.parse_cell("starling/s1/cell/-0/1/state"), None);
        assert_eq!(k.parse_cell("starling/s1/cell/1/2/scan"), None);
        assert_eq!(k.parse_cell(&k.cell_state_all()), None);
    }

    #[test]
    fn invalid_names_rejected() {
        for bad in [
            "", "a/b", "a*", "$x", "a?b", "a#", "a b", "a\tb", "a\n", "a\u{7}",
        ] {
            assert!(
                matches!(
                    Keys::new(bad, "ok"),
                    Err(WireError::InvalidName { what: "prefix", .. })
                ),
                "{bad:?}"
            );
            assert!(
                matches!(
                    Keys::new("ok", bad),
                    Err(WireError::InvalidName { what: "swarm", .. })
                ),
                "{bad:?}"
            );
        }
        assert!(Keys::new("my-prefix_1.0", "swarm-α").is_ok());
        let msg = Keys::new("starling", "a b").unwrap_err().to_string();
        assert!(msg.contains("swarm") && msg.contains("\"a b\""), "{msg}");
    }
}
