//! `sim-server --vehicles sitl`: N simulated PX4-style vehicles and nothing else — the
//! stand-in for N PX4 SITL instances (SIH) in tests, so that a flight through
//! `sim-server --vehicles external` (a separate process: the world) and the bridges
//! exercises exactly what a flight on real autopilots exercises.
//!
//! What it shares with PX4 SITL, and not with the combined `--mavlink-base-port` mode:
//! - no world: no obstacles, no corridor, no goal, no episodes, no Zenoh. It only flies
//!   physics (the model's rigid body, rotors and cascaded controller, the airframe of
//!   `--scenario`) under the PX4 state machine of [`super::px4`];
//! - vehicle i stands **on the ground** at its spawn point `--spawn-enu X,Y,Z` (swarm
//!   frame), disarmed; its local NED origin is that spawn point, as PX4's is its home, so
//!   a bridge needs `--origin-enu X,Y,Z` to put it in the swarm frame;
//! - it takes off when armed in OFFBOARD with a climbing setpoint (or AUTO.TAKEOFF), lands
//!   on NAV_LAND / AUTO.LAND or the offboard-loss failsafe, and is then disarmed on the
//!   ground and can be armed again;
//! - MAVLink exactly as the combined mode: system i + 1, sending to udp
//!   127.0.0.1:(P + i), PX4's streams and rates, command ACKs, offboard rules.
//!
//! Ground truth: `--truth FILE` gets one CSV row per vehicle per control tick, written
//! as it flies (flushed every tick, so a killed process leaves a complete file):
//! `unix_s,id,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,armed,airborne` in the swarm frame. It is
//! what tests compare the world server's measurements with. The process runs until
//! `--duration-s` (if given) or until it is stopped (Ctrl-C / SIGTERM).

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use flock::airframe::Airframe;
use flock::control::{CascadeController, Setpoint, YawCommand};
use flock::dynamics::{self, QuadState};
use flock::scenario::Scenario;
use nalgebra::Vector3;

use super::px4::{Control, DroneView, Phase};
use super::serve::{pace, Fleet};
use crate::Args;

/// Above this downward speed (m/s) a touchdown is reported as a crash on stderr.
pub const CRASH_SPEED_M_S: f64 = 2.0;

/// One vehicle's rigid body in its local frame (ENU axes, origin at its spawn point).
struct Body {
    state: QuadState,
    controller: CascadeController,
    yaw_ref: f64,
    /// Has risen above [`LIFTED_HEIGHT_M`] since it last stood on the ground (a ground
    /// contact before that is the spin-up, not a landing).
    lifted: bool,
}

/// See [`Body::lifted`].
pub const LIFTED_HEIGHT_M: f64 = 0.3;

impl Body {
    fn on_ground(yaw: f64, af: &Airframe) -> Body {
        let mut state = QuadState::hover(Vector3::zeros(), yaw, af);
        state.rotor_speed_rad_s = [0.0; 4];
        Body {
            state,
            controller: CascadeController::new(),
            yaw_ref: yaw,
            lifted: false,
        }
    }

    fn view(&self) -> DroneView {
        DroneView {
            position_enu: self.state.position_enu,
            velocity_enu: self.state.velocity_enu,
            attitude_enu_flu: self.state.attitude,
            angular_velocity_flu: self.state.angular_velocity_flu,
        }
    }

    /// Puts the body at rest on the ground where it is (level, motors off).
    fn settle(&mut self, af: &Airframe) {
        let p = self.state.position_enu;
        let yaw = self.state.yaw_rad();
        *self = Body::on_ground(yaw, af);
        self.state.position_enu = Vector3::new(p.x, p.y, 0.0);
    }

