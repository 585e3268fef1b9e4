//! `sim-server --mavlink-base-port P`: the simulated drones are PX4-style MAVLink vehicles,
//! checked with two independent MAVLink stacks, each a client listening on
//! `udpin:127.0.0.1:P` exactly as it would for PX4 SITL instance 0:
//! - MAVSDK-Python 4.x (`tests/python/mavsdk_offboard.py`) connects, arms, starts offboard
//!   and flies 2 m/s north; MAVSDK's telemetry and the model's own final positions (the
//!   sim-server's `final_positions.csv`, world ENU) must both show the drone moved north
//!   (ENU +y) by about v·t at a held altitude.
//! - pymavlink (`tests/python/vehicle_pymavlink.py`, MAVLink 2) checks the heartbeat fields
//!   and its 1 Hz, the stream rates, an ACK for every command (unsupported included), the
//!   OFFBOARD rejection before 1 s of setpoints, and the offboard-loss failsafe after 1.0 s.
//!
//! Expected values: PX4 v1.16 SITL as observed (ECOSYSTEM.md, "PX4 / ArduPilot facts").

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, fresh_dir, python, root, run_bounded, Proc};

/// open-5 with a shorter episode (`max_time_s`).
fn scenario(dir: &Path, max_time_s: f64) -> String {
    let text =
        std::fs::read_to_string(root().join("configs/scenarios/open-5.toml")).expect("open-5.toml");
    let short = text.replace(
        "max_time_s = 90.0",
        &format!("max_time_s = {max_time_s:.1}"),
    );
    assert_ne!(short, text, "open-5.toml has no `max_time_s = 90.0` line");
    let p = dir.join("open-1.toml");
    std::fs::write(&p, short).expect("write scenario");
    p.to_str().expect("utf-8").to_string()
}

fn sim_server(dir: &Path, scenario: &str, port: u16, extra: &[&str]) -> Proc {
    let mut sim = Command::new(bin("sim-server", "sim-server"));
    sim.args(["--scenario", scenario, "--agents", "1", "--json"])
        .args(["--mavlink-base-port", &port.to_string()])
        .args(["--swarm", &format!("mav-{port}")])
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{}", wire::free_tcp_port()),
        ])
        .args(extra);
    Proc::start(sim, dir, "sim-server")
}

fn json_line(out: &std::process::Output, what: &str) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{stdout}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout.trim().lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{what}: not JSON ({e}): {stdout}"))
}

