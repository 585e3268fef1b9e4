//! The commands a simulated PX4 answers (COMMAND_LONG / COMMAND_INT with their
//! COMMAND_ACK: arming, modes, take-off and landing, message intervals and requests) and
//! its read-only parameters.

use mav::mavlink::dialects::common::{
    MavCmd, MavMessage, MavParamType, MavResult, MavSeverity, COMMAND_ACK_DATA,
    MESSAGE_INTERVAL_DATA, PARAM_VALUE_DATA,
};
use mav::px4::{flags, Px4Mode};

use super::super::telemetry;
use super::{ids, param_id, status_text, Param, Phase, Px4Vehicle, FORCE_MAGIC};

impl Px4Vehicle {
    pub(super) fn params(&self) -> Vec<(&'static str, Param)> {
        vec![
            (
                "COM_DISARM_PRFLT",
                Param::Real(self.cfg.auto_disarm_s as f32),
            ),
            (
                "COM_OF_LOSS_T",
                Param::Real(self.cfg.offboard_loss_s as f32),
            ),
            ("MAV_SYS_ID", Param::Int(i32::from(self.sysid))),
            ("MAV_TYPE", Param::Int(2)),
            (
                "MPC_LAND_SPEED",
                Param::Real(self.cfg.land_speed_m_s as f32),
            ),
            ("SYS_AUTOSTART", Param::Int(10040)),
        ]
    }

    pub(super) fn param_value(&self, index: usize) -> Option<MavMessage> {
        let params = self.params();
        let (name, p) = params.get(index)?;
        let (param_value, param_type) = match *p {
            // int32 parameters travel byte-encoded in the float field (PX4).
            Param::Int(i) => (f32::from_bits(i as u32), MavParamType::MAV_PARAM_TYPE_INT32),
            Param::Real(x) => (x, MavParamType::MAV_PARAM_TYPE_REAL32),
        };
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: params.len() as u16,
            param_index: index as u16,
            param_id: param_id(name),
            param_type,
        }))
    }

    pub(super) fn param_index(&self, name: &[u8]) -> Option<usize> {
        let end = name.iter().position(|&b| b == 0).unwrap_or(name.len());
        let name = &name[..end];
        self.params().iter().position(|(n, _)| n.as_bytes() == name)
    }

    pub(super) fn command(
        &mut self,
        cmd: MavCmd,
        p: [f32; 7],
        src_sys: u8,
        src_comp: u8,
        now_s: f64,
    ) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let result = self.run_command(cmd, p, now_s, &mut out);
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: cmd,
            result,
            progress: 0,
            result_param2: 0,
            target_system: src_sys,
            target_component: src_comp,
        });
        out.insert(0, ack);
        out
    }

    #[allow(deprecated)] // GET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES: MAVSDK still sends them
    fn run_command(
        &mut self,
        cmd: MavCmd,
        p: [f32; 7],
        now_s: f64,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        use MavResult::*;
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let forced = p[1] == FORCE_MAGIC;
                match p[0].round() as i32 {
                    1 => {
                        if self.phase == Phase::Out {
                            out.push(status_text(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                "Arming denied: vehicle out of the episode",
                            ));
                            return MAV_RESULT_TEMPORARILY_REJECTED;
                        }
                        self.arm(now_s);
                        MAV_RESULT_ACCEPTED
                    }
                    0 => {
                        if self.phase == Phase::Air && self.armed && !forced {
                            out.push(status_text(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                "Disarming denied: not landed",
                            ));
                            return MAV_RESULT_TEMPORARILY_REJECTED;
                        }
                        self.armed = false;
                        self.idle_since_s = None;
                        MAV_RESULT_ACCEPTED
                    }
                    _ => MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = p[0].round() as i64;
                if base & i64::from(flags::CUSTOM_MODE_ENABLED) == 0 {
                    return MAV_RESULT_DENIED;
                }
                let mode = Px4Mode {
                    main: p[1].round().clamp(0.0, 255.0) as u8,
                    sub: p[2].round().clamp(0.0, 255.0) as u8,
                };
                self.request_mode(mode, now_s, out)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.request_mode(Px4Mode::LAND, now_s, out),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.request_mode(Px4Mode::TAKEOFF, now_s, out),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0].round() as i64;
                let Some(s) = u32::try_from(id)
                    .ok()
                    .and_then(|id| self.streams.get_mut(&id))
                else {
                    return MAV_RESULT_DENIED;
                };
                let us = p[1];
                s.interval_s = if us < 0.0 {
                    None
                } else if us == 0.0 {
                    let hz = self.cfg.rates_hz.get(&(id as u32)).copied().unwrap_or(0.0);
                    (hz > 0.0).then(|| 1.0 / hz)
                } else {
                    Some(f64::from(us) * 1e-6)
                };
                s.next_due_s = now_s;
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = p[0].round() as i64;
                let Some(s) = u32::try_from(id).ok().and_then(|id| self.streams.get(&id)) else {
                    return MAV_RESULT_DENIED;
                };
                out.push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                    interval_us: s.interval_s.map_or(-1, |x| (x * 1e6).round() as i32),
                    message_id: id as u16,
                }));
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0].round() as i64;
                match u32::try_from(id)
                    .ok()
                    .and_then(|id| self.one_message(id, now_s))
                {
                    Some(m) => {
                        out.push(m);
                        MAV_RESULT_ACCEPTED
                    }
                    None => MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(telemetry::autopilot_version(self.sysid));
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    fn request_mode(&mut self, mode: Px4Mode, now_s: f64, out: &mut Vec<MavMessage>) -> MavResult {
        use MavResult::*;
        if self.phase == Phase::Out {
            return MAV_RESULT_TEMPORARILY_REJECTED;
        }
        match mode {
            Px4Mode::OFFBOARD => {
                if self.stream_ok(now_s) && self.setpoint.is_some() {
                    self.set_mode(mode);
                    MAV_RESULT_ACCEPTED
                } else {
                    out.push(status_text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard is currently not available",
                    ));
                    MAV_RESULT_TEMPORARILY_REJECTED
                }
            }
            Px4Mode::LOITER | Px4Mode::LAND | Px4Mode::POSCTL => {
                self.set_mode(mode);
                MAV_RESULT_ACCEPTED
            }
            Px4Mode::TAKEOFF => {
                // In the air the drone is already above any take-off altitude.
                self.set_mode(if self.phase == Phase::Air {
                    Px4Mode::LOITER
                } else {
                    Px4Mode::TAKEOFF
                });
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_TEMPORARILY_REJECTED,
        }
    }

    pub(super) fn one_message(&self, id: u32, now_s: f64) -> Option<MavMessage> {
        if id == ids::AUTOPILOT_VERSION {
            return Some(telemetry::autopilot_version(self.sysid));
        }
        let view = self.last_view?;
        self.streams
            .contains_key(&id)
            .then(|| telemetry::message(id, &self.snapshot(now_s, &view)))
            .flatten()
    }
}