    /// Flies one control tick; returns the downward speed at a ground contact, if any.
    fn fly(&mut self, sc: &Scenario, control: &Control) -> Option<f64> {
        let af = &sc.airframe;
        let sp = match *control {
            Control::Velocity(mut v) => {
                if !v.iter().all(|x| x.is_finite()) {
                    v = Vector3::zeros();
                }
                let s = v.norm();
                let v_max = sc.config.v_max_m_s;
                if s > v_max {
                    v *= v_max / s;
                }
                if v.x * v.x + v.y * v.y > 0.09 {
                    self.yaw_ref = v.y.atan2(v.x);
                }
                Setpoint::Velocity {
                    velocity_enu: v,
                    yaw: YawCommand::Angle(self.yaw_ref),
                }
            }
            Control::Attitude {
                attitude_enu_flu,
                thrust_normalised,
            } => Setpoint::Attitude {
                attitude: attitude_enu_flu,
                thrust_normalised,
            },
            Control::Frozen | Control::Touchdown => return None,
        };
        let dt = sc.physics_dt_s();
        let mut contact = None;
        for _ in 0..sc.substeps() {
            let vz = self.state.velocity_enu.z;
            let cmd = self.controller.update(af, &self.state, &sp, dt);
            let out = dynamics::step(af, &mut self.state, &cmd, dt);
            if out.ground_contact && vz < 0.0 && self.lifted {
                contact = Some(contact.unwrap_or(0.0f64).max(-vz));
            }
            self.lifted |= self.state.position_enu.z > LIFTED_HEIGHT_M;
        }
        contact
    }
}

/// Parses `--spawn-enu` values (`X,Y,Z`, swarm frame, m): exactly one per vehicle.
pub fn spawn_points(specs: &[String], n: usize) -> anyhow::Result<Vec<Vector3<f64>>> {
    if specs.len() != n {
        anyhow::bail!(
            "--vehicles sitl: {} --spawn-enu values for {n} vehicles (one X,Y,Z per vehicle, in order)",
            specs.len()
        );
    }
    specs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let v: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| anyhow!("--spawn-enu {s} (vehicle {i}): {e}"))?;
            match v[..] {
                [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(x, y, z)),
                _ => Err(anyhow!(
                    "--spawn-enu {s} (vehicle {i}): expected three finite numbers X,Y,Z"
                )),
            }
        })
        .collect()
}

