//! Opening zenoh sessions with Starling's defaults (DESIGN.md §7, ECOSYSTEM.md).
//!
//! [`SessionOptions`] is what a binary's command line fills in; [`SessionOptions::to_config`]
//! turns it into a [`zenoh::Config`]:
//!
//! - without a config file: `mode` as given (default peer), multicast scouting **off**
//!   (`scouting/multicast/enabled = false`), gossip **off** (`scouting/gossip/enabled = false`),
//!   `listen/endpoints` **exactly** `listen` — an empty list listens on nothing (zenoh's own default
//!   for a peer is `tcp/[::]:0`, which with gossip builds a full mesh) — and `connect/endpoints`
//!   exactly `connect`. Typical use: the sim-server listens on `tcp/127.0.0.1:7447`, agents
//!   connect to it and listen on nothing.
//! - with `config_file` (zenoh's JSON5, loaded with [`zenoh::Config::from_file`]; TLS, access
//!   control, routers…): the file is the base. `mode` is always set from the options (pass the
//!   file's mode on the command line too). A non-empty `listen` or `connect` replaces the file's
//!   list; an empty one leaves the file's list alone. Scouting (multicast and gossip) stays as
//!   the file says.
//!
//! Sessions need a tokio **multi-thread** runtime: zenoh panics on the current-thread flavour.
//!
//! ```
//! use wire::session::{Mode, SessionOptions};
//! let opts = SessionOptions {
//!     connect: vec!["tcp/127.0.0.1:7447".into()],
//!     ..SessionOptions::default()
//! };
//! let config = opts.to_config().unwrap();
//! assert_eq!(config.get_json("listen/endpoints").unwrap(), "[]");
//! assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
//! assert_eq!(opts.mode, Mode::Peer);
//! ```

use std::fmt;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use zenoh::config::EndPoint;

use crate::WireError;

/// Transport protocols compiled into this build (zenoh features `transport_tcp`,
/// `transport_udp`, `transport_tls`).
pub const PROTOCOLS: &[&str] = &["tcp", "udp", "tls"];

/// zenoh session mode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Peer (default): talks directly to the peers it connects to or that connect to it.
    #[default]
    Peer,
    /// Client: talks only through the router or peer it connects to.
    Client,
    /// Router: routes for clients and peers (any Starling binary can be the router).
    Router,
}

impl Mode {
    /// zenoh's name: `"peer"`, `"client"` or `"router"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Mode {
    type Err = WireError;

    fn from_str(s: &str) -> Result<Mode, WireError> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            _ => Err(WireError::InvalidMode { mode: s.to_owned() }),
        }
    }
}

/// How to open a zenoh session (see the [module docs](self) for the resulting configuration).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionOptions {
    /// Session mode (default peer).
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; empty = none (or the file's).
    pub listen: Vec<String>,
    /// Endpoints to connect to; empty = none (or the file's).
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration file to start from.
    pub config_file: Option<PathBuf>,
}

/// Formats endpoints (already checked by [`parse_endpoint`]) as a JSON array.
fn json_list(endpoints: &[String]) -> String {
    let items: Vec<String> = endpoints.iter().map(|e| format!("\"{e}\"")).collect();
    format!("[{}]", items.join(","))
}

fn set(config: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), WireError> {
    config
        .insert_json5(key, &value)
        .map_err(|e| WireError::Config {
            key,
            value,
            reason: e.to_string(),
        })
}

impl SessionOptions {
    /// A peer that listens on `endpoint` and connects to nothing (the sim-server's default).
    pub fn listening(endpoint: &str) -> SessionOptions {
        SessionOptions {
            listen: vec![endpoint.to_owned()],
            ..SessionOptions::default()
        }
    }

    /// A peer that connects to `endpoint` and listens on nothing (an agent's default).
    pub fn connecting(endpoint: &str) -> SessionOptions {
        SessionOptions {
            connect: vec![endpoint.to_owned()],
            ..SessionOptions::default()
        }
    }

