//! Fuzzing every decoder of what comes from outside a process: the wire codec (every
//! Zenoh payload), MAVLink from an autopilot (the common dialect's message parser the
//! bridge runs on each frame, and the bridge's conversion of ODOMETRY into a published
//! state), the config loaders (scenario files, vehicles files) and the checkpoint loader.
//! Random and mutated inputs; each must give a value or a typed error with a message,
//! never a panic (a panic fails the test and prints the input).
//!
//! `STARLING_FUZZ_ITERS=N` runs every target N times (the long run is
//! `STARLING_FUZZ_ITERS=1000000 cargo test --release -p starling-tests --test fuzz`);
//! without it each target runs the count in its `iters` call, which keeps the file to
//! seconds in CI. The inputs come from a fixed seed (`STARLING_FUZZ_SEED` changes it), so
//! a failure reproduces.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use bridge_mavlink::config::{parse_vehicles, BridgeConfig};
use bridge_mavlink::convert::drone_state_from_odometry;
use flock::scenario::Scenario;
use mav::mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};
use mav::mavlink::{MavlinkVersion, Message};
use policy_infer::checkpoint::fnv64;
use policy_infer::ActorCheckpoint;
use starling_tests::{fresh_dir, root};
use wire::{
    ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DroneStateMsg, EventKindMsg, EventMsg,
    MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, WireMsg, YawMsg,
    WIRE_VERSION,
};

/// The iterations of a target: `STARLING_FUZZ_ITERS`, or `default`.
fn iters(default: u64) -> u64 {
    std::env::var("STARLING_FUZZ_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// splitmix64: a fixed, fast stream of inputs.
struct Rng(u64);

impl Rng {
    fn new(target: u64) -> Self {
        let seed = std::env::var("STARLING_FUZZ_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0x5EED_F022);
        Rng(seed ^ target.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }

    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

const INTERESTING_BYTES: [u8; 8] = [0x00, 0xFF, 0x7F, 0x80, 0x01, 0xFE, 0x7E, 0x3F];

/// One to four byte-level edits of `base`: overwrite, interesting byte, delete a range,
/// insert random bytes, duplicate a range, truncate.
fn mutate(rng: &mut Rng, base: &[u8]) -> Vec<u8> {
    let mut b = base.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = b.len();
        match rng.below(6) {
            0 if len > 0 => {
                let i = rng.below(len);
                b[i] = rng.next() as u8;
            }
            1 if len > 0 => {
                let i = rng.below(len);
                b[i] = INTERESTING_BYTES[rng.below(INTERESTING_BYTES.len())];
            }
            2 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(16));
                b.drain(i..i + n);
            }
            3 => {
                let i = rng.below(len + 1);
                let n = 1 + rng.below(16);
                let ins = rng.bytes(n);
                b.splice(i..i, ins);
            }
            4 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(32));
                let dup: Vec<u8> = b[i..i + n].to_vec();
                b.splice(i..i, dup);
            }
            _ if len > 0 => b.truncate(rng.below(len)),
            _ => {}
        }
    }
    b
}

const INTERESTING_NUMBERS: [&str; 16] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "-9223372036854775808",
    "4294967296",
    "65536",
    "0.0",
    "1e9",
    "100000",
    "2",
];

/// A text config with one to three edits that keep it text: a number replaced by an
/// interesting one (what reaches validation), a line dropped or repeated, or byte edits.
fn mutate_text(rng: &mut Rng, base: &str) -> String {
    let mut s = base.to_string();
    for _ in 0..1 + rng.below(3) {
        match rng.below(4) {
            0 | 1 => {
                // A run of digits (with sign, point, exponent) somewhere in the text.
                let b = s.as_bytes();
                let starts: Vec<usize> = (0..b.len())
                    .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_digit()))
                    .collect();
                if starts.is_empty() {
                    continue;
                }
                let i = starts[rng.below(starts.len())];
                let mut j = i;
                while j < b.len() && (b[j].is_ascii_digit() || b"._eE+-".contains(&b[j])) {
                    j += 1;
                }
                let n = INTERESTING_NUMBERS[rng.below(INTERESTING_NUMBERS.len())];
                s.replace_range(i..j, n);
            }
            2 => {
                let mut lines: Vec<&str> = s.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let i = rng.below(lines.len());
                if rng.below(2) == 0 {
                    lines.remove(i);
                } else {
                    lines.insert(i, lines[i]);
                }
                s = lines.join("\n");
            }
            _ => s = String::from_utf8_lossy(&mutate(rng, s.as_bytes())).into_owned(),
        }
    }
    s
}

