//! Simulated PX4-style MAVLink vehicles: `sim-server --mavlink-base-port P` exposes
//! drone i as a MAVLink 2 vehicle (system id i + 1, component 1) on UDP, so that
//! agent → Zenoh → `bridge-mavlink` → MAVLink → simulated vehicle runs without PX4
//! (DESIGN.md §8).
//!
//! - [`px4`]: the pure PX4 state machine of one vehicle (arming, modes, the offboard
//!   setpoint stream and its 1.0 s loss failsafe, hold/land, auto-disarm, command
//!   ACKs, parameters, message intervals). No sockets, no clock: time is passed in.
//! - [`telemetry`]: the messages a vehicle streams, built from the model's state
//!   (NED = `enu_to_ned(ENU)`: the vehicle's local NED origin is the world ENU origin).
//! - [`link`]: the UDP socket of one vehicle, MAVLink 2 framing (optionally signed)
//!   and its receive thread, which answers commands as soon as they arrive.
//! - [`serve`]: the real-time episode loop of MAVLink mode.
//!
//! Sockets, like PX4 SITL instance i (which sends from 14580 + i to 14540 + i): the
//! vehicle binds its own socket on 127.0.0.1 (an ephemeral port, so runs never clash),
//! sends to 127.0.0.1:(P + i), and once something sends to it, replies to the last
//! sender. A client listens with `udpin:127.0.0.1:(P+i)` exactly as with PX4.

pub mod link;
pub mod px4;
pub mod serve;
pub mod sitl;
pub mod telemetry;
