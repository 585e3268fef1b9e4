//! The `command` subcommand: publish one operator [`CommandMsg`] on
//! `<prefix>/<swarm>/command` and exit.
//!
//! A zenoh sample published before the subscriptions have propagated is lost, so the
//! publisher first waits (up to `wait`) until a subscriber matches — a bridge or the
//! sim-server — then puts with reliable, blocking congestion control, and lingers briefly so
//! the sample leaves before the session closes. Without any matching subscriber within
//! `wait` it still publishes, and reports that nobody was listening.

use std::time::{Duration, Instant};

use anyhow::anyhow;
use wire::{CommandKindMsg, CommandMsg, Keys, WireMsg};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Parses `arm|takeoff|start|hold|land`.
pub fn parse_kind(s: &str) -> Result<CommandKindMsg, String> {
    match s {
        "arm" => Ok(CommandKindMsg::Arm),
        "takeoff" => Ok(CommandKindMsg::Takeoff),
        "start" => Ok(CommandKindMsg::Start),
        "hold" => Ok(CommandKindMsg::Hold),
        "land" => Ok(CommandKindMsg::Land),
        _ => Err(format!(
            "unknown command {s:?}: expected arm, takeoff, start, hold or land"
        )),
    }
}

/// Whether at least one subscriber matched before publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// A subscriber matched.
    Matched,
    /// Nobody matched within the wait; published anyway.
    Unmatched,
}

/// Publishes `msg` on `keys.command()`.
pub fn publish(
    session: &zenoh::Session,
    keys: &Keys,
    msg: &CommandMsg,
    wait: Duration,
) -> anyhow::Result<Delivery> {
    let publisher = session
        .declare_publisher(keys.command())
        .encoding(wire::encoding())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("declaring the publisher on {}: {e}", keys.command()))?;
    // The listener declares zenoh's interest in matching subscribers, so their declarations
    // reach this session even through a router.
    let listener = publisher
        .matching_listener()
        .wait()
        .map_err(|e| anyhow!("declaring the matching listener: {e}"))?;
    let deadline = Instant::now() + wait;
    let mut delivery = Delivery::Unmatched;
    loop {
        let now_matching = publisher
            .matching_status()
            .wait()
            .map(|m| m.matching())
            .unwrap_or(false);
        if now_matching {
            delivery = Delivery::Matched;
            break;
        }
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        let step = (deadline - now).min(Duration::from_millis(20));
        if let Ok(Some(status)) = listener.recv_timeout(step) {
            if status.matching() {
                delivery = Delivery::Matched;
                break;
            }
        }
    }
    publisher
        .put(msg.to_bytes())
        .wait()
        .map_err(|e| anyhow!("publishing on {}: {e}", keys.command()))?;
    // Let the sample leave the transmission queue before the session closes.
    std::thread::sleep(Duration::from_millis(100));
    Ok(delivery)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn kinds() {
        assert_eq!(parse_kind("land"), Ok(CommandKindMsg::Land));
        assert_eq!(parse_kind("arm"), Ok(CommandKindMsg::Arm));
        assert!(parse_kind("Land").unwrap_err().contains("expected"));
    }
}
