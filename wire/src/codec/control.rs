//! The control messages: [`EventMsg`], [`MissionMsg`], [`ClockMsg`] and [`CommandMsg`];
//! layouts in the [codec docs](super).

use super::prim::{
    put_bool, put_f64, put_f64s, put_header, put_opt_u32, put_str, put_u32, put_u64, put_u8, Reader,
};
use super::WireMsg;
use crate::msg::{
    ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, EventKindMsg, EventMsg, MissionMsg,
};
use crate::DecodeError;

impl WireMsg for EventMsg {
    const KIND: u8 = 4;
    const NAME: &'static str = "EventMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_u32(out, self.id);
        put_u8(out, self.kind.code());
        put_opt_u32(out, self.other);
        put_f64s(out, &self.position_enu_m);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let id = r.u32("id")?;
        let tag = r.tag("kind")?;
        let kind = EventKindMsg::from_code(tag).ok_or_else(|| r.unknown_tag("kind", tag))?;
        let other = r.opt_u32("other")?;
        let position_enu_m = r.f64s("position_enu_m")?;
        r.finish()?;
        Ok(EventMsg {
            episode,
            tick,
            id,
            kind,
            other,
            position_enu_m,
        })
    }
}

impl WireMsg for MissionMsg {
    const KIND: u8 = 5;
    const NAME: &'static str = "MissionMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(33 + self.scenario_toml.len() + self.airframe_toml.len());
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.episode_seed);
        put_u32(out, self.agents);
        put_u32(out, self.control_hz);
        put_bool(out, self.lockstep);
        put_str(out, &self.scenario_toml);
        put_str(out, &self.airframe_toml);
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let episode_seed = r.u64("episode_seed")?;
        let agents = r.u32("agents")?;
        let control_hz = r.u32("control_hz")?;
        let lockstep = r.bool("lockstep")?;
        let scenario_toml = r.string("scenario_toml")?;
        let airframe_toml = r.string("airframe_toml")?;
        r.finish()?;
        Ok(MissionMsg {
            episode,
            episode_seed,
            agents,
            control_hz,
            lockstep,
            scenario_toml,
            airframe_toml,
        })
    }
}

impl WireMsg for ClockMsg {
    const KIND: u8 = 6;
    const NAME: &'static str = "ClockMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_u32(out, self.episode);
        put_u64(out, self.tick);
        put_f64(out, self.time_s);
        put_u8(out, self.phase.code());
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let episode = r.u32("episode")?;
        let tick = r.u64("tick")?;
        let time_s = r.f64("time_s")?;
        let tag = r.tag("phase")?;
        let phase = ClockPhase::from_code(tag).ok_or_else(|| r.unknown_tag("phase", tag))?;
        r.finish()?;
        Ok(ClockMsg {
            episode,
            tick,
            time_s,
            phase,
        })
    }
}

impl WireMsg for CommandMsg {
    const KIND: u8 = 7;
    const NAME: &'static str = "CommandMsg";

    fn encode(&self, out: &mut Vec<u8>) {
        put_header::<Self>(out);
        put_opt_u32(out, self.target);
        put_u8(out, self.command.code());
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::header::<Self>(bytes)?;
        let target = r.opt_u32("target")?;
        let tag = r.tag("command")?;
        let command =
            CommandKindMsg::from_code(tag).ok_or_else(|| r.unknown_tag("command", tag))?;
        r.finish()?;
        Ok(CommandMsg { target, command })
    }
}