/// Runs the vehicles until `stop` is set or `--duration-s` has passed.
pub fn run(args: &Args, scenario: &Scenario, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let n = scenario.config.agents;
    let spawns = spawn_points(&args.spawn_enu, n)?;
    let epoch = Instant::now();
    let fleet = Fleet::from_args(args, scenario, epoch)?;
    let mut truth = match &args.truth {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("creating --truth {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(
                w,
                "unix_s,id,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,armed,airborne"
            )?;
            Some(w)
        }
        None => None,
    };
    let af = &scenario.airframe;
    let mut bodies: Vec<Body> = (0..n).map(|_| Body::on_ground(0.0, af)).collect();
    let period = Duration::from_secs_f64(scenario.control_dt_s());
    let end = args.duration_s.map(|d| epoch + Duration::from_secs_f64(d));
    let mut next = Instant::now();
    let mut missed = 0u64;
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        let now = epoch.elapsed().as_secs_f64();
        for (i, b) in bodies.iter_mut().enumerate() {
            let (out, control) = {
                let mut v = fleet.vehicle(i);
                if v.wants_lift_off() {
                    v.lift_off();
                }
                let r = v.update(now, &b.view());
                if r.1 == Control::Touchdown {
                    v.touch_down();
                    b.settle(af);
                }
                r
            };
            fleet.send(i, &out);
            if let Some(speed) = b.fly(scenario, &control) {
                let mut v = fleet.vehicle(i);
                if v.phase() == Phase::Air {
                    if speed > CRASH_SPEED_M_S {
                        eprintln!("sim-server: vehicle {i} hit the ground at {speed:.1} m/s");
                    }
                    v.touch_down();
                    b.settle(af);
                }
            }
        }
        if let Some(w) = truth.as_mut() {
            let t = wire::unix_now_s();
            for (i, b) in bodies.iter().enumerate() {
                let p = spawns[i] + b.state.position_enu;
                let v = b.state.velocity_enu;
                let veh = fleet.vehicle(i);
                writeln!(
                    w,
                    "{t:.6},{i},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{}",
                    p.x,
                    p.y,
                    p.z,
                    v.x,
                    v.y,
                    v.z,
                    u8::from(veh.is_armed()),
                    u8::from(veh.phase() == Phase::Air)
                )?;
            }
            w.flush().context("writing --truth")?;
        }
        pace(&mut next, period, &mut missed);
    }
    eprintln!(
        "sim-server: {n} SITL-style vehicles stopped after {:.1} s ({missed} late ticks, {} dropped frames)",
        epoch.elapsed().as_secs_f64(),
        fleet.dropped_frames()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spawn_points_are_strict() {
        let ok = spawn_points(&["1,2,0".into(), " -3.5, 4 ,0.25".into()], 2).expect("ok");
        assert_eq!(ok[1], Vector3::new(-3.5, 4.0, 0.25));
        assert!(
            spawn_points(&["1,2,0".into()], 2).is_err(),
            "one per vehicle"
        );
        for bad in ["1,2", "1,2,3,4", "1,x,0", "1,NaN,0", "1,inf,0"] {
            assert!(spawn_points(&[bad.into()], 1).is_err(), "{bad}");
        }
    }

    /// The ground start against hand-worked PX4 behaviour: disarmed on the ground nothing
    /// moves; armed in OFFBOARD with a 1 m/s climb it leaves the ground and climbs; NAV_LAND
    /// brings it back down, disarmed, and it can be armed again.
    #[test]
    fn a_vehicle_takes_off_from_the_ground_and_lands_again() {
        use super::super::px4::{Px4Vehicle, VehicleConfig};
        use mav::mavlink::dialects::common::{
            MavCmd, MavMessage, MavResult, COMMAND_LONG_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
        };
        let sc = Scenario::load(std::path::Path::new("../configs/scenarios/open-5.toml"))
            .expect("open-5");
        let mut v = Px4Vehicle::new(1, VehicleConfig::px4_defaults(0.4, 3.0), 0.0);
        let mut b = Body::on_ground(0.0, &sc.airframe);
        let dt = sc.control_dt_s();
        let climb = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            vz: -1.0,
            type_mask: mav::mavlink::dialects::common::PositionTargetTypemask::from_bits_retain(
                mav::masks::VELOCITY_YAW_RATE,
            ),
            target_system: 1,
            target_component: 1,
            coordinate_frame: mav::mavlink::dialects::common::MavFrame::MAV_FRAME_LOCAL_NED,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        });
        let command = |cmd: MavCmd, p1: f32, p2: f32| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p1,
                param2: p2,
                command: cmd,
                target_system: 1,
                target_component: 1,
                ..COMMAND_LONG_DATA::DEFAULT
            })
        };
        let ack = |out: Vec<MavMessage>| match out.first() {
            Some(MavMessage::COMMAND_ACK(a)) => a.result,
            m => panic!("{m:?}"),
        };
        let mut t = 0.0;
        let tick = |v: &mut Px4Vehicle, b: &mut Body, t: &mut f64, sp: bool| {
            if sp {
                v.handle(&climb, 245, 191, *t);
            }
            if v.wants_lift_off() {
                v.lift_off();
            }
            let (_, c) = v.update(*t, &b.view());
            if c == Control::Touchdown {
                v.touch_down();
                b.settle(&sc.airframe);
            }
            if b.fly(&sc, &c).is_some() && v.phase() == Phase::Air {
                v.touch_down();
                b.settle(&sc.airframe);
            }
            *t += dt;
        };
        for _ in 0..50 {
            tick(&mut v, &mut b, &mut t, true);
        }
        assert_eq!(
            b.state.position_enu,
            Vector3::zeros(),
            "disarmed: stays put"
        );
        assert_eq!(
            ack(v.handle(
                &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
                245,
                191,
                t
            )),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            ack(v.handle(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0), 245, 191, t)),
            MavResult::MAV_RESULT_ACCEPTED
        );
        for _ in 0..250 {
            tick(&mut v, &mut b, &mut t, true); // 5 s at 1 m/s up
        }
        assert_eq!(v.phase(), Phase::Air);
        let z = b.state.position_enu.z;
        assert!((3.8..5.2).contains(&z), "climbed about 5 m at 1 m/s: {z}");
        assert_eq!(
            ack(v.handle(&command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0), 245, 191, t)),
            MavResult::MAV_RESULT_ACCEPTED
        );
        for _ in 0..1000 {
            tick(&mut v, &mut b, &mut t, false); // 0.5 m/s down: ~10 s
        }
        assert_eq!(v.phase(), Phase::Ground);
        assert!(!v.is_armed());
        assert_eq!(b.state.position_enu.z, 0.0);
        assert_eq!(
            ack(v.handle(
                &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
                245,
                191,
                t
            )),
            MavResult::MAV_RESULT_ACCEPTED,
            "armed again after the landing"
        );
    }
}
