//! One vehicle's UDP link: MAVLink 2 framing (optionally signed), the peer address, and
//! the receive thread that hands every message to the vehicle and sends its replies at
//! once (PX4 ACKs within ~10 ms; here within the time to lock the vehicle).
//!
//! The socket is bound on 127.0.0.1 (ephemeral port); messages go to the configured
//! target (127.0.0.1:(P + i)) until something sends to the vehicle, then to the last
//! sender, as PX4 does. One message per datagram. Incoming frames may be MAVLink 1 or 2;
//! with a signing key, only correctly signed MAVLink 2 frames are accepted and every
//! outgoing frame is signed.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mav::mavlink::dialects::common::MavMessage;
use mav::mavlink::error::MessageReadError;
use mav::mavlink::{MavHeader, MavlinkReader, SigningConfig, SigningData};

use super::px4::Px4Vehicle;

/// Component id of every simulated vehicle (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;

/// A MAVLink 2 signing key file's contents: exactly 32 bytes.
pub fn read_signing_key(path: &std::path::Path) -> anyhow::Result<[u8; 32]> {
    let bytes = std::fs::read(path)
        .map_err(|e| anyhow::anyhow!("reading the signing key {}: {e}", path.display()))?;
    <[u8; 32]>::try_from(bytes.as_slice()).map_err(|_| {
        anyhow::anyhow!(
            "the signing key {} must be exactly 32 bytes, it has {}",
            path.display(),
            bytes.len()
        )
    })
}

struct LinkState {
    peer: SocketAddr,
    seq: u8,
}

/// One vehicle's socket.
pub struct Link {
    socket: UdpSocket,
    sysid: u8,
    state: Mutex<LinkState>,
    signing: Option<SigningData>,
    /// Frames dropped on receive (bad CRC, bad or missing signature, unknown message).
    pub dropped: AtomicU64,
}

/// Encodes `msg` from (`sysid`, component 1) as one MAVLink 2 frame.
pub fn encode(
    sysid: u8,
    seq: u8,
    msg: &MavMessage,
    signing: Option<&SigningData>,
) -> io::Result<Vec<u8>> {
    let header = MavHeader {
        system_id: u32::from(sysid),
        component_id: COMPONENT_ID,
        sequence: seq,
    };
    let mut buf = Vec::with_capacity(300);
    mav::mavlink::write_v2_msg_signed(&mut buf, header, msg, signing)
        .map_err(|e| io::Error::other(format!("encoding a MAVLink frame: {e}")))?;
    Ok(buf)
}

/// Decodes every frame of one datagram (MAVLink 1 or 2; with `signing`, only frames it
/// accepts). Returns the messages and the number of frames dropped.
pub fn decode(
    datagram: &[u8],
    signing: Option<&SigningData>,
) -> (Vec<(MavHeader, MavMessage)>, u64) {
    let mut reader = MavlinkReader::new(datagram);
    let mut out = Vec::new();
    let mut dropped = 0;
    // A datagram of n bytes holds at most n / 8 frames (the smallest MAVLink 1 frame).
    for _ in 0..=datagram.len() / 8 {
        match reader.read_any_message_signed::<MavMessage>(signing) {
            Ok(m) => out.push(m),
            Err(MessageReadError::Io(_)) => break,
            Err(_) => dropped += 1,
        }
    }
    (out, dropped)
}

impl Link {
    /// Binds 127.0.0.1 on an ephemeral port for vehicle `sysid`, first sending to `target`.
    pub fn bind(sysid: u8, target: SocketAddr, key: Option<[u8; 32]>) -> io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.set_read_timeout(Some(Duration::from_millis(50)))?;
        Ok(Self {
            socket,
            sysid,
            state: Mutex::new(LinkState {
                peer: target,
                seq: 0,
            }),
            signing: key.map(|k| SigningData::from_config(SigningConfig::new(k, 0, true, false))),
            dropped: AtomicU64::new(0),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    fn lock(&self) -> MutexGuard<'_, LinkState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends `msgs` to the current peer, one datagram each. Send errors (nobody listening
    /// yet) are ignored, as a UDP autopilot does.
    pub fn send(&self, msgs: &[MavMessage]) {
        if msgs.is_empty() {
            return;
        }
        let mut st = self.lock();
        for m in msgs {
            match encode(self.sysid, st.seq, m, self.signing.as_ref()) {
                Ok(frame) => {
                    st.seq = st.seq.wrapping_add(1);
                    let _ = self.socket.send_to(&frame, st.peer);
                }
                Err(e) => eprintln!("sim-server: vehicle {}: {e}", self.sysid),
            }
        }
    }

    /// Waits up to the socket's read timeout (50 ms) for one datagram; makes its sender the
    /// peer and returns its messages.
    pub fn recv(&self, buf: &mut [u8]) -> Vec<(MavHeader, MavMessage)> {
        let Ok((n, from)) = self.socket.recv_from(buf) else {
            return Vec::new();
        };
        let (msgs, dropped) = decode(&buf[..n], self.signing.as_ref());
        if dropped > 0 {
            self.dropped.fetch_add(dropped, Ordering::Relaxed);
        }
        if !msgs.is_empty() {
            self.lock().peer = from;
        }
        msgs
    }
}

/// Starts the receive thread of one vehicle: every message goes to `vehicle.handle` (time
/// = seconds since `epoch`), and its replies are sent at once. Ends when `stop` is set.
pub fn spawn_receiver(
    link: Arc<Link>,
    vehicle: Arc<Mutex<Px4Vehicle>>,
    epoch: Instant,
    stop: Arc<AtomicBool>,
) -> io::Result<JoinHandle<()>> {
    let sysid = link.sysid;
    std::thread::Builder::new()
        .name(format!("mavlink-{sysid}"))
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            while !stop.load(Ordering::Relaxed) {
                for (h, m) in link.recv(&mut buf) {
                    let now = epoch.elapsed().as_secs_f64();
                    let src_sys = u8::try_from(h.system_id).unwrap_or(u8::MAX);
                    let replies = vehicle.lock().unwrap_or_else(|e| e.into_inner()).handle(
                        &m,
                        src_sys,
                        h.component_id,
                        now,
                    );
                    link.send(&replies);
                }
            }
        })
}
