//! Prints the generated obstacle density over many seeds (min / mean / max) for the
//! scenarios given on the command line.
fn main() {
    for a in std::env::args().skip(1) {
        let s = match flock::scenario::Scenario::load(std::path::Path::new(&a)) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        let d: Vec<f64> = (0..200)
            .map(|k| flock::world::World::generate(&s, k).density)
            .collect();
        let min = d.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = d.iter().cloned().fold(0.0, f64::max);
        println!(
            "{a}: density min {min:.3} mean {:.3} max {max:.3}",
            d.iter().sum::<f64>() / d.len() as f64
        );
    }
}
