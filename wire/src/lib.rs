//! `wire`: the Zenoh contract between Starling's `sim-server`, the per-drone `agent` processes
//! and `bridge-mavlink` (DESIGN.md §7).
//!
//! It owns what travels, not what anyone does with it — no control logic, no dependency on
//! `flock` (plain `f64` arrays, SI units, frames in the field names):
//!
//! | module | owns |
//! |---|---|
//! | [`keys`] | the key expressions, built by [`Keys`] from a validated prefix and swarm name |
//! | [`cells`] | the horizontal grid that state batches travel in |
//! | [`msg`] | the message types ([`StateBatchMsg`], [`SetpointMsg`], …) |
//! | [`codec`] | the versioned binary layout ([`WireMsg`]), byte tables and Python `struct` formats |
//! | [`lockdown`] | the router's access control for mutual-TLS deployments (who may write which key) |
//! | [`session`] | zenoh session options with Starling's defaults (loopback, no multicast) |
//!
//! ```
//! use wire::{cells, DroneStateMsg, Keys, StateBatchMsg, WireMsg};
//! let keys = Keys::new("starling", "demo").unwrap();
//! let drone = DroneStateMsg {
//!     id: 0,
//!     flying: true,
//!     position_enu_m: [12.0, -3.0, 10.0],
//!     velocity_enu_m_s: [1.0, 0.0, 0.0],
//!     attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
//!     angular_velocity_flu_rad_s: [0.0; 3],
//!     stamp_s: wire::unix_now_s(),
//! };
//! let cell = cells::cell_of(drone.position_enu_m[0], drone.position_enu_m[1], 20.0);
//! let batch = StateBatchMsg { episode: 0, tick: 1, time_s: 0.02, cell, states: vec![drone] };
//! let key = keys.cell_state(cell.0, cell.1);
//! assert_eq!(key, "starling/demo/cell/0/-1/state");
//! let bytes = batch.to_bytes(); // put with `.encoding(wire::encoding())`
//! assert_eq!(bytes.len(), 36 + 117);
//! assert_eq!(StateBatchMsg::decode(&bytes).unwrap(), batch);
//! ```

pub mod cells;
pub mod codec;
mod error;
pub mod keys;
pub mod lockdown;
pub mod msg;
pub mod session;

pub use codec::{
    encoding, is_wire_encoding, peek_kind, WireMsg, ENCODING, ENCODING_SCHEMA,
    QUATERNION_NORM_TOLERANCE, WIRE_VERSION,
};
pub use error::{DecodeError, WireError};
pub use keys::{Keys, Role, DEFAULT_PREFIX};
pub use msg::{
    ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DroneStateMsg, EventKindMsg, EventMsg,
    MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, YawMsg, READY_TICK,
};
pub use session::{free_tcp_port, free_udp_ports, parse_endpoint, Mode, SessionOptions};

/// The wall clock now, UNIX time in seconds (for [`DroneStateMsg::stamp_s`]); 0 if the system
/// clock is before 1970.
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
