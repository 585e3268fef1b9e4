//! The `bench` subcommand: the bridge (a real, separate process: this executable) between a
//! fake PX4 and a Zenoh subscriber that live in this process, so one clock times both ends.
//!
//! - **state latency**: the fake autopilot sends LOCAL_POSITION_NED number `k` with
//!   `x = k` (north) and records when; the subscriber decodes the state batch, reads `k` back
//!   from the ENU position (`y = k`) and records when it arrived. Latency = arrival − send:
//!   MAVLink encode, UDP, the bridge's decode and conversion, the zenoh put, TCP, the
//!   subscriber's decode.
//! - **stream rate**: SET_POSITION_TARGET_LOCAL_NED frames received by the fake autopilot per
//!   second over the measurement window, and their inter-arrival gaps.
//!
//! The fake autopilot heartbeats as PX4 (system 1, component 1) at 1 Hz, ACKs every command
//! with ACCEPTED and applies ARM and DO_SET_MODE, starting at 6 m altitude, so the bridge
//! (`--arm --takeoff-alt 0`) reaches the mission phase after its 1.2 s pre-stream. Output: one
//! JSON object on stdout.

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use mav::mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mav::mavlink::{MavConnection, MavHeader};
use mav::px4::Px4Mode;
use starling_util::percentile;
use wire::{Keys, SessionOptions, StateBatchMsg, WireMsg};
use zenoh::Wait;

use crate::link;

/// Options of `bridge-mavlink bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Measurement window after the warm-up, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// Warm-up before measuring (link-up, pre-stream, mode switch), s.
    #[arg(long, default_value_t = 3.0)]
    pub warmup_s: f64,
    /// Rate of the fake autopilot's LOCAL_POSITION_NED (and ATTITUDE_QUATERNION), Hz.
    #[arg(long, default_value_t = 50.0)]
    pub state_hz: f64,
    /// The bridge's --rate-hz.
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
}

fn free_udp_port() -> anyhow::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

struct Autopilot {
    armed: AtomicBool,
    custom_mode: AtomicU32,
    setpoints: Mutex<Vec<Instant>>,
}

fn px4_header() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

