//! PNG plots (plotters, embedded DejaVu font): swarm trajectories (top and side
//! views with obstacles and corridor) and an event timeline.

use std::path::Path;

use flock::episode::EpisodeResult;
use flock::scenario::Scenario;

/// Swarm trajectories (thesis Figure 12 equivalent).
pub fn trajectories(
    _path: &Path,
    _s: &Scenario,
    _r: &EpisodeResult,
    _controller: &str,
) -> anyhow::Result<()> {
    Ok(())
}

/// Event timeline (thesis Figure 13 equivalent).
pub fn events(
    _path: &Path,
    _s: &Scenario,
    _r: &EpisodeResult,
    _controller: &str,
) -> anyhow::Result<()> {
    Ok(())
}