/// Runs `f` on `input`; a panic fails the test with the input shown by `show`.
fn no_panic<T: ?Sized>(what: &str, input: &T, show: impl Fn(&T) -> String, f: impl FnOnce(&T)) {
    if catch_unwind(AssertUnwindSafe(|| f(input))).is_err() {
        panic!("{what}: panicked on input {}", show(input));
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

// --- the wire codec --------------------------------------------------------------------

fn sample_wire_messages() -> Vec<Vec<u8>> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let drone = |id: u32| DroneStateMsg {
        id,
        flying: id % 2 == 0,
        position_enu_m: [1.5, -2.25, 10.0 + f64::from(id)],
        velocity_enu_m_s: [0.5, 0.0, -0.125],
        attitude_wxyz: [h, 0.0, 0.0, h],
        angular_velocity_flu_rad_s: [0.01, -0.02, 0.03],
        stamp_s: 1_767_225_600.125,
    };
    vec![
        StateBatchMsg {
            episode: 7,
            tick: 99,
            time_s: 12.34,
            cell: (-1, 2),
            states: vec![drone(4), drone(9), drone(10)],
        }
        .to_bytes(),
        ScanMsg {
            episode: 1,
            tick: 5,
            id: 3,
            rays_m: vec![6.0, 2.5, 0.25, 6.0],
        }
        .to_bytes(),
        ViewMsg {
            episode: 1,
            tick: 5,
            time_s: 0.1,
            id: 4,
            cell: (0, -1),
            states: vec![drone(4), drone(9)],
            rays_m: vec![6.0, 1.5],
        }
        .to_bytes(),
        SetpointMsg {
            episode: 1,
            tick: 5,
            id: 3,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [1.0, -0.5, 0.25],
                yaw: YawMsg::Angle(0.3),
            },
        }
        .to_bytes(),
        SetpointMsg {
            episode: 1,
            tick: 6,
            id: 3,
            setpoint: SetpointKindMsg::Attitude {
                attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                thrust_normalised: 0.5,
            },
        }
        .to_bytes(),
        EventMsg {
            episode: 2,
            tick: 40,
            id: 1,
            kind: EventKindMsg::CollisionDrone,
            other: Some(4),
            position_enu_m: [3.0, 4.0, 5.0],
        }
        .to_bytes(),
        MissionMsg {
            episode: 0,
            episode_seed: 42,
            agents: 5,
            control_hz: 50,
            lockstep: true,
            scenario_toml: "[scenario]\nname = \"x\"\n".to_string(),
            airframe_toml: "mass_kg = 1.0\n".to_string(),
        }
        .to_bytes(),
        ClockMsg {
            episode: 0,
            tick: 12,
            time_s: 0.24,
            phase: ClockPhase::Running,
        }
        .to_bytes(),
        CommandMsg {
            target: Some(2),
            command: CommandKindMsg::Land,
        }
        .to_bytes(),
    ]
}

/// Every decoder on `bytes`: a value or an error with a message.
fn decode_all(bytes: &[u8]) {
    fn one<M: WireMsg>(bytes: &[u8]) {
        if let Err(e) = M::decode(bytes) {
            assert!(!e.to_string().is_empty());
        }
    }
    one::<StateBatchMsg>(bytes);
    one::<ScanMsg>(bytes);
    one::<ViewMsg>(bytes);
    one::<SetpointMsg>(bytes);
    one::<EventMsg>(bytes);
    one::<MissionMsg>(bytes);
    one::<ClockMsg>(bytes);
    one::<CommandMsg>(bytes);
    let _ = wire::peek_kind(bytes);
}

#[test]
fn wire_decoders_take_random_and_mutated_payloads() {
    let samples = sample_wire_messages();
    for s in &samples {
        // The samples themselves are valid (else the mutations test little).
        decode_all(s);
    }
    let mut rng = Rng::new(1);
    let n = iters(100_000);
    for k in 0..n {
        let input = match k % 3 {
            0 => {
                let len = rng.below(200);
                rng.bytes(len)
            }
            1 => {
                // A valid header of any kind, then random bytes.
                let mut b = vec![b'S', b'T', WIRE_VERSION, 1 + rng.below(8) as u8];
                let len = rng.below(300);
                b.extend(rng.bytes(len));
                b
            }
            _ => {
                let i = rng.below(samples.len());
                mutate(&mut rng, &samples[i])
            }
        };
        no_panic("wire decode", &input[..], hex, decode_all);
    }
}