fn heartbeat(ap: &Autopilot) -> MavMessage {
    let armed = ap.armed.load(Ordering::SeqCst);
    let mode = Px4Mode::from_custom_mode(ap.custom_mode.load(Ordering::SeqCst));
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::from_bits_retain(mode.base_mode(armed)),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn summary(mut v: Vec<f64>) -> serde_json_lite::Obj {
    v.sort_by(f64::total_cmp);
    let q = |x: f64| percentile(&v, x).map_or(f64::NAN, |s| s * 1e3);
    serde_json_lite::Obj(vec![
        ("n", v.len() as f64),
        ("p50_ms", q(0.5)),
        ("p99_ms", q(0.99)),
        ("max_ms", v.last().map_or(f64::NAN, |s| s * 1e3)),
    ])
}

/// Minimal JSON writing (the crate has no serde_json dependency).
mod serde_json_lite {
    /// A flat object of numbers.
    pub struct Obj(pub Vec<(&'static str, f64)>);

    impl std::fmt::Display for Obj {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            let items: Vec<String> = self
                .0
                .iter()
                .map(|(k, v)| {
                    if v.is_finite() {
                        format!("\"{k}\": {:.4}", v)
                    } else {
                        format!("\"{k}\": null")
                    }
                })
                .collect();
            write!(f, "{{{}}}", items.join(", "))
        }
    }
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs the benchmark and prints its JSON result.
pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    if !(a.duration_s > 0.0 && a.warmup_s >= 2.0 && a.state_hz > 0.0 && a.state_hz <= 1000.0) {
        bail!("need --duration-s > 0, --warmup-s ≥ 2, 0 < --state-hz ≤ 1000");
    }
    let keys = Keys::new(wire::DEFAULT_PREFIX, "bench").map_err(|e| anyhow!("{e}"))?;
    let zport = wire::free_tcp_port();
    let uport = free_udp_port()?;
    let endpoint = format!("tcp/127.0.0.1:{zport}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let opts = SessionOptions {
        mode: wire::Mode::Router,
        ..SessionOptions::listening(&endpoint)
    };
    let session = rt
        .block_on(opts.open())
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let arrivals: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::new(Mutex::new(Vec::new()));
    let arr = Arc::clone(&arrivals);
    let _sub = session
        .declare_subscriber(keys.cell_state_all())
        .callback(move |s| {
            let t = Instant::now();
            if let Ok(b) = StateBatchMsg::decode(&s.payload().to_bytes()) {
                if let Some(d) = b.states.first() {
                    let k = d.position_enu_m[1].round() as u64;
                    arr.lock().unwrap_or_else(|e| e.into_inner()).push((k, t));
                }
            }
        })
        .wait()
        .map_err(|e| anyhow!("subscribing: {e}"))?;

    let exe = std::env::current_exe().context("finding this executable")?;
    let child = Command::new(exe)
        .args([
            "--uav",
            "0",
            "--swarm",
            "bench",
            "--arm",
            "--takeoff-alt",
            "0",
        ])
        .args(["--mavlink", &format!("udpin:127.0.0.1:{uport}")])
        .args(["--connect", &endpoint, "--cell-side", "1000000"])
        .args(["--rate-hz", &a.rate_hz.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("starting the bridge")?;
    let mut child = KillOnDrop(child);

    let conn = Arc::new(link::open(&format!("udpout:127.0.0.1:{uport}"), None)?);
    let ap = Arc::new(Autopilot {
        armed: AtomicBool::new(false),
        custom_mode: AtomicU32::new(Px4Mode::LOITER.custom_mode()),
        setpoints: Mutex::new(Vec::new()),
    });
    let done = Arc::new(AtomicBool::new(false));
    let (c2, ap2, d2) = (Arc::clone(&conn), Arc::clone(&ap), Arc::clone(&done));
    let rx = std::thread::spawn(move || {
        while !d2.load(Ordering::SeqCst) {
            let Ok((_, m)) = c2.recv() else { continue };
            match m {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => ap2
                    .setpoints
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push(Instant::now()),
                MavMessage::COMMAND_LONG(c) => {
                    match c.command {
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                            ap2.armed.store(c.param1 == 1.0, Ordering::SeqCst)
                        }
                        MavCmd::MAV_CMD_DO_SET_MODE => ap2.custom_mode.store(
                            Px4Mode {
                                main: c.param2 as u8,
                                sub: c.param3 as u8,
                            }
                            .custom_mode(),
                            Ordering::SeqCst,
                        ),
                        _ => {}
                    }
                    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result: MavResult::MAV_RESULT_ACCEPTED,
                        target_system: 245,
                        target_component: 191,
                        ..COMMAND_ACK_DATA::DEFAULT
                    });
                    let _ = c2.send(&px4_header(), &ack);
                }
                _ => {}
            }
        }
    });

    let start = Instant::now();
    let total = Duration::from_secs_f64(a.warmup_s + a.duration_s);
    let measure_from = start + Duration::from_secs_f64(a.warmup_s);
    let period = Duration::from_secs_f64(1.0 / a.state_hz);
    let mut sent: BTreeMap<u64, Instant> = BTreeMap::new();
    let mut k: u64 = 0;
    let mut next = start;
    let mut last_hb: Option<Instant> = None;
    while start.elapsed() < total {
        let now = Instant::now();
        if last_hb.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
            conn.send(&px4_header(), &heartbeat(&ap))?;
            last_hb = Some(now);
        }
        let ms = start.elapsed().as_millis() as u32;
        conn.send(
            &px4_header(),
            &MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: ms,
                q1: 1.0,
                ..ATTITUDE_QUATERNION_DATA::DEFAULT
            }),
        )?;
        let t = Instant::now();
        conn.send(
            &px4_header(),
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: k as f32,
                z: -6.0,
                ..LOCAL_POSITION_NED_DATA::DEFAULT
            }),
        )?;
        if t >= measure_from {
            sent.insert(k, t);
        }
        k += 1;
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    let end = Instant::now();
    std::thread::sleep(Duration::from_millis(200));
    done.store(true, Ordering::SeqCst);
    // SIGTERM so the bridge prints its own summary.
    let _ = Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status();
    let mut bridge_line = String::new();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(5) {
        if let Ok(Some(_)) = child.0.try_wait() {
            if let Some(mut out) = child.0.stdout.take() {
                use std::io::Read;
                let _ = out.read_to_string(&mut bridge_line);
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = rx.join();

    let arrivals = arrivals.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let mut lat = Vec::new();
    for (k, at) in &arrivals {
        if let Some(s) = sent.get(k) {
            lat.push(at.duration_since(*s).as_secs_f64());
        }
    }
    let received = lat.len();
    let sps: Vec<Instant> = ap
        .setpoints
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .copied()
        .filter(|t| *t >= measure_from && *t <= end)
        .collect();
    let window = end.duration_since(measure_from).as_secs_f64();
    let rate = sps.len() as f64 / window;
    let gaps: Vec<f64> = sps
        .windows(2)
        .map(|w| w[1].duration_since(w[0]).as_secs_f64())
        .collect();
    println!(
        "{{\"state_hz\": {}, \"rate_hz\": {}, \"window_s\": {window:.2}, \"states_sent\": {}, \"states_received\": {received}, \"state_latency\": {}, \"setpoint_rate_hz\": {rate:.2}, \"setpoint_gap\": {}, \"bridge_summary\": {:?}}}",
        a.state_hz,
        a.rate_hz,
        sent.len(),
        summary(lat),
        summary(gaps),
        bridge_line.trim()
    );
    drop(_sub);
    let _ = rt.block_on(async { session.close().await });
    Ok(())
}