    /// The zenoh configuration these options describe. Every endpoint is checked with
    /// [`parse_endpoint`] first; errors name the endpoint, the file or the configuration key.
    pub fn to_config(&self) -> Result<zenoh::Config, WireError> {
        let listen = self
            .listen
            .iter()
            .map(|e| parse_endpoint(e))
            .collect::<Result<Vec<_>, _>>()?;
        let connect = self
            .connect
            .iter()
            .map(|e| parse_endpoint(e))
            .collect::<Result<Vec<_>, _>>()?;
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| WireError::ConfigFile {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let from_file = self.config_file.is_some();
        set(&mut config, "mode", format!("\"{}\"", self.mode))?;
        if !from_file {
            set(&mut config, "scouting/multicast/enabled", "false".into())?;
            set(&mut config, "scouting/gossip/enabled", "false".into())?;
            // A client waits (retrying) for its router instead of failing when it starts
            // first, as peers and routers already do (zenoh's default gives up at once).
            set(
                &mut config,
                "connect/timeout_ms",
                "{ router: -1, peer: -1, client: -1 }".into(),
            )?;
            set(
                &mut config,
                "connect/exit_on_failure",
                "{ router: false, peer: false, client: false }".into(),
            )?;
            set(
                &mut config,
                "connect/retry",
                "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }".into(),
            )?;
        }
        if !from_file || !listen.is_empty() {
            set(&mut config, "listen/endpoints", json_list(&listen))?;
        }
        if !from_file || !connect.is_empty() {
            set(&mut config, "connect/endpoints", json_list(&connect))?;
        }
        Ok(config)
    }

    /// Opens a session with [`SessionOptions::to_config`]. Needs a tokio multi-thread runtime.
    pub async fn open(&self) -> Result<zenoh::Session, WireError> {
        let config = self.to_config()?;
        zenoh::open(config).await.map_err(|e| WireError::Open {
            mode: self.mode.to_string(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            reason: e.to_string(),
        })
    }
}

fn bad(endpoint: &str, reason: impl Into<String>) -> WireError {
    WireError::InvalidEndpoint {
        endpoint: endpoint.to_owned(),
        reason: reason.into(),
    }
}

/// Checks a zenoh endpoint such as `tcp/127.0.0.1:7447`, `udp/[::1]:7447` or
/// `tcp/localhost:7447` and returns it in zenoh's canonical form.
///
/// Accepted: `<protocol>/<host>:<port>` with a protocol of [`PROTOCOLS`], a host that is an IPv4
/// address, a bracketed IPv6 address or a DNS name, and a port 0–65535; zenoh's optional
/// `?metadata` and `#config` suffixes are passed through. Anything else is an
/// [`WireError::InvalidEndpoint`] saying what is wrong.
pub fn parse_endpoint(s: &str) -> Result<String, WireError> {
    if s.is_empty() {
        return Err(bad(
            s,
            "empty endpoint; expected e.g. \"tcp/127.0.0.1:7447\"",
        ));
    }
    if s.chars()
        .any(|c| c.is_whitespace() || c.is_control() || c == '"' || c == '\\')
    {
        return Err(bad(
            s,
            "must not contain whitespace, control characters, quotes or backslashes",
        ));
    }
    let Some((protocol, rest)) = s.split_once('/') else {
        return Err(bad(
            s,
            "missing protocol; expected <protocol>/<host>:<port>, e.g. \"tcp/127.0.0.1:7447\"",
        ));
    };
    if !PROTOCOLS.contains(&protocol) {
        return Err(bad(
            s,
            format!(
                "protocol {protocol:?} is not supported by this build (supported: {})",
                PROTOCOLS.join(", ")
            ),
        ));
    }
    if rest.is_empty() || rest.starts_with(['?', '#']) {
        return Err(bad(
            s,
            "missing address; expected <host>:<port> after the protocol",
        ));
    }
    // zenoh's own message carries a source location; say what the form is instead.
    let endpoint = EndPoint::from_str(s).map_err(|_| {
        bad(
            s,
            "not of the form <protocol>/<address>[?<metadata>][#<config>]",
        )
    })?;
    let address = endpoint.address();
    let address = address.as_str();
    if address.parse::<SocketAddr>().is_err() {
        let Some((host, port)) = address.rsplit_once(':') else {
            return Err(bad(s, "missing port; expected <host>:<port>"));
        };
        if port.parse::<u16>().is_err() {
            return Err(bad(
                s,
                format!("port {port:?} is not a number in 0..=65535"),
            ));
        }
        let host_ok = !host.is_empty()
            && host.len() <= 253
            && host.split('.').all(|label| {
                !label.is_empty()
                    && !label.starts_with('-')
                    && !label.ends_with('-')
                    && label
                        .bytes()
                        .all(|b| b.is_ascii_alphanumeric() || b == b'-')
            });
        if !host_ok {
            return Err(bad(
                s,
                format!(
                    "host {host:?} is not an IPv4 address, a bracketed IPv6 address or a DNS name"
                ),
            ));
        }
    }
    Ok(endpoint.to_string())
}

/// Where [`free_tcp_port`] and [`free_udp_ports`] look: below Linux's default ephemeral
/// range (32768–60999). A port found free there stays free until it is used, because
/// neither an outgoing connection nor a `bind` to port 0 (of any process) is given one.
/// Picking with `bind(0)` instead returns an ephemeral port, which a Zenoh client's
/// outgoing connection could take before the listener binds it ("Address already in use").
const FREE_PORTS: std::ops::Range<u32> = 20_000..32_768;

/// Hands out `n` consecutive candidate ports: a start that differs per process, then
/// sequentially, so the threads of one process never get the same port twice.
fn next_ports(n: u32) -> u32 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let span = FREE_PORTS.end - FREE_PORTS.start;
    let start = std::process::id().wrapping_mul(2_654_435_761) % span;
    loop {
        let k = NEXT.fetch_add(n, Ordering::Relaxed);
        let first = (start.wrapping_add(k)) % span;
        if first + n <= span {
            return FREE_PORTS.start + first;
        }
    }
}

/// The first of the next `n` consecutive candidates (from [`next_ports`]) that all pass
/// `bindable`, trying at most the whole range.
fn first_free(n: u16, bindable: impl Fn(u16) -> bool) -> Option<u16> {
    (0..FREE_PORTS.end - FREE_PORTS.start)
        .map(|_| next_ports(u32::from(n)) as u16)
        .find(|&base| (0..n).all(|i| bindable(base + i)))
}

/// A TCP port on 127.0.0.1 that was free a moment ago, from [`FREE_PORTS`] (below the
/// kernel's ephemeral range). For tests and local runs; each call of one process returns
/// a different port.
///
/// # Panics
/// If no port of that range can be bound on 127.0.0.1.
pub fn free_tcp_port() -> u16 {
    first_free(1, |p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok())
        .unwrap_or_else(|| panic!("no free TCP port on 127.0.0.1 in {FREE_PORTS:?}"))
}

/// The first of `n` consecutive UDP ports on 127.0.0.1 that were all free a moment ago,
/// from the same range and sequence as [`free_tcp_port`].
///
/// # Panics
/// If `n` is 0 or no such run of ports can be bound.
pub fn free_udp_ports(n: u16) -> u16 {
    assert!(n > 0, "free_udp_ports(0)");
    first_free(n, |p| std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok()).unwrap_or_else(|| {
        panic!("no {n} consecutive free UDP ports on 127.0.0.1 in {FREE_PORTS:?}")
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn free_ports_are_distinct_bindable_and_below_the_ephemeral_range() {
        let mut seen = std::collections::HashSet::new();
        for _ in 0..50 {
            let p = free_tcp_port();
            assert!((20_000..32_768).contains(&p), "{p}");
            assert!(seen.insert(p), "port {p} handed out twice");
            std::net::TcpListener::bind(("127.0.0.1", p)).unwrap();
        }
        let base = free_udp_ports(4);
        assert!((20_000..=32_764).contains(&base), "{base}");
        for i in 0..4 {
            assert!(seen.insert(base + i), "port {} handed out twice", base + i);
            std::net::UdpSocket::bind(("127.0.0.1", base + i)).unwrap();
        }
    }

    #[test]
    fn accepts_good_endpoints() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "udp/127.0.0.1:0",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tcp/my-host.example.org:65535",
            "tls/127.0.0.1:7447",
        ] {
            assert_eq!(parse_endpoint(ok).unwrap(), ok);
        }
    }

    #[test]
    fn rejects_garbage_with_a_reason() {
        for (badep, why) in [
            ("", "empty"),
            ("127.0.0.1:7447", "missing protocol"),
            ("tcp/", "missing address"),
            ("tcp/?a=b", "missing address"),
            ("tcp/127.0.0.1", "missing port"),
            ("tcp/127.0.0.1:99999", "port"),
            ("tcp/127.0.0.1:http", "port"),
            ("tcp/:7447", "host"),
            ("tcp/bad_host:1", "host"),
            ("tcp/a..b:1", "host"),
            ("foo/1.2.3.4:5", "not supported"),
            ("quic/127.0.0.1:7447", "not supported"),
            ("tcp/127.0.0.1 :7447", "whitespace"),
            ("tcp/\"x\":1", "quotes"),
            ("garbage", "missing protocol"),
        ] {
            let err = parse_endpoint(badep).unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, WireError::InvalidEndpoint { .. }), "{badep}");
            assert!(msg.contains(why), "{badep:?}: {msg}");
            assert!(msg.contains(&format!("{badep:?}")), "{msg}");
        }
    }

    #[test]
    fn mode_names() {
        for m in [Mode::Peer, Mode::Client, Mode::Router] {
            assert_eq!(m.as_str().parse::<Mode>().unwrap(), m);
        }
        assert!("Peer".parse::<Mode>().is_err());
        assert_eq!(Mode::default(), Mode::Peer);
    }

    #[test]
    fn default_config() {
        let c = SessionOptions::default().to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(c.get_json("connect/endpoints").unwrap(), "[]");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert!(c
            .get_json("connect/timeout_ms")
            .unwrap()
            .contains("\"client\":-1"));
    }

    #[test]
    fn explicit_endpoints_and_mode() {
        let opts = SessionOptions {
            mode: Mode::Router,
            listen: vec!["tcp/127.0.0.1:7447".into(), "udp/127.0.0.1:7448".into()],
            connect: vec!["tcp/127.0.0.1:7449".into()],
            config_file: None,
        };
        let c = opts.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"router\"");
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7447","udp/127.0.0.1:7448"]"#
        );
        assert_eq!(
            c.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7449"]"#
        );
        let bad = SessionOptions::connecting("tcp/127.0.0.1:x").to_config();
        assert!(bad.unwrap_err().to_string().contains("tcp/127.0.0.1:x"));
    }

    #[test]
    fn missing_config_file_names_the_path() {
        let opts = SessionOptions {
            config_file: Some(PathBuf::from("/nonexistent/zenoh.json5")),
            ..SessionOptions::default()
        };
        let err = opts.to_config().unwrap_err();
        assert!(matches!(err, WireError::ConfigFile { .. }));
        assert!(
            err.to_string().contains("/nonexistent/zenoh.json5"),
            "{err}"
        );
    }
}