// --- MAVLink from an autopilot ---------------------------------------------------------

/// The messages the bridge reads from an autopilot (and a few it does not), by id.
const MAVLINK_IDS: [u32; 12] = [0, 1, 30, 31, 32, 33, 77, 105, 111, 141, 245, 331];

#[test]
fn mavlink_messages_from_an_autopilot_parse_or_are_refused() {
    let mut rng = Rng::new(2);
    let n = iters(100_000);
    for _ in 0..n {
        let id = if rng.below(4) == 0 {
            rng.next() as u32 & 0x00FF_FFFF
        } else {
            MAVLINK_IDS[rng.below(MAVLINK_IDS.len())]
        };
        let version = if rng.below(4) == 0 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        };
        let len = rng.below(256);
        let payload = rng.bytes(len);
        no_panic(
            &format!("MAVLink parse of message {id}"),
            &payload[..],
            hex,
            |p| {
                let _ = MavMessage::parse(version, id, p);
            },
        );
    }
}

#[test]
fn any_odometry_gives_a_state_the_wire_accepts_or_none() {
    const F: [f32; 12] = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        0.5,
        1e-30,
        3.0e38,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::MIN_POSITIVE,
        0.707_106_77,
    ];
    let mut rng = Rng::new(3);
    let f = |rng: &mut Rng| {
        if rng.below(3) == 0 {
            f32::from_bits(rng.next() as u32)
        } else {
            F[rng.below(F.len())]
        }
    };
    let mut accepted = 0u64;
    let n = iters(100_000);
    for _ in 0..n {
        let odo = ODOMETRY_DATA {
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: if rng.below(2) == 0 {
                MavFrame::MAV_FRAME_BODY_FRD
            } else {
                MavFrame::MAV_FRAME_LOCAL_NED
            },
            x: f(&mut rng),
            y: f(&mut rng),
            z: f(&mut rng),
            q: if rng.below(2) == 0 {
                [1.0, 0.0, 0.0, 0.0]
            } else {
                [f(&mut rng), f(&mut rng), f(&mut rng), f(&mut rng)]
            },
            vx: f(&mut rng),
            vy: f(&mut rng),
            vz: f(&mut rng),
            rollspeed: f(&mut rng),
            pitchspeed: f(&mut rng),
            yawspeed: f(&mut rng),
            ..ODOMETRY_DATA::default()
        };
        let origin = [0.0, 0.0, 0.0];
        let got = catch_unwind(|| drone_state_from_odometry(3, origin, &odo, true, 1.7e9));
        let Ok(got) = got else {
            panic!("ODOMETRY conversion panicked on {odo:?}");
        };
        if let Some(s) = got {
            accepted += 1;
            // What the bridge publishes, the other side decodes (the wire's own checks:
            // finite numbers, a unit quaternion).
            let batch = StateBatchMsg {
                episode: 0,
                tick: 1,
                time_s: 0.0,
                cell: (0, 0),
                states: vec![s.clone()],
            };
            let back = StateBatchMsg::decode(&batch.to_bytes());
            assert!(
                back.is_ok(),
                "{odo:?} gave {s:?}, which the wire refuses: {back:?}"
            );
        }
    }
    assert!(
        accepted > n / 50,
        "only {accepted} of {n} accepted: the fuzzing tests little"
    );
}

// --- config loaders ----------------------------------------------------------------------

fn scenario_files() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(root().join("configs/scenarios"))
        .expect("configs/scenarios")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn scenario_files_with_mutations_load_or_are_refused() {
    let files = scenario_files();
    assert!(files.len() >= 5, "{files:?}");
    let texts: Vec<(PathBuf, String)> = files
        .into_iter()
        .map(|p| {
            let t = std::fs::read_to_string(&p).expect("scenario");
            (p, t)
        })
        .collect();
    let mut rng = Rng::new(4);
    let (mut ok, n) = (0u64, iters(3_000));
    for _ in 0..n {
        let (path, text) = &texts[rng.below(texts.len())];
        let input = mutate_text(&mut rng, text);
        let parsed = catch_unwind(AssertUnwindSafe(|| Scenario::parse(&input, path)));
        match parsed {
            Err(_) => panic!("{}: Scenario::parse panicked on:\n{input}", path.display()),
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => assert!(!e.to_string().is_empty()),
        }
    }
    // Some mutations keep the file valid (a number replaced by an allowed one).
    assert!(ok > 0 && ok < n, "{ok} of {n} valid");
}

