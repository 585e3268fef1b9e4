//! `bridge-mavlink`: Zenoh ⇄ MAVLink for one or more vehicles, PX4 (OFFBOARD) or ArduPilot
//! (GUIDED) — DESIGN.md §8.
//!
//! Per vehicle, the bridge heartbeats as an onboard computer (MAV_TYPE_ONBOARD_CONTROLLER,
//! component 191, system id 245 by default), finds the autopilot by its heartbeat, asks for
//! LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 50 Hz, publishes the drone's state as an ENU
//! [`wire::StateBatchMsg`] of one on its cell key, takes the agent's [`wire::SetpointMsg`]s and
//! streams them at a fixed rate as SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET, and
//! runs PX4's offboard rules (stream > 1 s before OFFBOARD, ACK-checked commands with bounded
//! retries, agent-silence hold and land, link-loss handling).
//!
//! | module | owns |
//! |---|---|
//! | [`handshake`] | the flight sequence as a pure state machine (unit-tested without a network) |
//! | [`convert`] | MAVLink ↔ wire messages, setpoint validation |
//! | [`link`] | opening the connection (MAVLink 2, signing), the heartbeat, autopilot detection |
//! | [`bridge`] | threads and Zenoh callbacks of one running bridge |
//! | [`config`] | [`config::BridgeConfig`], the strict `--vehicles` file, signing keys |
//! | [`command`] | the `command` subcommand (one operator command on Zenoh) |
//! | [`bench`] | the `bench` subcommand (stream rate and state latency against a fake autopilot) |
//! | [`stats`] | counters and the exit summary |
//!
//! ```
//! use bridge_mavlink::convert::{setpoint_message, FollowYaw, Target};
//! use mav::mavlink::dialects::common::MavMessage;
//! use wire::{SetpointKindMsg, YawMsg};
//! // 1 m/s east, 2 m/s north in ENU = vx 2 (north), vy 1 (east) in NED.
//! let sp = SetpointKindMsg::Velocity { velocity_enu_m_s: [1.0, 2.0, 0.0], yaw: YawMsg::Rate(0.0) };
//! let to = Target { system: 1, component: 1, time_boot_ms: 0 };
//! let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) = setpoint_message(&sp, &mut FollowYaw::default(), None, to) else { panic!() };
//! assert_eq!((m.vx, m.vy, m.vz, m.type_mask.bits()), (2.0, 1.0, 0.0, 0x05C7));
//! ```

pub mod bench;
pub mod bridge;
pub mod command;
pub mod config;
pub mod convert;
pub mod handshake;
pub mod link;
pub mod stats;
pub mod tlog;
