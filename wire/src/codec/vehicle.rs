//! The vehicle data flow: [`StateBatchMsg`] (with its [`DroneStateMsg`]s), [`ScanMsg`],
//! [`ViewMsg`] and [`SetpointMsg`]; layouts in the [codec docs](super).

use super::prim::{
    put_bool, put_f64, put_f64s, put_header, put_i32, put_len, put_u32, put_u64, put_u8, Reader,
};
use super::{WireMsg, DRONE_STATE_LEN};
use crate::msg::{
    DroneStateMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, YawMsg,
};
use crate::DecodeError;

fn put_drone(out: &mut Vec<u8>, d: &DroneStateMsg) {
    put_u32(out, d.id);
    put_bool(out, d.flying);
    put_f64s(out, &d.position_enu_m);
    put_f64s(out, &d.velocity_enu_m_s);
    put_f64s(out, &d.attitude_wxyz);
    put_f64s(out, &d.angular_velocity_flu_rad_s);
    put_f64(out, d.stamp_s);
}

fn read_drone(r: &mut Reader<'_>) -> Result<DroneStateMsg, DecodeError> {
    Ok(DroneStateMsg {
        id: r.u32("states.id")?,
        flying: r.bool("states.flying")?,
        position_enu_m: r.f64s("states.position_enu_m")?,
        velocity_enu_m_s: r.f64s("states.velocity_enu_m_s")?,
        attitude_wxyz: r.unit_quaternion("states.attitude_wxyz")?,
        angular_velocity_flu_rad_s: r.f64s("states.angular_velocity_flu_rad_s")?,
        stamp_s: r.f64("states.stamp_s")?,
    })
}

impl WireMsg for StateBatchMsg {
    const KIND: u8 = 1;
    const NAME: &'static str = "StateBatchMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(36 + DRONE_STATE_LEN * self.states.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_f64(out, self.time_s);
        put_i32(out, self.cell.0);
        put_i32(out, self.cell.1);
        let n = put_len(out, self.states.len());
        for d in &self.states[..n] {
            put_drone(out, d);
        }
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let time_s = r.f64("time_s")?;
        let cell = (r.i32("cell.0")?, r.i32("cell.1")?);
        let n = r.count("states", DRONE_STATE_LEN)?;
        let mut states = Vec::with_capacity(n);
        for _ in 0..n {
            states.push(read_drone(&mut r)?);
        }
        r.finish()?;
        Ok(StateBatchMsg {
            episode,
            tick,
            time_s,
            cell,
            states,
        })
    }
}

impl WireMsg for ViewMsg {
    const KIND: u8 = 8;
    const NAME: &'static str = "ViewMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(44 + DRONE_STATE_LEN * self.states.len() + 8 * self.rays_m.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_f64(out, self.time_s);
        put_u32(out, self.id);
        put_i32(out, self.cell.0);
        put_i32(out, self.cell.1);
        let n = put_len(out, self.states.len());
        for d in &self.states[..n] {
            put_drone(out, d);
        }
        let m = put_len(out, self.rays_m.len());
        put_f64s(out, &self.rays_m[..m]);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let time_s = r.f64("time_s")?;
        let id = r.u32("id")?;
        let cell = (r.i32("cell.0")?, r.i32("cell.1")?);
        let n = r.count("states", DRONE_STATE_LEN)?;
        let mut states = Vec::with_capacity(n);
        for _ in 0..n {
            states.push(read_drone(&mut r)?);
        }
        let m = r.count("rays_m", 8)?;
        let mut rays_m = Vec::with_capacity(m);
        for _ in 0..m {
            rays_m.push(r.f64("rays_m")?);
        }
        r.finish()?;
        Ok(ViewMsg {
            episode,
            tick,
            time_s,
            id,
            cell,
            states,
            rays_m,
        })
    }
}

impl WireMsg for ScanMsg {
    const KIND: u8 = 2;
    const NAME: &'static str = "ScanMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(24 + 8 * self.rays_m.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        let n = put_len(out, self.rays_m.len());
        put_f64s(out, &self.rays_m[..n]);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let n = r.count("rays_m", 8)?;
        let mut rays_m = Vec::with_capacity(n);
        for _ in 0..n {
            rays_m.push(r.f64("rays_m")?);
        }
        r.finish()?;
        Ok(ScanMsg {
            episode,
            tick,
            id,
            rays_m,
        })
    }
}

impl WireMsg for SetpointMsg {
    const KIND: u8 = 3;
    const NAME: &'static str = "SetpointMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        put_u8(out, self.setpoint.code());
        match &self.setpoint {
            SetpointKindMsg::Velocity {
                velocity_enu_m_s,
                yaw,
            } => {
                put_f64s(out, velocity_enu_m_s);
                put_u8(out, yaw.code());
                match *yaw {
                    YawMsg::FollowVelocity => {}
                    YawMsg::Angle(v) | YawMsg::Rate(v) => put_f64(out, v),
                }
            }
            SetpointKindMsg::Attitude {
                attitude_wxyz,
                thrust_normalised,
            } => {
                put_f64s(out, attitude_wxyz);
                put_f64(out, *thrust_normalised);
            }
        }
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let setpoint = match r.tag("setpoint")? {
            0 => {
                let velocity_enu_m_s = r.f64s("setpoint.velocity_enu_m_s")?;
                let yaw = match r.tag("setpoint.yaw")? {
                    0 => YawMsg::FollowVelocity,
                    1 => YawMsg::Angle(r.f64("setpoint.yaw.angle")?),
                    2 => YawMsg::Rate(r.f64("setpoint.yaw.rate")?),
                    tag => return Err(r.unknown_tag("setpoint.yaw", tag)),
                };
                SetpointKindMsg::Velocity {
                    velocity_enu_m_s,
                    yaw,
                }
            }
            1 => SetpointKindMsg::Attitude {
                attitude_wxyz: r.unit_quaternion("setpoint.attitude_wxyz")?,
                thrust_normalised: r.f64("setpoint.thrust_normalised")?,
            },
            tag => return Err(r.unknown_tag("setpoint", tag)),
        };
        r.finish()?;
        Ok(SetpointMsg {
            episode,
            tick,
            id,
            setpoint,
        })
    }
}
