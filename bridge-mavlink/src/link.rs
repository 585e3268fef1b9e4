//! The MAVLink connection: opening it (MAVLink 2 only, optional signing, a read timeout so
//! the receiving thread can notice shutdown), the bridge's own HEARTBEAT, and which received
//! frames count as the autopilot.
//!
//! rust-mavlink's blocking connections are `Send + Sync` with separate reader and writer
//! locks, so one thread blocks in `recv` while others send. With `udpin:` nothing can be sent
//! before the first datagram arrives (`send` returns `Ok(0)`): the bridge keeps sending its
//! heartbeat at 1 Hz, and PX4 — which sends first — opens the path.
//!
//! Signing ([`SigningConfig`]): outgoing frames are signed with link id [`SIGNING_LINK_ID`] and
//! rust-mavlink's timestamp (10 µs units since 2015-01-01, monotonic per connection); incoming
//! unsigned or wrongly signed frames are dropped by the reader (`allow_unsigned = false`).

use std::io;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Duration;

use mav::mavlink::dialects::common::{
    MavAutopilot, MavComponent, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use mav::mavlink::{
    consts, write_v2_msg_signed, Connectable, Connection, ConnectionAddress, MAVLinkMessageRaw,
    MAVLinkV2MessageRaw, MavConnection, MavHeader, MavlinkVersion, Message, SigningConfig,
    SigningData,
};

/// Signing link id of the bridge's frames.
pub const SIGNING_LINK_ID: u8 = 0;

/// How long one blocking receive waits on UDP before the thread checks for shutdown.
pub const READ_TIMEOUT: Duration = Duration::from_millis(200);

/// The bridge's component id: MAV_COMP_ID_ONBOARD_COMPUTER (191).
pub const COMPONENT_ID: u8 = MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8;

/// The autopilot's component id: MAV_COMP_ID_AUTOPILOT1 (1).
pub const AUTOPILOT_COMPONENT_ID: u8 = MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8;

/// A blocking connection with the common dialect.
pub type Conn = Connection<MavMessage>;

/// Opens `address` for MAVLink 2 (MAVLink 1 frames are not accepted), signed with `key` if
/// given.
pub fn open(address: &str, key: Option<[u8; 32]>) -> io::Result<Conn> {
    let addr = match ConnectionAddress::parse_address(address)? {
        ConnectionAddress::Udp(c) => ConnectionAddress::Udp(c.read_timeout(READ_TIMEOUT)),
        other => other,
    };
    let mut conn = addr.connect::<MavMessage>()?;
    conn.set_protocol_version(MavlinkVersion::V2);
    conn.set_allow_recv_any_version(false);
    if let Some(key) = key {
        conn.setup_signing(Some(SigningConfig::new(key, SIGNING_LINK_ID, true, false)));
    }
    Ok(conn)
}

/// The bridge's outgoing frames, built here rather than by the connection so that the
/// exact bytes on the wire can also go to the telemetry log: MAVLink 2, the bridge's
/// system id and component [`COMPONENT_ID`], one sequence counter for the link, signed
/// with link id [`SIGNING_LINK_ID`] when a key is given (the connection's own signing
/// then only checks what comes in).
pub struct Framer {
    system_id: u8,
    sequence: AtomicU8,
    signing: Option<SigningData>,
}

impl Framer {
    /// Frames from `system_id`, signed with `key` if given.
    pub fn new(system_id: u8, key: Option<[u8; 32]>) -> Framer {
        Framer {
            system_id,
            sequence: AtomicU8::new(0),
            signing: key.map(|k| {
                SigningData::from_config(SigningConfig::new(k, SIGNING_LINK_ID, true, false))
            }),
        }
    }

    /// `msg` as the next frame.
    pub fn frame(&self, msg: &MavMessage) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            sequence: self.sequence.fetch_add(1, Ordering::Relaxed),
            ..header(self.system_id)
        };
        let mut buf = [0u8; consts::MAX_FRAME_SIZE];
        let mut w = io::Cursor::new(&mut buf[..]);
        // A frame always fits MAX_FRAME_SIZE, so writing into the buffer cannot fail.
        let _ = write_v2_msg_signed(&mut w, header, msg, self.signing.as_ref());
        MAVLinkV2MessageRaw::from_bytes_unparsed(buf)
    }
}

/// A received raw frame's header and message (`None`: a message id or payload the common
/// dialect does not parse).
pub fn parse(raw: &MAVLinkMessageRaw) -> Option<(MavHeader, MavMessage)> {
    let (version, header) = match raw {
        MAVLinkMessageRaw::V1(r) => (
            MavlinkVersion::V1,
            MavHeader {
                system_id: u32::from(r.system_id()),
                component_id: r.component_id(),
                sequence: r.sequence(),
            },
        ),
        MAVLinkMessageRaw::V2(r) => (
            MavlinkVersion::V2,
            MavHeader {
                system_id: r.system_id(),
                component_id: r.component_id(),
                sequence: r.sequence(),
            },
        ),
    };
    let m = MavMessage::parse(version, raw.message_id(), raw.payload()).ok()?;
    Some((header, m))
}