#[test]
fn vehicles_files_with_mutations_load_or_are_refused() {
    let dir = root().join("configs");
    let mut texts = Vec::new();
    for e in walk(&dir) {
        let t = std::fs::read_to_string(&e).unwrap_or_default();
        if t.contains("[[vehicle]]") {
            texts.push(t);
        }
    }
    texts.push(
        "[[vehicle]]\nuav = 0\nmavlink = \"udpin:127.0.0.1:14540\"\n\
         [[vehicle]]\nuav = 1\nmavlink = \"udpin:127.0.0.1:14541\"\narm = true\n"
            .to_string(),
    );
    let defaults = BridgeConfig::default();
    let mut rng = Rng::new(5);
    let n = iters(20_000);
    for _ in 0..n {
        let i = rng.below(texts.len());
        let input = mutate_text(&mut rng, &texts[i]);
        let got = catch_unwind(AssertUnwindSafe(|| {
            parse_vehicles(&input, "vehicles.toml", &defaults)
        }));
        match got {
            Err(_) => panic!("parse_vehicles panicked on:\n{input}"),
            Ok(Err(e)) => assert!(!e.to_string().is_empty()),
            Ok(Ok(_)) => {}
        }
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else if p.extension().is_some_and(|x| x == "toml") {
                out.push(p);
            }
        }
    }
    out
}

// --- the checkpoint loader ---------------------------------------------------------------

#[test]
fn checkpoints_with_mutations_load_or_are_refused() {
    let src = root().join("policies/flock-mappo");
    let meta = std::fs::read_to_string(src.join("policy.json")).expect("policy.json");
    let weights = std::fs::read(src.join("policy.safetensors")).expect("weights");
    let v: serde_json::Value = serde_json::from_str(&meta).expect("JSON");
    assert_eq!(
        v["weights_fnv64"].as_str(),
        Some(fnv64(&weights).as_str()),
        "the metadata records the weights' checksum"
    );
    // From files, as the agent and trainer load them: missing metadata, then the real one.
    let dir = fresh_dir("fuzz", "checkpoint");
    let json = dir.join("policy.json");
    std::fs::write(dir.join("policy.safetensors"), &weights).expect("write");
    assert!(ActorCheckpoint::load(&json).is_err(), "no policy.json yet");
    std::fs::write(&json, &meta).expect("write");
    ActorCheckpoint::load(&json).expect("the unmutated checkpoint loads");
    ActorCheckpoint::from_bytes(&json, meta.as_bytes(), &weights).expect("and from bytes");
    // Mutations, in memory (the same checks as from files).
    let mut rng = Rng::new(6);
    let n = iters(5_000);
    let mut refused = 0u64;
    for k in 0..n {
        let (m, w) = if k % 2 == 0 {
            (mutate_text(&mut rng, &meta), weights.clone())
        } else {
            // The safetensors header (a length, then JSON) and the first tensors, with the
            // metadata's size and checksum made to match, so the tensor checks meet them.
            let cut = 600.min(weights.len());
            let mut w = mutate(&mut rng, &weights[..cut]);
            w.extend_from_slice(&weights[cut..]);
            let mut v = v.clone();
            v["weights_bytes"] = serde_json::json!(w.len());
            v["weights_fnv64"] = serde_json::json!(fnv64(&w));
            (v.to_string(), w)
        };
        match catch_unwind(|| ActorCheckpoint::from_bytes(&json, m.as_bytes(), &w)) {
            Err(_) => panic!("ActorCheckpoint::from_bytes panicked on metadata:\n{m}"),
            Ok(Err(e)) => {
                refused += 1;
                assert!(!e.to_string().is_empty());
            }
            Ok(Ok(_)) => {}
        }
    }
    assert!(
        refused > n / 4,
        "{refused} of {n} refused: the mutations test little"
    );
}