fn f(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

#[test]
fn mavsdk_flies_offboard_north() {
    let py = python(&["mavsdk"]);
    let dir = fresh_dir("mavlink-vehicle", "mavsdk");
    // 14 s episode: arm + 1.5 s of setpoints + offboard, 4 s north, then hold to the end.
    let sc = scenario(&dir, 14.0);
    let port = wire::free_udp_ports(1);
    let out_dir = dir.join("out");
    let out_s = out_dir.to_str().expect("utf-8").to_string();
    let mut sim = sim_server(&dir, &sc, port, &["--out", &out_s]);

    let (v, t) = (2.0, 4.0);
    let mut cmd = Command::new(&py);
    cmd.arg(root().join("tests/python/mavsdk_offboard.py"))
        .args([port.to_string(), v.to_string(), t.to_string()]);
    let j = json_line(
        &run_bounded(cmd, Duration::from_secs(60)),
        "mavsdk_offboard.py",
    );

    // What MAVSDK saw: a PX4 autopilot, flying OFFBOARD, armed, in the air.
    assert_eq!(j["system_id"], 1, "{j}");
    assert_eq!(j["autopilot"], "PX4", "{j}");
    assert_eq!(
        j["flight_mode_idle"], "HOLD",
        "idle PX4 is AUTO.LOITER: {j}"
    );
    assert_eq!(j["offboard_active"], true, "{j}");
    assert_eq!(j["flight_mode_end"], "OFFBOARD", "{j}");
    assert_eq!(j["armed_end"], true, "{j}");
    assert_eq!(j["in_air_end"], true, "{j}");
    // Moved north by about v·t: at least v·(t − 1 s) (the velocity loop takes well under
    // a second to reach 2 m/s), at most v·t plus telemetry latency.
    let elapsed = f(&j, &["commanded_s"]);
    let dn = f(&j, &["after_north", "north_m"]) - f(&j, &["before_north", "north_m"]);
    assert!(
        dn > v * (elapsed - 1.0) && dn < v * elapsed + 0.3,
        "moved {dn} m north in {elapsed} s at {v} m/s: {j}"
    );
    let de = f(&j, &["after_north", "east_m"]) - f(&j, &["before_north", "east_m"]);
    assert!(de.abs() < 0.3, "east drift {de} m: {j}");
    let dd = f(&j, &["after_north", "down_m"]) - f(&j, &["before_north", "down_m"]);
    assert!(dd.abs() < 0.3, "altitude not held: {dd} m: {j}");
    assert!(
        (f(&j, &["after_north", "vn_m_s"]) - v).abs() < 0.2,
        "not at {v} m/s north: {j}"
    );
    assert!(
        f(&j, &["start", "down_m"]) < -4.0,
        "starts at the scenario's height: {j}"
    );

    // The model's truth: the run ends after its one 14 s episode; final position in ENU.
    sim.wait_ok(Duration::from_secs(40));
    let s: serde_json::Value =
        serde_json::from_str(sim.stdout().trim().lines().last().expect("sim-server JSON"))
            .expect("sim-server JSON");
    assert_eq!(s["mode"], "mavlink", "{s}");
    assert_eq!(
        s["failsafe_events"], 0,
        "offboard.stop() asks for HOLD: {s}"
    );
    assert_eq!(s["mavlink_ignored_setpoints"], 0, "{s}");
    let fp = std::fs::read_to_string(out_dir.join("final_positions.csv")).expect("csv");
    let row: Vec<f64> = fp
        .lines()
        .nth(1)
        .expect("one drone")
        .split(',')
        .skip(2)
        .map(|x| x.parse().expect("number"))
        .collect();
    let (start_n, start_e, start_d) = (
        f(&j, &["start", "north_m"]),
        f(&j, &["start", "east_m"]),
        f(&j, &["start", "down_m"]),
    );
    // ENU y = north, x = east, z = −down; the drone braked after the north leg (≤ 1 m).
    let north_enu = row[1] - start_n;
    assert!(
        north_enu > v * (elapsed - 1.0) && north_enu < v * elapsed + 1.0,
        "model moved {north_enu} m along ENU +y: {row:?}, {j}"
    );
    assert!((row[0] - start_e).abs() < 0.5, "ENU x: {row:?} vs {j}");
    assert!((row[2] + start_d).abs() < 0.5, "ENU z: {row:?} vs {j}");
}

#[test]
fn pymavlink_sees_px4_heartbeat_rates_acks_and_failsafe() {
    let py = python(&["pymavlink"]);
    let dir = fresh_dir("mavlink-vehicle", "pymavlink");
    let sc = scenario(&dir, 60.0);
    let port = wire::free_udp_ports(1);
    let mut sim = sim_server(&dir, &sc, port, &["--offboard-loss-land-s", "2"]);
    let mut cmd = Command::new(&py);
    cmd.env("MAVLINK20", "1")
        .arg(root().join("tests/python/vehicle_pymavlink.py"))
        .arg(port.to_string());
    let j = json_line(
        &run_bounded(cmd, Duration::from_secs(60)),
        "vehicle_pymavlink.py",
    );
    assert!(sim.running(), "sim-server died: {}", sim.stderr());
    sim.kill();

    assert_eq!(j["mavlink2"], true, "{j}");
    // Idle PX4: quadrotor, PX4, AUTO.LOITER, disarmed, STANDBY.
    let hb = &j["heartbeat_idle"];
    assert_eq!(hb["type"], 2, "{j}");
    assert_eq!(hb["autopilot"], 12, "{j}");
    assert_eq!(hb["custom_mode"], 0x0304_0000, "{j}");
    assert_eq!(hb["base_mode"].as_u64().expect("u8") & 0x80, 0, "{j}");
    assert_eq!(hb["system_status"], 3, "{j}");
    let iv = j["heartbeat_intervals_s"].as_array().expect("intervals");
    assert!(iv.len() >= 2, "{j}");
    for x in iv {
        let x = x.as_f64().expect("f64");
        assert!((x - 1.0).abs() < 0.05, "heartbeat interval {x} s: {j}");
    }
    // PX4's offboard-link rates, capped by the 50 Hz control rate of open-5.
    for (name, hz) in [
        ("ATTITUDE", 50.0),
        ("ATTITUDE_QUATERNION", 50.0),
        ("GLOBAL_POSITION_INT", 50.0),
        ("LOCAL_POSITION_NED", 30.0),
        ("ODOMETRY", 30.0),
        ("SYS_STATUS", 5.0),
        ("EXTENDED_SYS_STATE", 5.0),
    ] {
        let got = f(&j, &["rates_hz", name]);
        assert!(
            (got - hz).abs() <= 0.15 * hz + 0.4,
            "{name}: {got} Hz, expected {hz}: {j}"
        );
    }
    assert_eq!(
        j["landed_state_idle"], 1,
        "ON_GROUND before the episode: {j}"
    );
    // Every command ACKed, promptly, with PX4's results.
    for (name, result) in [
        ("offboard_without_setpoints", 1), // TEMPORARILY_REJECTED
        ("unsupported_do_set_servo", 3),   // UNSUPPORTED
        ("set_message_interval", 0),
        ("request_autopilot_version", 0),
        ("offboard_after_0_5_s", 1),
        ("arm", 0),
        ("offboard_after_1_7_s", 0),
    ] {
        let a = &j["acks"][name];
        assert_eq!(a["result"], result, "{name}: {j}");
        assert!(f(a, &["latency_s"]) < 0.05, "{name} ACK too slow: {j}");
    }
    assert_eq!(j["autopilot_version_received"], true, "{j}");
    let odo = f(&j, &["odometry_hz_after_interval"]);
    assert!((odo - 10.0).abs() < 1.5, "ODOMETRY at 10 Hz: {odo}: {j}");
    // Flying: armed OFFBOARD 0x91 / 0x00060000, ACTIVE, IN_AIR.
    let hb = &j["heartbeat_flying"];
    assert_eq!(hb["base_mode"], 0x91, "{j}");
    assert_eq!(hb["custom_mode"], 0x0006_0000, "{j}");
    assert_eq!(hb["system_status"], 4, "{j}");
    assert_eq!(j["landed_state_flying"], 2, "{j}");
    // Setpoints stop: "Failsafe activated" 1.0 s after the last one (it went out ≤ 50 ms
    // before the stop), AUTO.LOITER, then AUTO.LAND 2 s later (heartbeats: ≤ 1 s late).
    assert_eq!(j["failsafe_text"], "Failsafe activated", "{j}");
    let t = f(&j, &["failsafe_text_after_s"]);
    assert!((0.94..1.25).contains(&t), "failsafe after {t} s: {j}");
    assert_eq!(j["mode_after_failsafe"], 0x0304_0000, "{j}");
    let t_land = f(&j, &["land_after_s"]);
    assert!(
        (2.9..4.4).contains(&t_land),
        "AUTO.LAND after {t_land} s: {j}"
    );
}

#[test]
fn signing_key_signs_everything_and_drops_unsigned_frames() {
    let py = python(&["pymavlink"]);
    let dir = fresh_dir("mavlink-vehicle", "signing");
    let sc = scenario(&dir, 60.0);
    let key_file = dir.join("key.bin");
    let key: Vec<u8> = (0u8..32)
        .map(|i| i.wrapping_mul(37).wrapping_add(11))
        .collect();
    std::fs::write(&key_file, &key).expect("write key");
    let port = wire::free_udp_ports(1);
    let key_s = key_file.to_str().expect("utf-8").to_string();
    let mut sim = sim_server(&dir, &sc, port, &["--mavlink-signing-key", &key_s]);
    let mut cmd = Command::new(&py);
    cmd.env("MAVLINK20", "1")
        .arg(root().join("tests/python/vehicle_signing.py"))
        .arg(port.to_string())
        .arg(&key_file);
    let j = json_line(
        &run_bounded(cmd, Duration::from_secs(40)),
        "vehicle_signing.py",
    );
    assert!(sim.running(), "sim-server died: {}", sim.stderr());
    sim.kill();
    assert_eq!(
        j["heartbeat_signed_flag"], true,
        "frames carry a signature: {j}"
    );
    assert_eq!(
        j["unsigned_arm_acked"], false,
        "unsigned frames are dropped: {j}"
    );
    assert_eq!(
        j["heartbeat_verified"], true,
        "pymavlink verifies the signature: {j}"
    );
    assert_eq!(j["signed_arm_result"], 0, "signed ARM accepted: {j}");
}