/// A raw frame's bytes as on the wire.
pub fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(r) => r.raw_bytes(),
        MAVLinkMessageRaw::V2(r) => r.raw_bytes(),
    }
}

/// The header of every frame the bridge sends.
pub fn header(system_id: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(system_id),
        component_id: COMPONENT_ID,
        sequence: 0,
    }
}

/// The bridge's heartbeat: an onboard controller, no autopilot of its own.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Whether a HEARTBEAT from `(system, component)` is an autopilot's: component 1 and an
/// autopilot type other than INVALID (a GCS or companion says INVALID).
pub fn is_autopilot_heartbeat(component: u8, hb: &HEARTBEAT_DATA) -> bool {
    component == AUTOPILOT_COMPONENT_ID && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
}

/// Whether an I/O error of `recv` is only the read timeout.
pub fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use mav::mavlink::dialects::common::COMMAND_LONG_DATA;

    #[test]
    fn heartbeat_fields() {
        let MavMessage::HEARTBEAT(h) = heartbeat() else {
            panic!()
        };
        assert_eq!(h.mavtype as u32, 18);
        assert_eq!(h.autopilot as u32, 8);
        assert_eq!(COMPONENT_ID, 191);
        assert!(!is_autopilot_heartbeat(1, &h));
        let px4 = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..h
        };
        assert!(is_autopilot_heartbeat(1, &px4));
        assert!(!is_autopilot_heartbeat(191, &px4));
    }

    /// The framer's bytes are MAVLink 2 frames that rust-mavlink's reader takes back,
    /// with one sequence per link; signed ones pass only the right key.
    #[test]
    fn framer_frames_read_back_with_sequence_and_signature() {
        let port = wire::free_udp_ports(1);
        let key = [9u8; 32];
        let rx = open(&format!("udpin:127.0.0.1:{port}"), Some(key)).unwrap();
        let tx = open(&format!("udpout:127.0.0.1:{port}"), None).unwrap();
        let f = Framer::new(42, Some(key));
        let hb = heartbeat();
        let a = f.frame(&hb);
        let b = f.frame(&hb);
        assert_eq!((a.sequence(), b.sequence()), (0, 1));
        assert_eq!((a.system_id(), a.component_id()), (42, COMPONENT_ID));
        // 10 header + 9 payload + 2 checksum + 13 signature.
        assert_eq!(a.raw_bytes().len(), 10 + 9 + 2 + 13);
        assert_eq!(a.raw_bytes()[0], 0xFD);
        tx.send_raw(&MAVLinkMessageRaw::V2(a)).unwrap();
        let unsigned = Framer::new(43, None).frame(&hb);
        assert_eq!(unsigned.raw_bytes().len(), 10 + 9 + 2);
        tx.send_raw(&MAVLinkMessageRaw::V2(unsigned)).unwrap();
        tx.send_raw(&MAVLinkMessageRaw::V2(b)).unwrap();
        let got = rx.recv_raw().unwrap();
        let (h, m) = parse(&got).unwrap();
        assert_eq!((h.system_id, h.sequence), (42, 0));
        assert_eq!(m, hb);
        assert_eq!(raw_bytes(&got), a.raw_bytes());
        let (h, _) = parse(&rx.recv_raw().unwrap()).unwrap();
        assert_eq!(
            (h.system_id, h.sequence),
            (42, 1),
            "the unsigned frame was dropped"
        );
    }

    /// Two connections on loopback: V2 frames pass; with signing, only the right key passes.
    #[test]
    fn loopback_signing() {
        let port = wire::free_udp_ports(1);
        let key = [9u8; 32];
        let rx = open(&format!("udpin:127.0.0.1:{port}"), Some(key)).unwrap();
        let good = open(&format!("udpout:127.0.0.1:{port}"), Some(key)).unwrap();
        let bad = open(&format!("udpout:127.0.0.1:{port}"), Some([1u8; 32])).unwrap();
        let plain = open(&format!("udpout:127.0.0.1:{port}"), None).unwrap();
        let msg = |c: f32| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: c,
                ..COMMAND_LONG_DATA::DEFAULT
            })
        };
        bad.send(&header(3), &msg(1.0)).unwrap();
        plain.send(&header(4), &msg(2.0)).unwrap();
        good.send(&header(5), &msg(3.0)).unwrap();
        let (h, m) = rx.recv().unwrap();
        assert_eq!(
            h.system_id, 5,
            "the wrongly signed and the unsigned frames were dropped"
        );
        assert_eq!(m, msg(3.0));
    }
}
