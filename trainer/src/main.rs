//! `trainer`: Starling's evaluation, report, benchmark and training binary.
//!
//! ```text
//! trainer eval  --scenario FILE --controller NAME [--episodes N] [--seed S] [--agents N] [--json] [--out DIR] [--record FILE.mcap]
//! trainer replay FILE.mcap [--json] [--out DIR]
//! trainer bench --scenario FILE [--agents N] [--steps K] [--json]
//! trainer train --scenario FILE [--algo mappo|maddpg] --out DIR [--steps N] [--seed S] [--resume] [--agents-range MIN..MAX]
//! trainer train ... --workers N [--listen ENDPOINT] [--run NAME]   (distributed rollouts)
//! trainer worker --connect ENDPOINT [--run NAME] [--id NAME] [--threads N]
//! trainer curves --run DIR [--run DIR ...] --out FILE.png
//! trainer report --controllers A,B [--seeds LABEL=DIR,...] (--scenarios F,G | --suite DIR) --out DIR [--episodes N] [--seed S]
//! ```

mod bench;
mod eval;
mod report;
mod train;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// Starling trainer: evaluate controllers and benchmark the model.
#[derive(Debug, Parser)]
#[command(name = "trainer", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly a controller on a scenario for a number of episodes and report the metrics.
    Eval(EvalArgs),
    /// Measure the model step (single-threaded) and print agent-steps/s and physics steps/s.
    Bench(BenchArgs),
    /// Recompute a recording's metrics from its recorded inputs (`--record`), check them
    /// against those the run recorded, print them as `eval` does and redraw the outputs.
    Replay(ReplayArgs),
    /// Train a flocking policy with MAPPO or MADDPG (see the `train` module docs for the outputs).
    Train(Box<train::TrainArgs>),
    /// A rollout worker for `trainer train --workers N` (distributed training over Zenoh).
    Worker(train::dist::worker::WorkerArgs),
    /// Training curves of several runs on one plot (from each run's metrics.csv).
    Curves(train::curves::CurvesArgs),
    /// Every controller on every scenario (100 episodes each, unseen seeds): a markdown
    /// table (thesis Tables 6 and 7) plus per-cell CSVs and plots.
    Report(report::ReportArgs),
}

/// Arguments of `trainer eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Scenario TOML file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Controller: reynolds | olfati-saber | vasarhelyi | policy:PATH (a checkpoint
    /// folder, `.json` or `.safetensors`).
    #[arg(long)]
    pub controller: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Root seed (episode k uses a seed derived from it).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Override the scenario's drone count.
    #[arg(long)]
    pub agents: Option<usize>,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write per-episode CSV, the event log and plots into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record every episode, every tick, into this MCAP file (Foxglove's schemas; see
    /// the `record` crate).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// With `--record`: the scene and transforms every this many ticks (and at each
    /// episode's start and end; 10: 5 Hz at 50 Hz control); the exact inputs are
    /// recorded every tick, so `trainer replay --record` can redraw every tick.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// With `--record`: the chunks' compression, `lz4` or `none` (twice the file, for
    /// about a third less of the recording's CPU time).
    #[arg(long, default_value_t = record::ChunkCompression::Lz4)]
    pub record_compression: record::ChunkCompression,
}

/// Arguments of `trainer replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording (`trainer eval --record` or `sim-server --record`).
    pub file: PathBuf,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the run's per-episode CSV, event log and plots into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record the replayed run again into this MCAP file, with its scene and transforms
    /// every `--record-every` ticks (the same inputs and metrics: it replays alike).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// With `--record`: the scene and transforms every this many ticks (1: every tick).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// With `--record`: the chunks' compression, `lz4` or `none`.
    #[arg(long, default_value_t = record::ChunkCompression::Lz4)]
    pub record_compression: record::ChunkCompression,
}

/// Arguments of `trainer bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Scenario TOML file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Override the scenario's drone count.
    #[arg(long)]
    pub agents: Option<usize>,
    /// Control steps to time.
    #[arg(long, default_value_t = 500)]
    pub steps: u64,
    /// Also time one agent's decision with this checkpoint (a folder, `.json` or
    /// `.safetensors`): the observation from the heard states (the agent's path,
    /// `flock::neighbours::HeardObserver`) plus the policy's forward pass, per drone
    /// and tick, single-threaded, over `--steps` ticks of the policy's own flight.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Eval(a) => eval::run(&a),
        Command::Bench(a) => bench::run(&a),
        Command::Replay(a) => eval::replay(&a),
        Command::Worker(a) => train::dist::worker::run(&a),
        Command::Report(a) => {
            let path = report::run(&a)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Curves(a) => {
            let path = train::curves::run(&a)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Train(a) => {
            let out = train::run(&a)?;
            println!("trained {} updates -> {}", out.curve.len(), a.out.display());
            for (name, s) in &out.eval {
                println!(
                    "final evaluation on {name} ({} episodes): success {:.3}, collision {:.3}, deconfliction {:.3} -> {}",
                    s.episodes,
                    s.success_rate,
                    s.collision_rate,
                    s.deconfliction_rate,
                    a.out.join("eval.json").display()
                );
            }
            Ok(())
        }
    }
}
