//! `trainer curves`: the training curves of several runs on one plot (return,
//! success and collision rate against agent steps, one colour per run), from each
//! run's `metrics.csv`.
//!
//! Columns are found by name (`env_steps`, `mean_return`, `success_rate`,
//! `collision_rate`), so MAPPO's and MADDPG's files both work; the algorithm is
//! told by the header (`critic_loss`: MADDPG, `approx_kl`: MAPPO). The legend is
//! `ALGO DIR`, or `--label` (once per `--run`, in order).
//!
//! ```text
//! trainer curves --run runs/mappo --run runs/maddpg --out curves.png
//! ```

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use super::plot;

/// Arguments of `trainer curves`.
#[derive(Debug, Clone, clap::Args)]
pub struct CurvesArgs {
    /// A training run's folder (its `metrics.csv`); repeat for several.
    #[arg(long, required = true)]
    pub run: Vec<PathBuf>,
    /// Legend of each run, in `--run` order (default: ALGO DIR).
    #[arg(long)]
    pub label: Vec<String>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value = "Training curves")]
    pub title: String,
}

/// A run's algorithm (`MAPPO`, `MADDPG` or `?`) and (agent steps, return,
/// success, collision) per update, from its metrics.csv text.
pub fn parse_metrics(text: &str, file: &Path) -> anyhow::Result<(String, Vec<[f64; 4]>)> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{}: empty", file.display()))?
        .split(',')
        .collect();
    let col = |name: &str| -> anyhow::Result<usize> {
        header
            .iter()
            .position(|h| h.trim() == name)
            .with_context(|| format!("{}: no `{name}` column", file.display()))
    };
    let cols = [
        col("env_steps")?,
        col("mean_return")?,
        col("success_rate")?,
        col("collision_rate")?,
    ];
    let algo = if header.contains(&"critic_loss") {
        "MADDPG"
    } else if header.contains(&"approx_kl") {
        "MAPPO"
    } else {
        "?"
    };
    let mut curve = Vec::new();
    for (k, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let mut row = [0.0; 4];
        for (r, c) in row.iter_mut().zip(cols) {
            *r = f
                .get(c)
                .and_then(|x| x.trim().parse().ok())
                .with_context(|| format!("{}: row {}: column {c}", file.display(), k + 2))?;
        }
        curve.push(row);
    }
    Ok((algo.to_string(), curve))
}

/// Runs `trainer curves`; returns the path written.
pub fn run(a: &CurvesArgs) -> anyhow::Result<PathBuf> {
    if !a.label.is_empty() && a.label.len() != a.run.len() {
        bail!(
            "--label given {} times for {} runs: give it once per --run, or not at all",
            a.label.len(),
            a.run.len()
        );
    }
    let mut runs = Vec::new();
    for (k, dir) in a.run.iter().enumerate() {
        let file = dir.join("metrics.csv");
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("--run {}: reading {}", dir.display(), file.display()))?;
        let (algo, curve) = parse_metrics(&text, &file)?;
        let label = a
            .label
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("{algo} {}", dir.display()));
        runs.push((label, curve));
    }
    plot::compare(&a.out, &runs, &a.title)?;
    Ok(a.out.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_both_headers_by_name_and_draws_one_plot() {
        let mappo = "update,env_steps,wall_s,episodes,mean_return,success_rate,collision_rate,approx_kl\n1,100,1.0,4,-5.0,0.0,0.5,0.01\n2,200,2.0,8,3.5,0.25,0.25,0.02\n";
        let maddpg = "update,env_steps,wall_s,episodes,mean_return,success_rate,collision_rate,critic_loss\n1,150,1.0,4,-7.0,0.0,0.75,1.0\n";
        let (a, c) = parse_metrics(mappo, Path::new("m.csv")).expect("mappo");
        assert_eq!(a, "MAPPO");
        assert_eq!(c, vec![[100.0, -5.0, 0.0, 0.5], [200.0, 3.5, 0.25, 0.25]]);
        let (a, c) = parse_metrics(maddpg, Path::new("d.csv")).expect("maddpg");
        assert_eq!(a, "MADDPG");
        assert_eq!(c, vec![[150.0, -7.0, 0.0, 0.75]]);
        let e = parse_metrics("update,env_steps\n1,2\n", Path::new("x.csv"))
            .expect_err("no return")
            .to_string();
        assert!(e.contains("mean_return"), "{e}");

        let dir = std::env::temp_dir().join(format!("curves-{}", std::process::id()));
        let (r1, r2) = (dir.join("a"), dir.join("b"));
        std::fs::create_dir_all(&r1).expect("a");
        std::fs::create_dir_all(&r2).expect("b");
        std::fs::write(r1.join("metrics.csv"), mappo).expect("w");
        std::fs::write(r2.join("metrics.csv"), maddpg).expect("w");
        let out = dir.join("curves.png");
        let args = CurvesArgs {
            run: vec![r1, r2],
            label: Vec::new(),
            out: out.clone(),
            title: "t".into(),
        };
        run(&args).expect("plot");
        let png = std::fs::read(&out).expect("png");
        assert!(png.starts_with(b"\x89PNG"), "not a PNG");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
